"""The law over a formation: one robot's call agrees with the vectorised call, the spatial
index agrees with all pairs, and no finite state ever yields a bad command."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet import formation, law
from fleet.formation import FormationSpec, Obstacles, formation_command, robot_command
from fleet.law import Gains
from fleet.neighbours import pairs_within

GAINS = Gains(0.3, 0.3, 0.2, 0.5, 0.1, "paper", 1.5, 1.5)


def _spec(n: int, law: str = "paper", rotation: float = 0.0) -> FormationSpec:
    rng = np.random.default_rng(n)
    spacing = rng.uniform(0.2, 1.0, n)
    spacing *= 2 * np.pi / spacing.sum()
    return FormationSpec(rng.uniform(0.5, 1.5, n), spacing, 0.7, law, rotation)


def _crowded_state(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Robots packed so that many pairs are within rho0 of each other."""
    rng = np.random.default_rng(seed)
    side_m = np.sqrt(n) * 0.4
    position = rng.uniform(-side_m, side_m, n) + 1j * rng.uniform(-side_m, side_m, n)
    return position, rng.uniform(-np.pi, np.pi, n)


OBSTACLES = Obstacles(np.array([0.3 + 0.2j, -0.5 - 0.4j, 1.0 - 1.0j]), np.array([0.0, 0.2, 0.1]))


@pytest.mark.parametrize("law", ["paper", "neighbour"])
@pytest.mark.parametrize("repulsion", ["paper", "gradient"])
def test_one_robot_call_matches_the_formation_call(law, repulsion):
    n = 7
    spec, gains = _spec(n, law, rotation=0.05), dataclasses.replace(GAINS, repulsion=repulsion)
    position, heading = _crowded_state(n, seed=3)
    target, target_velocity, t_s = 0.2 - 0.1j, 0.1 + 0.05j, 4.0
    whole, _ = formation_command(
        position, heading, target, target_velocity, t_s, spec, gains, OBSTACLES
    )
    assert np.count_nonzero(whole.u_m_s != 0) == n
    for i in range(n):
        others = [whole.bias_m[j] for j in range(n) if j != i]
        repellers = [(p.real, p.imag) for p in (*OBSTACLES.position_m, *others)]
        radii = [*OBSTACLES.radius_m, *([0.0] * len(others))]
        front = whole.bias_m[i - 1]
        one = robot_command(
            i, (position[i].real, position[i].imag, heading[i]), (target.real, target.imag),
            (target_velocity.real, target_velocity.imag), t_s, spec, gains,
            front_bias_m=(front.real, front.imag), repellers_m=repellers, repeller_radii_m=radii,
        )  # fmt: skip
        assert one.v_m_s == pytest.approx(whole.v_m_s[i], abs=1e-12)
        assert one.w_rad_s == pytest.approx(whole.w_rad_s[i], abs=1e-12)


def test_one_robot_ignores_non_finite_neighbour_data():
    spec = _spec(3, "neighbour")
    clean = robot_command(1, (1.0, 0.5, 0.3), (0.0, 0.0), (0.0, 0.0), 0.0, spec, GAINS)
    noisy = robot_command(
        1, (1.0, 0.5, 0.3), (0.0, 0.0), (0.0, 0.0), 0.0, spec, GAINS,
        front_bias_m=(np.nan, 0.0), repellers_m=[(np.nan, 1.0), (np.inf, -np.inf)],
        repeller_radii_m=[0.0, np.nan],
    )  # fmt: skip
    assert (noisy.v_m_s, noisy.w_rad_s) == (clean.v_m_s, clean.w_rad_s)


@pytest.mark.parametrize("batch", [(), (3,)])
def test_spatial_index_matches_all_pairs(monkeypatch, batch):
    n = 80
    spec = _spec(n)
    rng = np.random.default_rng(11)
    side_m = 3.0
    position = rng.uniform(-side_m, side_m, (*batch, n)) + 1j * rng.uniform(
        -side_m, side_m, (*batch, n)
    )
    heading = rng.uniform(-np.pi, np.pi, (*batch, n))
    args = (position, heading, 0j, 0j, 1.0, spec, GAINS, OBSTACLES)
    monkeypatch.setattr(formation, "DENSE_PAIRS_MAX_ROBOTS", 10_000)
    dense, dense_near = formation_command(*args)
    monkeypatch.setattr(formation, "DENSE_PAIRS_MAX_ROBOTS", 0)
    indexed, indexed_near = formation_command(*args)
    assert np.allclose(indexed.u_m_s, dense.u_m_s, atol=1e-12)
    assert np.array_equal(indexed_near.obstacle_clearance_m, dense_near.obstacle_clearance_m)
    # the index reports separations within rho0 exactly, and nothing beyond
    close = dense_near.robot_separation_m <= GAINS.rho0_m
    assert close.sum() > 10
    assert np.allclose(indexed_near.robot_separation_m[close], dense_near.robot_separation_m[close])
    assert np.all(np.isinf(indexed_near.robot_separation_m[~close]))


