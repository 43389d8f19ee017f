"""The ring the survivors fly when robots drop out: `hold` and `redistribute`, the first
alive robot as the anchor, and the one-robot law agreeing with the formation's."""

import math

import numpy as np
import pytest

from fleet.formation import FormationSpec, Obstacles, formation_command, robot_command
from fleet.law import Gains
from fleet.scenario_files import load_scenario

GAINS = Gains(0.3, 0.3, 0.2, 0.5, 0.1, "paper", 1.5, 1.5)
CASE1 = load_scenario("paper-case-1").formation_spec()  # five robots, uneven spacings
WITHOUT_3 = [True, True, False, True, True]
WITHOUT_1 = [False, True, True, True, True]


def phases(spec, members):
    return [round(math.remainder(spec.desired_phase_rad[i], math.tau), 9) for i in members]


def test_all_alive_is_the_formation_itself():
    assert CASE1.for_alive([True] * 5, "hold") is CASE1
    assert CASE1.for_alive([True] * 5, "redistribute") is CASE1


def test_hold_keeps_every_slot_and_relinks_over_the_gap():
    ring = CASE1.for_alive(WITHOUT_3, "hold")
    assert phases(ring, [0, 1, 3, 4]) == phases(CASE1, [0, 1, 3, 4])
    assert ring.front_index[[0, 1, 3, 4]].tolist() == [4, 0, 1, 3]
    # robot 4 follows robot 2 at the two spacings in between
    gap = CASE1.spacing_rad[1] + CASE1.spacing_rad[2]
    assert np.angle(ring.front_spacing_unit[3]) == pytest.approx(math.remainder(gap, math.tau))
    assert ring.front_spacing_unit[4] == pytest.approx(CASE1.front_spacing_unit[4])
    assert ring.is_anchor.tolist() == [True, False, False, False, False]
    assert np.array_equal(ring.rho_desired_m, CASE1.rho_desired_m)


def test_redistribute_spreads_the_survivors_evenly_from_the_first_alive():
    ring = CASE1.for_alive(WITHOUT_3, "redistribute")
    phi1 = CASE1.desired_phase_rad[0]
    expected = [math.remainder(phi1 + k * math.pi / 2, math.tau) for k in range(4)]
    assert phases(ring, [0, 1, 3, 4]) == pytest.approx(expected)
    for i in (0, 1, 3, 4):
        assert np.angle(ring.front_spacing_unit[i]) == pytest.approx(math.pi / 2)


def test_without_robot_1_the_first_alive_robot_anchors_the_phase():
    for dropout in ("hold", "redistribute"):
        ring = CASE1.for_alive(WITHOUT_1, dropout)
        assert ring.is_anchor.tolist() == [False, True, False, False, False]
        assert ring.front_index[1] == 4
        assert ring.desired_phase_rad[1] == pytest.approx(CASE1.desired_phase_rad[1])


def test_the_anchor_ignores_its_front_neighbour_under_the_neighbour_law():
    spec = FormationSpec(CASE1.rho_desired_m, CASE1.spacing_rad, CASE1.phase1_rad, "neighbour")
    ring = spec.for_alive(WITHOUT_1, "hold")
    pose, target, still = (1.0, 0.4, 0.3), (0.0, 0.0), (0.0, 0.0)
    front = (-0.5, 0.9)
    as_anchor = robot_command(1, pose, target, still, 2.0, ring, GAINS, front_bias_m=front)
    alone = robot_command(1, pose, target, still, 2.0, ring, GAINS, front_bias_m=None)
    as_follower = robot_command(1, pose, target, still, 2.0, spec, GAINS, front_bias_m=front)
    assert as_anchor.w_rad_s == alone.w_rad_s
    assert as_follower.w_rad_s != pytest.approx(as_anchor.w_rad_s)


@pytest.mark.parametrize("law", ["paper", "neighbour"])
@pytest.mark.parametrize("dropout", ["hold", "redistribute"])
@pytest.mark.parametrize("alive", [WITHOUT_1, WITHOUT_3, [True, False, False, True, False]])
def test_one_robot_call_matches_the_formation_call_with_robots_gone(law, dropout, alive):
    """The gone robots still repel (they stay where they stopped); the alive ones follow
    their new fronts, in the simulator's batch law and in an agent's one-robot call."""
    base = FormationSpec(CASE1.rho_desired_m, CASE1.spacing_rad, 0.7, law, 0.05)
    ring = base.for_alive(alive, dropout)
    rng = np.random.default_rng(5)
    position = rng.uniform(-1.5, 1.5, 5) + 1j * rng.uniform(-1.5, 1.5, 5)
    heading = rng.uniform(-np.pi, np.pi, 5)
    target, velocity, t_s = 0.1 + 0.2j, 0.05 - 0.02j, 3.0
    whole, _ = formation_command(position, heading, target, velocity, t_s, ring, GAINS,
                                 Obstacles.none())  # fmt: skip
    for i in np.flatnonzero(alive):
        others = [whole.bias_m[j] for j in range(5) if j != i]
        front = whole.bias_m[ring.front_index[i]]
        one = robot_command(
            int(i), (position[i].real, position[i].imag, heading[i]), (target.real, target.imag),
            (velocity.real, velocity.imag), t_s, ring, GAINS, front_bias_m=(front.real, front.imag),
            repellers_m=[(p.real, p.imag) for p in others],
        )  # fmt: skip
        assert one.v_m_s == pytest.approx(whole.v_m_s[i], abs=1e-12)
        assert one.w_rad_s == pytest.approx(whole.w_rad_s[i], abs=1e-12)


