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