@settings(max_examples=60, deadline=None)
@given(
    points=st.lists(
        st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.integers(0, 2)),
        min_size=0,
        max_size=60,
    ),
    radius_m=st.floats(0.05, 5.0),
)
def test_pairs_within_equals_brute_force(points, radius_m):
    xy = np.array([complex(x, y) for x, y, _ in points], dtype=np.complex128)
    group = np.array([g for _, _, g in points], dtype=np.int64)
    i, j, dist = pairs_within(xy, radius_m, group)
    found = set(zip(i.tolist(), j.tolist(), strict=True))
    expected = {
        (a, b)
        for a in range(len(xy))
        for b in range(len(xy))
        if a != b and group[a] == group[b] and abs(xy[a] - xy[b]) <= radius_m
    }
    assert found == expected
    assert np.allclose(dist, np.abs(xy[i] - xy[j]))


finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
angle = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # corrupted inputs on purpose
@settings(max_examples=200, deadline=None)
@given(
    n=st.integers(1, 8),
    data=st.data(),
    law=st.sampled_from(["paper", "neighbour"]),
    repulsion=st.sampled_from(["paper", "gradient"]),
    gains=st.tuples(
        *(st.floats(1e-3, 50.0) for _ in range(5)), st.floats(1e-3, 5.0), st.floats(1e-3, 5.0)
    ),
)
def test_any_finite_state_gives_finite_commands_within_limits(n, data, law, repulsion, gains):
    kp, kphi, krep, rho0_m, bias_m, v_max, w_max = gains
    g = Gains(kp, kphi, krep, rho0_m, bias_m, repulsion, v_max, w_max)
    xs = np.array(data.draw(st.lists(finite, min_size=n, max_size=n)))
    ys = np.array(data.draw(st.lists(finite, min_size=n, max_size=n)))
    heading = np.array(data.draw(st.lists(angle, min_size=n, max_size=n)))
    tx, ty, vx, vy = (data.draw(finite) for _ in range(4))
    t_s = data.draw(st.floats(0, 1e5))
    # obstacles may sit exactly on a robot's bias point or on another robot
    obstacle_xy = data.draw(st.lists(st.tuples(finite, finite), max_size=3))
    obstacles = Obstacles(
        np.array([complex(x, y) for x, y in obstacle_xy], dtype=np.complex128),
        np.array(
            data.draw(
                st.lists(st.floats(0, 10), min_size=len(obstacle_xy), max_size=len(obstacle_xy))
            )
        ),
    )
    spec = FormationSpec(
        np.array(data.draw(st.lists(st.floats(0.01, 100), min_size=n, max_size=n))),
        np.full(n, 2 * np.pi / n), data.draw(angle), law, data.draw(st.floats(-2, 2)),
    )  # fmt: skip
    result, _ = formation_command(
        xs + 1j * ys, heading, complex(tx, ty), complex(vx, vy), t_s, spec, g, obstacles
    )
    assert np.all(np.isfinite(result.v_m_s)) and np.all(np.isfinite(result.w_rad_s))
    assert np.all(np.abs(result.v_m_s) <= v_max) and np.all(np.abs(result.w_rad_s) <= w_max)


# the three ways repulsion is computed: (DENSE_PAIRS_MAX_ROBOTS, PAIR_PASS_MIN_ENTRIES)
ONE_PASS, PAIR_PASS, SPATIAL_INDEX = (10_000, 10**12), (10_000, 0), (0, 0)
REPULSION_PATHS = [ONE_PASS, PAIR_PASS, SPATIAL_INDEX]


