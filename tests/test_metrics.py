"""Formation errors and the settle-time rule, on hand-built steps."""

import math

import numpy as np
import pytest

from fleet.formation import FormationSpec
from fleet.sim.metrics import MetricsAccumulator, formation_errors

SPEC = FormationSpec(np.array([1.0, 2.0, 1.0]), np.full(3, 2 * math.pi / 3), math.pi / 2)


def _slots(spec: FormationSpec, target: complex = 0j) -> np.ndarray:
    return target + spec.rho_desired_m * np.exp(1j * spec.desired_phase_rad)


def test_errors_are_zero_on_the_slots_and_measure_offsets():
    bias = np.stack([_slots(SPEC), _slots(SPEC)])
    # second step: robot 2 is 0.1 m too far out and 0.2 rad ahead in phase
    bias[1, 1] = 2.1 * np.exp(1j * (SPEC.desired_phase_rad[1] + 0.2))
    errors = formation_errors(bias, np.zeros(2, complex), np.array([0.0, 1.0]), SPEC)
    assert np.abs(errors.radius_err_m[0]).max() < 1e-12
    assert errors.radius_err_m[1].tolist() == pytest.approx([0.0, 0.1, 0.0])
    # spacing 1 -> 2 grows by 0.2, spacing 2 -> 3 shrinks by 0.2
    assert errors.spacing_err_rad[1].tolist() == pytest.approx([0.2, -0.2, 0.0], abs=1e-12)
    assert errors.phase1_err_rad.tolist() == pytest.approx([0.0, 0.0], abs=1e-12)


def test_negative_desired_spacing_is_compared_modulo_2pi():
    spec = FormationSpec(np.ones(2), np.array([-math.pi / 2, 5 * math.pi / 2]), 0.0)
    bias = _slots(spec)[None]
    errors = formation_errors(bias, np.zeros(1, complex), np.zeros(1), spec)
    assert np.abs(errors.spacing_err_rad).max() < 1e-12


def test_phase1_error_follows_the_rotating_desired_phase():
    spec = FormationSpec(np.ones(2), np.array([math.pi, math.pi]), 0.0, rotation_rad_s=0.1)
    t = np.array([0.0, 10.0])
    bias = np.stack([np.exp(1j * (spec.desired_phase_rad + 0.1 * tk)) for tk in t])
    errors = formation_errors(bias, np.zeros(2, complex), t, spec)
    assert np.abs(errors.phase1_err_rad).max() < 1e-12


def _run(bias: np.ndarray, block: int) -> MetricsAccumulator:
    steps = bias.shape[0]
    metrics = MetricsAccumulator(SPEC, 0.5, steps - 1, ())
    zeros = np.zeros(bias.shape)
    for first in range(0, steps, block):
        chunk = slice(first, first + block)
        metrics.update(first, bias[chunk], np.zeros(bias[chunk].shape[0], complex), zeros[chunk],
                       zeros[chunk], zeros[chunk] + 1.0, zeros[chunk] + 2.0)  # fmt: skip
    return metrics


def test_settle_time_is_the_step_after_the_last_violation():
    bias = np.tile(_slots(SPEC), (10, 1))
    bias[3, 0] *= 1.05  # radius error 0.05 m at t = 1.5 s
    bias[6, 2] *= np.exp(1j * 0.05)  # spacing errors of 0.05 rad at t = 3 s
    for block in (10, 3, 1):
        result = _run(bias, block).result()
        assert float(result.settle_time_s) == pytest.approx(3.5)
        assert float(result.min_obstacle_clearance_m) == 1.0
        assert float(result.min_robot_separation_m) == 2.0


def test_never_settled_when_the_last_step_is_off_and_zero_when_never_off():
    bias = np.tile(_slots(SPEC), (4, 1))
    assert float(_run(bias, 4).result().settle_time_s) == 0.0
    bias[-1, 1] *= 1.1
    assert math.isnan(float(_run(bias, 2).result().settle_time_s))


def test_blocks_must_be_consecutive():
    metrics = MetricsAccumulator(SPEC, 0.5, 9, ())
    one = np.zeros((1, 3))
    with pytest.raises(ValueError, match="consecutive"):
        metrics.update(2, _slots(SPEC)[None], np.zeros(1, complex), one, one, one, one)


def test_a_corrupted_pose_never_counts_as_settled():
    bias = np.tile(_slots(SPEC), (4, 1))
    bias[-1, 1] = complex(np.nan, np.nan)
    result = _run(bias, 2).result()
    assert math.isnan(float(result.settle_time_s))
