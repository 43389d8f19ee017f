"""Formation errors and run metrics, computed from recorded steps (pure numpy).

Errors are measured at the bias points (Eq. 3), relative to the target (Eq. 6): radius
error ρᵢ − ρᵢᵈ, spacing error wrap(Δϕᵢ − Δϕᵢᵈ) ring-wise (Eq. 8, compared modulo 2π), and
robot 1's phase error wrap(ϕ₁ − ϕ₁ᵈ(t)) against the rotating desired phase.
`MetricsAccumulator` folds blocks of consecutive steps into running metrics, so a long
Monte-Carlo batch never has to be held in memory, and a single run can be folded in one
block.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fleet import defaults
from fleet.formation import Dropout, FormationSpec
from fleet.law import ComplexArray, FloatArray, polar_at_bias, unit


@dataclass(frozen=True, slots=True)
class FormationErrors:
    """Per step (and run) and robot; phase1 per step (and run)."""

    radius_err_m: FloatArray
    spacing_err_rad: FloatArray
    phase1_err_rad: FloatArray


def formation_errors(
    bias_m: ComplexArray, target_m: ComplexArray, t_s: FloatArray, spec: FormationSpec,
    alive: NDArray[np.bool_] | None = None, dropout: Dropout = defaults.DROPOUT,
) -> FormationErrors:  # fmt: skip
    """Errors for bias points (T, ..., n) against targets (T,) at times (T,).

    With `alive` (T, n), each step is judged on the ring its alive robots fly
    (`FormationSpec.for_alive`): spacing from each alive robot to the next alive one,
    robot 1's phase error taken by the first alive robot; a robot that has left has no
    formation error (it is still counted in the separations, where it stopped)."""
    if alive is not None and not alive.all():
        return _errors_with_dropouts(bias_m, target_m, t_s, spec, alive, dropout)
    expand = (slice(None),) + (None,) * (bias_m.ndim - 1)
    rho_m, radial = polar_at_bias(bias_m, target_m[expand])
    # Δϕᵢ − Δϕᵢᵈ as the angle of e^{iϕᵢ₊₁}·e^{−iϕᵢ}·e^{−iΔϕᵢᵈ}: wrapped to (−π, π]
    spacing_err = np.angle(
        np.roll(radial, -1, axis=-1) * np.conj(radial) * np.exp(-1j * spec.spacing_rad)
    )
    desired1 = spec.desired_unit(0.0)[0] * np.exp(1j * spec.rotation_rad_s * t_s)
    phase1_err = np.angle(radial[..., 0] * np.conj(desired1[expand[:-1]]))
    return FormationErrors(rho_m - spec.rho_desired_m, spacing_err, phase1_err)


def _errors_with_dropouts(
    bias_m: ComplexArray, target_m: ComplexArray, t_s: FloatArray, spec: FormationSpec,
    alive: NDArray[np.bool_], dropout: Dropout,
) -> FormationErrors:  # fmt: skip
    radius = np.zeros(bias_m.shape)
    spacing = np.zeros(bias_m.shape)
    phase1 = np.zeros(bias_m.shape[:-1])
    masks, which = np.unique(alive, axis=0, return_inverse=True)
    for m, mask in enumerate(masks):
        rows = np.flatnonzero(which.reshape(-1) == m)
        members = np.flatnonzero(mask)
        if not len(members):
            continue
        ring = spec.for_alive(mask, dropout)
        expand = (slice(None),) + (None,) * (bias_m.ndim - 1)
        rho_m, radial = polar_at_bias(bias_m[rows], target_m[rows][expand])
        nxt = np.roll(members, -1)
        desired = ring.desired_phase_rad
        radius_rows = rho_m[..., members] - ring.rho_desired_m[members]
        spacing_rows = np.angle(
            radial[..., nxt] * np.conj(radial[..., members])
            * np.exp(-1j * (desired[nxt] - desired[members]))
        )  # fmt: skip
        anchor = members[0]
        desired_anchor = unit(desired[anchor] + ring.rotation_rad_s * t_s[rows])
        phase_rows = np.angle(radial[..., anchor] * np.conj(desired_anchor[expand[:-1]]))
        for j, robot in enumerate(members):
            radius[rows, ..., robot] = radius_rows[..., j]
            spacing[rows, ..., robot] = spacing_rows[..., j]
        phase1[rows] = phase_rows
    return FormationErrors(radius, spacing, phase1)


@dataclass(frozen=True)
class SettleThresholds:
    """The formation counts as settled while every error is strictly below these."""

    radius_err_m: float = defaults.SETTLE_RADIUS_ERR_M
    spacing_err_rad: float = defaults.SETTLE_SPACING_ERR_RAD
    phase1_err_rad: float = defaults.SETTLE_PHASE1_ERR_RAD

    def within(self, errors: FormationErrors) -> NDArray[np.bool_]:
        """Per step (and run): whether every error is below its threshold."""
        # written as "not below" so that a NaN error (a corrupted pose) is never settled
        return (
            (np.max(np.abs(errors.radius_err_m), axis=-1) < self.radius_err_m)
            & (np.max(np.abs(errors.spacing_err_rad), axis=-1) < self.spacing_err_rad)
            & (np.abs(errors.phase1_err_rad) < self.phase1_err_rad)
        )


@dataclass(frozen=True)
class RunMetrics:
    """Per run (arrays over the batch shape; 0-d for a single run). NaN settle time:
    never settled; +inf clearance: no obstacles."""

    settle_time_s: FloatArray
    final_radius_err_max_m: FloatArray
    final_spacing_err_max_rad: FloatArray
    final_phase1_err_rad: FloatArray
    min_obstacle_clearance_m: FloatArray
    min_robot_separation_m: FloatArray
    max_speed_m_s: FloatArray
    max_turn_rate_rad_s: FloatArray


class MetricsAccumulator:
    """Running metrics over steps 0..last, fed in consecutive blocks."""

    def __init__(
        self, spec: FormationSpec, dt_s: float, last_step: int, batch_shape: tuple[int, ...],
        thresholds: SettleThresholds | None = None, alive: NDArray[np.bool_] | None = None,
        dropout: Dropout = defaults.DROPOUT,
    ) -> None:  # fmt: skip
        """`alive` (last_step + 1, n): who is in the fleet at each step (events)."""
        self.spec, self.dt_s, self.last_step = spec, dt_s, last_step
        self.alive, self.dropout = alive, dropout
        self.thresholds = thresholds or SettleThresholds()
        self._last_bad_step = np.full(batch_shape, -1, dtype=np.int64)
        self._min_clearance_m = np.full(batch_shape, np.inf)
        self._min_separation_m = np.full(batch_shape, np.inf)
        self._max_speed_m_s = np.zeros(batch_shape)
        self._max_turn_rate_rad_s = np.zeros(batch_shape)
        self._final: FormationErrors | None = None
        self._next_step = 0

    def update(
        self, first_step: int, bias_m: ComplexArray, target_m: ComplexArray, v_m_s: FloatArray,
        w_rad_s: FloatArray, clearance_m: FloatArray, separation_m: FloatArray,
    ) -> FormationErrors:  # fmt: skip
        """Fold steps first_step.. (axis 0 of every array); returns their errors."""
        if first_step != self._next_step:
            raise ValueError(f"blocks must be consecutive: expected step {self._next_step}")
        count = bias_m.shape[0]
        self._next_step += count
        steps = np.arange(first_step, first_step + count)
        with np.errstate(invalid="ignore"):  # a NaN pose gives NaN errors: not settled
            alive = None if self.alive is None else self.alive[first_step : first_step + count]
            errors = formation_errors(
                bias_m, target_m, steps * self.dt_s, self.spec, alive, self.dropout
            )
        bad = ~self.thresholds.within(errors)
        expand = (slice(None),) + (None,) * (bad.ndim - 1)
        last_bad = np.max(np.where(bad, steps[expand], -1), axis=0)
        self._last_bad_step = np.maximum(self._last_bad_step, last_bad)
        # fmin/fmax: a robot with a corrupted (NaN) pose does not hide the others' values
        axes = (0, -1)
        self._min_clearance_m = np.fmin(self._min_clearance_m, np.fmin.reduce(clearance_m, axes))
        self._min_separation_m = np.fmin(self._min_separation_m, np.fmin.reduce(separation_m, axes))
        self._max_speed_m_s = np.fmax(self._max_speed_m_s, np.abs(v_m_s).max(axis=axes))
        self._max_turn_rate_rad_s = np.fmax(
            self._max_turn_rate_rad_s, np.abs(w_rad_s).max(axis=axes)
        )
        if self._next_step == self.last_step + 1:
            self._final = FormationErrors(
                errors.radius_err_m[-1], errors.spacing_err_rad[-1], errors.phase1_err_rad[-1]
            )
        return errors

    def result(self) -> RunMetrics:
        """The metrics of every run; all steps 0..last_step must have been folded."""
        if self._final is None:
            raise ValueError(
                f"metrics need steps up to {self.last_step}; got {self._next_step - 1}"
            )
        # settled from the step after the last bad one, if that step exists
        settled = self._last_bad_step < self.last_step
        # rounded so that step 2358 at dt 0.01 reads 23.58, not 23.580000000000002
        settle_time_s = np.where(
            settled, np.round((self._last_bad_step + 1) * self.dt_s, 9), np.nan
        )
        return RunMetrics(
            settle_time_s=settle_time_s,
            final_radius_err_max_m=np.max(np.abs(self._final.radius_err_m), axis=-1),
            final_spacing_err_max_rad=np.max(np.abs(self._final.spacing_err_rad), axis=-1),
            final_phase1_err_rad=np.abs(self._final.phase1_err_rad),
            min_obstacle_clearance_m=self._min_clearance_m,
            min_robot_separation_m=self._min_separation_m,
            max_speed_m_s=self._max_speed_m_s,
            max_turn_rate_rad_s=self._max_turn_rate_rad_s,
        )