def _use_path(patch, path):
    patch.setattr(formation, "DENSE_PAIRS_MAX_ROBOTS", path[0])
    patch.setattr(formation, "PAIR_PASS_MIN_ENTRIES", path[1])


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # corrupted inputs on purpose
@pytest.mark.parametrize("path", REPULSION_PATHS, ids=["one-pass", "pairs", "index"])
def test_a_corrupted_robot_stops_and_the_others_carry_on(monkeypatch, path):
    _use_path(monkeypatch, path)
    dense_max = path[0]
    n = 6
    spec = _spec(n, "neighbour")
    position, heading = _crowded_state(n, seed=5)
    corrupted = position.copy()
    corrupted[2] = complex(np.nan, 0.0)
    result, near = formation_command(
        corrupted, heading, 0.1 + 0.2j, 0.05j, 2.0, spec, GAINS, OBSTACLES
    )
    assert (result.v_m_s[2], result.w_rad_s[2]) == (0.0, 0.0)
    assert np.all(np.isfinite(result.v_m_s)) and np.all(np.isfinite(result.w_rad_s))
    # the healthy robots feel exactly the repulsion of the formation without robot 2
    healthy = np.delete(np.arange(n), 2)
    # ... and see their nearest healthy neighbour: all of them in the dense pass, those
    # within rho0 with the spatial index (+inf there means none within rho0)
    bias_m = law.bias_point(position[healthy], np.exp(1j * heading[healthy]), GAINS.bias_m)
    pair_m = np.abs(bias_m[:, None] - bias_m[None, :]) + np.diag(np.full(n - 1, np.inf))
    nearest_m = pair_m.min(axis=1)
    if dense_max == 0:
        nearest_m[nearest_m > GAINS.rho0_m] = np.inf
    else:
        assert np.all(np.isfinite(nearest_m))
    assert np.allclose(near.robot_separation_m[healthy], nearest_m, rtol=0, atol=1e-12)

    def repulsion_only(pos, hd):
        bias_m = law.bias_point(pos, np.exp(1j * hd), GAINS.bias_m)
        return formation.repulsion_and_proximity(bias_m, OBSTACLES, GAINS)[0]

    u_corrupted = repulsion_only(corrupted, heading)[healthy]
    u_without = repulsion_only(position[healthy], heading[healthy])
    assert np.count_nonzero(u_without) > 0
    assert np.allclose(u_corrupted, u_without, atol=1e-12)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # corrupted inputs on purpose
@pytest.mark.parametrize("n", [1, 2, 5, 17])
@pytest.mark.parametrize("obstacles", [OBSTACLES, formation.Obstacles.none()], ids=["obst", "none"])
def test_each_pair_once_gives_what_one_pass_over_all_gives(monkeypatch, n, obstacles):
    rng = np.random.default_rng(n)
    runs = 7
    spread_m = GAINS.rho0_m * max(1.0, math.sqrt(n) / 2)  # crowded: many pairs within rho0
    bias_m = spread_m * (rng.normal(size=(runs, n)) + 1j * rng.normal(size=(runs, n)))
    bias_m[3, 0] = complex(np.nan, 0.0)  # a corrupted robot in one run
    got = {}
    for path in (ONE_PASS, PAIR_PASS):
        _use_path(monkeypatch, path)
        got[path] = formation.repulsion_and_proximity(bias_m, obstacles, GAINS)
    (u_one, near_one), (u_pairs, near_pairs) = got[ONE_PASS], got[PAIR_PASS]
    healthy = np.isfinite(bias_m)
    if n >= 5:  # not a vacuous comparison: some robots do push each other
        assert np.count_nonzero(u_one[healthy]) > runs
    assert np.allclose(u_pairs[healthy], u_one[healthy], rtol=1e-12, atol=1e-12)
    assert np.array_equal(near_pairs.robot_separation_m, near_one.robot_separation_m)
    assert np.array_equal(near_pairs.obstacle_clearance_m, near_one.obstacle_clearance_m)
    assert u_pairs[3, 0] == u_one[3, 0] == 0  # the corrupted robot: disarmed in both


def test_one_large_run_takes_the_pair_pass_and_gives_what_one_pass_gives(monkeypatch):
    n = 70  # n·(n + m) entries above PAIR_PASS_MIN_ENTRIES in one run, below the index's n
    assert n * (n + OBSTACLES.count) >= formation.PAIR_PASS_MIN_ENTRIES
    assert n <= formation.DENSE_PAIRS_MAX_ROBOTS
    rng = np.random.default_rng(3)
    bias_m = 2.0 * (rng.normal(size=n) + 1j * rng.normal(size=n))  # one run: (n,)
    chosen = []
    real = formation._pair_repulsion
    monkeypatch.setattr(formation, "_pair_repulsion", lambda *a: chosen.append(1) or real(*a))
    u_pairs, near_pairs = formation.repulsion_and_proximity(bias_m, OBSTACLES, GAINS)
    assert chosen and u_pairs.shape == (n,)
    _use_path(monkeypatch, ONE_PASS)
    u_one, near_one = formation.repulsion_and_proximity(bias_m, OBSTACLES, GAINS)
    assert np.count_nonzero(u_one) > n // 2
    assert np.allclose(u_pairs, u_one, rtol=1e-12, atol=1e-12)
    assert np.array_equal(near_pairs.robot_separation_m, near_one.robot_separation_m)
    assert np.array_equal(near_pairs.obstacle_clearance_m, near_one.obstacle_clearance_m)


