"""Exact unicycle integration and the closed-form target motion models."""

import math

import numpy as np
import pytest

from fleet.kinematics import arc_displacement, unicycle_step, wrap_angle
from fleet.scenario import SegmentsTarget, SinusoidTarget, StaticTarget
from fleet.target import target_trajectory


def _integrate(speed, heading, turn, duration, steps=200_000):
    tau = (np.arange(steps) + 0.5) * duration / steps
    return np.sum(speed * np.exp(1j * (heading + turn * tau))) * duration / steps


@pytest.mark.parametrize("turn", [0.0, 1e-9, 0.7, -2.0, 40.0])
def test_arc_displacement_is_the_exact_integral(turn):
    exact = arc_displacement(0.8, 0.3, turn, 1.7)
    assert exact == pytest.approx(_integrate(0.8, 0.3, turn, 1.7), abs=1e-9)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the non-finite entries
@pytest.mark.parametrize(
    ("speed", "heading", "turn"),
    [
        (0.8, np.array([0.3, -2.0, math.nan, 1e3]), np.array([0.0, 1.5, 0.2, -0.7])),
        (np.array([0.1, 0.5, -0.3, 0.0]), np.array([0.3, -2.0, math.inf, 1e3]), 0.4),
        (np.array([[0.1], [0.5], [-0.3]]), np.array([0.3, -2.0, 1.0, 3.0]), 0.4),  # wider
        (np.float64(0.7), np.float64(0.3), np.float64(0.0)),  # numpy scalars
    ],
    ids=["arrays", "scalar-turn", "broadcast-wider", "numpy-scalars"],
)
def test_arrays_give_what_each_element_alone_gives(speed, heading, turn):
    got = arc_displacement(speed, heading, turn, 0.02)
    shape = np.broadcast_shapes(np.shape(speed), np.shape(heading), np.shape(turn))
    assert np.shape(got) == shape
    expected = np.empty(shape, dtype=complex)
    for index in np.ndindex(shape):
        parts = [float(np.broadcast_to(a, shape)[index]) for a in (speed, heading, turn)]
        expected[index] = arc_displacement(parts[0], parts[1], parts[2], 0.02)
    assert np.array_equal(got, expected, equal_nan=True)  # bit for bit, NaN where NaN


def test_full_circle_returns_to_start_and_half_circle_by_hand():
    position, heading = unicycle_step(
        np.array([1 + 1j]), np.array([0.0]), np.array([1.0]), np.array([1.0]), 2 * math.pi
    )
    assert position[0] == pytest.approx(1 + 1j, abs=1e-12)
    assert heading[0] == pytest.approx(2 * math.pi)
    # v = 1, w = 1 for pi s from heading 0: a left half circle of radius 1 ends 2 m to the left
    assert arc_displacement(1.0, 0.0, 1.0, math.pi) == pytest.approx(2j)


def test_wrap_angle():
    assert wrap_angle(np.array([3 * math.pi, -math.pi, 0.5, -7.0])).tolist() == pytest.approx(
        [math.pi, math.pi, 0.5, -7.0 + 2 * math.pi]
    )


def test_static_target_stays():
    position, velocity = target_trajectory(
        StaticTarget(position_m=(1.5, -1.5)), np.array([0.0, 10.0])
    )
    assert position.tolist() == [1.5 - 1.5j, 1.5 - 1.5j]
    assert velocity.tolist() == [0j, 0j]


def test_case2_segments_path_by_hand():
    # The paper's case 2 (§4.1.2, Fig. 4): 0.2 m/s; heading 0 for 10 s, left arc +0.2 rad/s
    # for 2.5π s (radius 1 m, a quarter turn), straight 10 s north, right arc back to
    # heading 0, then east to t = 50 s.
    target = SegmentsTarget(
        motion="segments", position_m=(1.5, -1.5), speed_m_s=0.2, heading_rad=0.0,
        segments=[(10, 0), (2.5 * math.pi, 0.2), (10, 0), (2.5 * math.pi, -0.2), (50 - 20 - 5 * math.pi, 0)],
    )  # fmt: skip
    t = np.array([10.0, 10 + 2.5 * math.pi, 20 + 2.5 * math.pi, 20 + 5 * math.pi, 50.0, 70.0])
    position, velocity = target_trajectory(target, t)
    expected = [
        3.5 - 1.5j,
        4.5 - 0.5j,
        4.5 + 1.5j,
        5.5 + 2.5j,
        (5.5 + 0.2 * (30 - 5 * math.pi)) + 2.5j,
    ]
    assert position[:5] == pytest.approx(np.array(expected), abs=1e-12)
    assert position[5] == pytest.approx(position[4])  # holds still after the last segment
    assert abs(velocity[0]) == pytest.approx(0.2) and velocity[-1] == 0
    assert velocity[2] == pytest.approx(0.2j)  # heading pi/2 on the northward run


def test_sinusoid_position_is_the_integral_of_its_velocity():
    target = SinusoidTarget(
        motion="sinusoid", position_m=(1.5, -1.5), velocity_m_s=(0.2, 0.0),
        amplitude_m_s=(0.05, 0.2), omega_rad_s=0.2,
    )  # fmt: skip
    t = np.linspace(0.0, 40.0, 40_001)
    position, velocity = target_trajectory(target, t)
    assert velocity[0] == pytest.approx(0.25 + 0.2j)
    trapezoid = (1.5 - 1.5j) + np.concatenate(
        ([0], np.cumsum((velocity[1:] + velocity[:-1]) / 2) * 1e-3)
    )
    assert position == pytest.approx(trapezoid, abs=1e-8)