def test_bad_alive_flags_or_policy_are_refused():
    with pytest.raises(ValueError, match="one alive flag per robot"):
        CASE1.for_alive([True, False], "hold")
    with pytest.raises(ValueError, match="dropout must be"):
        CASE1.for_alive(WITHOUT_3, "shuffle")


# --- scheduled dropouts in the in-process simulator ---------------------------------------
def with_events(events, duration_s=60.0, dropout="hold", name="paper-case-1"):
    from fleet.scenario import Scenario

    data = load_scenario(name).model_dump()
    data["formation"]["dropout"] = dropout
    return Scenario.model_validate({**data, "duration_s": duration_s, "events": events})


def leave(at_s, robot_id="r3"):
    return {"at_s": at_s, "robot_id": robot_id, "action": "leave"}


def comeback(at_s, robot_id="r3"):
    return {"at_s": at_s, "robot_id": robot_id, "action": "return"}


@pytest.mark.parametrize(
    ("events", "expected"),
    [
        ([leave(5.0, "r9")], "no such robot (the robots are r1 … r5)"),
        ([leave(5.0), leave(6.0)], "it has already left"),
        ([comeback(5.0)], "return of r3 at 5 s: it has not left"),
        ([leave(70.0)], "after the end of the run (60 s)"),
        ([leave(1.0, r) for r in ("r1", "r2", "r3", "r4", "r5")], "no robot would be left"),
    ],
)
def test_events_that_cannot_happen_are_refused(events, expected):
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match=expected.replace("(", r"\(").replace(")", r"\)")):
        with_events(events)


def test_who_is_alive_follows_the_events_from_the_step_they_fall_on():
    scenario = with_events([leave(0.5), comeback(1.0), leave(0.7, "r1")], duration_s=2.0)
    alive = scenario.alive(np.array([0.0, 0.49, 0.5, 0.7, 0.99, 1.0, 2.0]))
    assert alive[:, 2].tolist() == [True, True, False, False, False, True, True]
    assert alive[:, 0].tolist() == [True, True, True, False, False, False, False]
    assert alive[:, [1, 3, 4]].all()


def test_a_robot_that_leaves_stands_where_it_was_and_the_rest_fly_on(tmp_path):
    from fleet.sim.run import run_scenario

    scenario = with_events([leave(10.0)], duration_s=40.0)
    result = run_scenario(scenario, tmp_path, plot=False)
    bias = result.trace.bias_m  # (T, n): the bias points at each step
    k = round(10.0 / scenario.dt_s)
    assert np.all(bias[k:, 2] == bias[k, 2])  # r3 stopped at its last step's place
    assert np.abs(bias[k + 1, 0] - bias[k, 0]) > 0  # the others move on
    summary = result.summary
    assert summary["settle_time_s"] is not None  # judged on the four that remain
    assert summary["final"]["radius_err_max_m"] < 0.02
    assert summary["min_robot_separation_m"] > 0


def test_redistribute_reforms_the_ring_and_a_returning_robot_takes_its_slot_back(tmp_path):
    from fleet.sim.run import run_scenario

    gone = run_scenario(
        with_events([leave(25.0)], duration_s=40.0, dropout="redistribute"), tmp_path / "a",
        plot=False,
    )  # fmt: skip
    ring = CASE1.for_alive(WITHOUT_3, "redistribute")
    target = complex(*load_scenario("paper-case-1").target.position_m)
    phase_now = np.angle(gone.trace.bias_m[-1] - target)
    for i in (3, 4):  # r4 and r5 went from their old slots toward the redistributed ones
        to_new = abs(math.remainder(phase_now[i] - ring.desired_phase_rad[i], math.tau))
        to_old = abs(math.remainder(phase_now[i] - CASE1.desired_phase_rad[i], math.tau))
        assert to_new < 0.1 < to_old
    back = run_scenario(
        with_events([leave(25.0), comeback(40.0)], duration_s=90.0, dropout="redistribute"),
        tmp_path / "b", plot=False,
    )  # fmt: skip
    summary = back.summary
    assert summary["settle_time_s"] is not None and summary["settle_time_s"] > 40.0
    assert summary["final"]["radius_err_max_m"] < 0.02
    assert summary["final"]["spacing_err_max_rad"] < math.radians(2)


def test_monte_carlo_runs_take_the_same_events(tmp_path):
    from fleet.sim.run import run_monte_carlo

    scenario = with_events([leave(5.0), comeback(8.0)], duration_s=10.0)
    report = run_monte_carlo(scenario, 8, 3, tmp_path, plot=False)
    assert report["runs"] == 8