def test_formation_spec_refuses_mismatched_lengths():
    with pytest.raises(ValueError, match="one radius and one spacing per robot"):
        FormationSpec(np.ones(3), np.ones(2), 0.0)


def test_robot_command_refuses_a_bad_index_or_radii():
    spec = _spec(3)
    with pytest.raises(ValueError, match="outside the formation"):
        robot_command(3, (0, 0, 0), (1, 1), (0, 0), 0.0, spec, GAINS)
    with pytest.raises(ValueError, match="2 repellers but 1 radii"):
        robot_command(
            0,
            (0, 0, 0),
            (1, 1),
            (0, 0),
            0.0,
            spec,
            GAINS,
            repellers_m=[(1, 0), (0, 1)],
            repeller_radii_m=[0.1],
        )


def test_a_robot_on_the_target_drives_off_it():
    spec = FormationSpec(np.array([1.0]), np.array([2 * np.pi]), 0.0)
    # bias point exactly on the target: x = -d, heading 0
    result, _ = formation_command(
        np.array([-0.1 + 0j]), np.array([0.0]), 0j, 0j, 0.0, spec, GAINS, Obstacles.none()
    )
    assert result.v_m_s[0] > 0.0


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # corrupted inputs on purpose
@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 12),
    runs=st.integers(1, 3),
    seed=st.integers(0, 2**32 - 1),
    law=st.sampled_from(["paper", "neighbour"]),
    scale=st.floats(0.01, 1e4),
)
def test_indexed_and_batched_paths_give_finite_commands_within_limits(n, runs, seed, law, scale):
    """The spatial-index path and Monte-Carlo batches, with some poses corrupted."""
    rng = np.random.default_rng(seed)
    position = scale * (rng.normal(size=(runs, n)) + 1j * rng.normal(size=(runs, n)))
    heading = rng.uniform(-1e3, 1e3, (runs, n))
    position[rng.random((runs, n)) < 0.1] = complex(np.nan, np.nan)
    heading[rng.random((runs, n)) < 0.1] = np.inf
    spec = FormationSpec(rng.uniform(0.1, 10, n), np.full(n, 2 * np.pi / n), 0.3, law, 0.1)
    for path in REPULSION_PATHS:
        # hypothesis runs the body many times per test: a monkeypatch context per run
        with pytest.MonkeyPatch.context() as patch:
            _use_path(patch, path)
            result, _ = formation_command(
                position, heading, 0.5 + 0j, 0.1 + 0j, 3.0, spec, GAINS, OBSTACLES
            )
        assert np.all(np.isfinite(result.v_m_s)) and np.all(np.isfinite(result.w_rad_s))
        assert np.all(np.abs(result.v_m_s) <= GAINS.v_max_m_s)
        assert np.all(np.abs(result.w_rad_s) <= GAINS.w_max_rad_s)


@settings(max_examples=100, deadline=None)
@given(
    pose=st.tuples(
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(allow_nan=True, allow_infinity=True),
    ),
    target=st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)),
    front=st.one_of(st.none(), st.tuples(st.floats(allow_nan=True), st.floats(allow_nan=True))),
    repellers=st.lists(st.tuples(st.floats(allow_nan=True), st.floats(allow_nan=True)), max_size=4),
    index=st.integers(0, 2),
)
def test_one_robot_call_never_gives_a_bad_command(pose, target, front, repellers, index):
    spec = _spec(3, "neighbour", rotation=0.2)
    result = robot_command(
        index, pose, target, (0.1, 0.0), 1.0, spec, GAINS, front_bias_m=front, repellers_m=repellers
    )
    assert np.isfinite(result.v_m_s) and np.isfinite(result.w_rad_s)
    assert abs(result.v_m_s) <= GAINS.v_max_m_s and abs(result.w_rad_s) <= GAINS.w_max_rad_s
