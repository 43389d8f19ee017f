import math

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from fleet.diff_drive import DiffDriveGeometry, body_velocity, wheel_speeds

GEOMETRY = DiffDriveGeometry(0.033, 0.16, 1.01, 0.99)
speeds = st.floats(-2.0, 2.0)


@given(speeds, speeds)
def test_inverse_then_forward_gives_back_v_and_w(v, w):
    left, right = wheel_speeds(v, w, GEOMETRY)
    v2, w2 = body_velocity(left, right, GEOMETRY)
    assert v2 == pytest.approx(v, abs=1e-12)
    assert w2 == pytest.approx(w, abs=1e-12)


@given(speeds, speeds)
def test_the_limit_scales_both_wheels_and_keeps_the_curvature(v, w):
    limit = 5.0
    free = wheel_speeds(v, w, GEOMETRY)
    left, right = wheel_speeds(v, w, GEOMETRY, limit)
    assert max(abs(left), abs(right)) <= limit
    if max(abs(free[0]), abs(free[1])) > limit:
        scale = left / free[0] if free[0] else right / free[1]
        assert 0 < scale < 1
        assert right == pytest.approx(free[1] * scale, rel=1e-12, abs=1e-12)
        v2, w2 = body_velocity(left, right, GEOMETRY)
        assert w2 * v == pytest.approx(w * v2, rel=1e-9, abs=1e-12)  # same ω/v
    else:
        assert (left, right) == free


any_finite = st.floats(allow_nan=False, allow_infinity=False)


@given(any_finite, any_finite, st.floats(1e-3, 1e3))
@example(1e308, 0.0, 1000.0)  # overflowing, with a limit above the speeds of v = 1 m/s
def test_the_limit_holds_exactly_for_any_finite_command(v, w, limit):
    """Not an ulp above it (scaled 16.0 and 20.000000000000004 once, for a limit of 20),
    and finite even where the unlimited wheel speeds would overflow a float."""
    left, right = wheel_speeds(v, w, GEOMETRY, limit)
    assert math.isfinite(left) and math.isfinite(right)
    assert abs(left) <= limit and abs(right) <= limit
    free = wheel_speeds(v, w, GEOMETRY)
    if max(abs(free[0]), abs(free[1])) > limit and (v or w):
        assert max(abs(left), abs(right)) == pytest.approx(limit)  # as fast as it may


def test_a_command_whose_wheel_speeds_overflow_keeps_its_arc_at_the_limit():
    huge = 1e308
    for limit in (10.0, 1000.0):  # below and above the speeds of v, ω scaled to 1
        left, right = wheel_speeds(huge, huge, GEOMETRY, limit)
        v, w = body_velocity(left, right, GEOMETRY)
        assert max(abs(left), abs(right)) == pytest.approx(limit)
        assert w == pytest.approx(v, rel=1e-9)  # the arc of v = ω, slower
    assert wheel_speeds(huge, huge, GEOMETRY) == (0.0, 0.0)  # no limit: no such speed


def test_turning_in_place_drives_the_wheels_opposite():
    left, right = wheel_speeds(0.0, 1.0, DiffDriveGeometry(0.05, 0.2))
    assert left == pytest.approx(-2.0) and right == pytest.approx(2.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_commands_zero(bad):
    assert wheel_speeds(bad, 0.1, GEOMETRY, 10.0) == (0.0, 0.0)
    assert wheel_speeds(0.1, bad, GEOMETRY, 10.0) == (0.0, 0.0)


def test_geometry_must_be_positive():
    with pytest.raises(ValueError, match="finite and positive"):
        DiffDriveGeometry(0.0, 0.16)
