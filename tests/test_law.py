"""Equation-level tests of fleet.law against values computed by hand."""

import dataclasses
import math

import numpy as np
import pytest

from fleet import law
from fleet.law import Gains

GAINS = Gains(
    kp=0.3, kphi=0.3, krep=0.2, rho0_m=0.5, bias_m=0.1, repulsion="paper",
    v_max_m_s=1.5, w_max_rad_s=1.5,
)  # fmt: skip


def test_bias_point_is_d_ahead_of_the_axle_eq3():
    bias = law.bias_point(1 + 2j, law.unit(math.pi / 2), 0.1)
    assert bias == pytest.approx(1 + 2.1j)


def test_polar_errors_at_the_bias_point():
    rho_m, radial = law.polar_at_bias(4 + 5j, 1 + 1j)
    assert rho_m == pytest.approx(5.0)
    assert radial == pytest.approx(0.6 + 0.8j)


def test_bias_point_on_the_target_takes_its_heading_as_phase():
    rho_m, radial = law.polar_at_bias(1 + 1j, 1 + 1j, law.unit(0.3))
    assert rho_m == 0.0
    assert radial == pytest.approx(law.unit(0.3))


def test_phase_rate_eq20_is_kphi_sin_of_the_phase_error():
    rate = law.phase_rate(law.unit(0.2), law.unit(0.2 + math.pi / 6), kphi=0.5, rotation_rad_s=0.0)
    assert rate == pytest.approx(0.25)
    rotating = law.phase_rate(law.unit(0.2), law.unit(0.2), kphi=0.5, rotation_rad_s=0.1)
    assert rotating == pytest.approx(0.1)


def test_circular_motion_eq18_radial_and_tangential_parts():
    # v0 = (0.1, 0), rho = 2, rho_d = 1, e_r = (1, 0), kp = 0.3, phase rate 0.25:
    # u = (0.1, 0) - 0.3*(2 - 1)*(1, 0) + 0.25*1*(0, 1) = (-0.2, 0.25)
    u = law.circular_motion(0.1 + 0j, 2.0, 1 + 0j, 1.0, 0.25, kp=0.3)
    assert u == pytest.approx(-0.2 + 0.25j)


def test_unicycle_transform_eq5():
    v, w = law.unicycle_command(1 + 1j, law.unit(0.0), 0.1)
    assert (v, w) == pytest.approx((1.0, 10.0))
    # theta = pi/2: v = cos*ux + sin*uy = 1, w = (-sin*ux + cos*uy)/d = -10
    v, w = law.unicycle_command(1 + 1j, law.unit(math.pi / 2), 0.1)
    assert (v, w) == pytest.approx((1.0, -10.0))


@pytest.mark.parametrize(
    ("kind", "surface_m", "expected"),
    [
        ("paper", 0.25, 0.2 * (4 - 2) / 0.25),  # krep (1/rho - 1/rho0) / rho
        ("gradient", 0.25, 0.2 * (4 - 2) / 0.25**2),  # krep (1/rho - 1/rho0) / rho^2
        ("paper", 0.5, 0.0),  # at rho0 the term vanishes
        ("paper", 0.6, 0.0),  # beyond rho0 nothing
    ],
)
def test_repulsion_gain_eq24(kind, surface_m, expected):
    assert law.repulsion_gain(np.array([surface_m]), 0.2, 0.5, kind)[0] == pytest.approx(expected)


def test_repulsion_pushes_away_from_an_obstacle_surface():
    # obstacle of radius 0.1 at the origin, bias point at (0.35, 0): surface distance 0.25
    offset = np.array([0.35 + 0j])
    u = law.repulsion(offset, np.abs(offset), np.array([0.1]), GAINS)
    assert u == pytest.approx(1.6 + 0j)


def test_gradient_repulsion_is_the_negative_gradient_of_eq23():
    gains = dataclasses.replace(GAINS, repulsion="gradient")
    obstacles = np.array([0.1 + 0.05j, -0.2 + 0.3j])
    radii = np.array([0.05, 0.1])  # rho is the distance to the surface
    point = 0.15 + 0.2j

    def potential(p: complex) -> float:  # Eq. 23
        rho = np.abs(p - obstacles) - radii
        inside = rho <= gains.rho0_m
        return float(0.5 * gains.krep * np.sum(((1 / rho - 1 / gains.rho0_m) ** 2)[inside]))

    h = 1e-6
    gradient = (potential(point + h) - potential(point - h)) / (2 * h) + 1j * (
        potential(point + 1j * h) - potential(point - 1j * h)
    ) / (2 * h)
    offset = point - obstacles
    u = law.repulsion(offset, np.abs(offset), radii, gains)
    assert abs(u) > 0.1
    assert u == pytest.approx(-gradient, rel=1e-5)


def test_saturate_clips_and_stops_on_non_finite():
    v, w = law.saturate(
        np.array([2.0, -3.0, np.nan, 0.4]), np.array([0.1, np.inf, 1.0, -9.0]), 1.5, 1.0
    )
    assert v.tolist() == [1.5, -1.5, 0.0, 0.4]
    assert w.tolist() == [0.1, 0.0, 1.0, -1.0]


def test_command_by_hand():
    # target at the origin, robot at (1.9, 0) heading 0, d = 0.1: bias (2, 0), rho 2, phase 0.
    # rho_d = 1, desired phase pi/2: phase rate 0.3*sin(pi/2) = 0.3.
    # u = -0.3*(2 - 1)*(1, 0) + 0.3*1*(0, 1) = (-0.3, 0.3); v = -0.3, w = 0.3/0.1 = 3 -> 1.5.
    heading = law.unit(0.0)
    bias = law.bias_point(1.9 + 0j, heading, GAINS.bias_m)
    rho_m, radial = law.polar_at_bias(bias, 0j)
    result = law.command(
        heading, bias, rho_m, radial, 0j, 1.0, law.unit(math.pi / 2), 0j, GAINS, 0.0
    )
    assert result.u_m_s == pytest.approx(-0.3 + 0.3j)
    assert (result.v_m_s, result.w_rad_s) == pytest.approx((-0.3, 1.5))


def test_reference_direction_laws():
    desired = law.unit(np.array([1.0, 2.0, 3.0]))
    front = law.unit(np.array([0.3, 0.1, np.nan]))
    spacing = law.unit(np.array([9.0, 0.5, 0.5]))
    anchor = np.array([True, False, False])
    assert law.reference_direction("paper", desired, front, spacing, anchor) == pytest.approx(
        desired
    )
    neighbour = law.reference_direction("neighbour", desired, front, spacing, anchor)
    assert neighbour[0] == pytest.approx(desired[0])  # robot 1 anchors to its desired phase
    assert neighbour[1] == pytest.approx(law.unit(0.6))  # front phase 0.1 + spacing 0.5
    assert neighbour[2] == pytest.approx(desired[2])  # unknown front neighbour: fall back
