"""What a recorded fleet run achieved: the summary and the six panels from `run.mcap`.

A fleet run is sampled on the agents' tick grid, t_k = k·dt from the mission's `t0_s`
(dt the loop period), each robot's latest state at or before t_k (lockstep runs land on
the grid exactly). Two truths are kept apart:

- what the controller achieved, on the poses the agents estimated and published, at
  their bias points, about the target each agent used (recovered from its reported
  radius and phase);
- what the robots really did, from `sim/truth`: the same errors about the true target,
  and the safety figures (obstacle clearance, robot separation), since safety is judged
  on where the robots really were; plus the EKF's error against the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fleet.errors import FleetError
from fleet.formation import repulsion_and_proximity
from fleet.law import bias_point, unit
from fleet.messages import Mission, RobotState, SimTruth
from fleet.output import output_folder
from fleet.recording import Recorded, read_recording
from fleet.scenario import RobotConfig, Scenario, StaticTarget, obstacle_set
from fleet.sim.metrics import FormationErrors, MetricsAccumulator, RunMetrics
from fleet.sim.trace import Trace
from fleet.target import target_trajectory


def _number(value: Any) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


@dataclass
class FleetRun:
    """A recorded run on the tick grid: arrays (T, n) in ring order."""

    mission: Mission
    t_s: np.ndarray  # formation time of each tick
    position_m: np.ndarray  # estimated axle centres (complex)
    heading_rad: np.ndarray
    bias_m: np.ndarray
    used_target_m: np.ndarray  # the target each agent used (complex), NaN if none
    v_m_s: np.ndarray
    w_rad_s: np.ndarray
    true_position_m: np.ndarray | None  # from sim/truth (complex), None outside simulation
    true_heading_rad: np.ndarray | None
    true_target_m: np.ndarray | None  # the mission's target model, if it has one
    # in the fleet at each tick, by the agents' own rule: a state fresher than the
    # mission's state_timeout_s (a robot that dropped out publishes nothing)
    alive: np.ndarray

    @property
    def dt_s(self) -> float:
        return 1.0 / self.mission.loop_hz

    def scenario(self) -> Scenario:
        """The run as a scenario (for the plots and the shared summary keys).

        Each robot starts where the mission put it in a simulation, and otherwise (a real
        fleet's mission has no initial poses) at its first estimated pose. The run is a
        record of what happened, not a scenario to run: it is not held to the rules a
        scenario's start must meet (robots apart, clear of obstacles), which real robots
        set down by hand need not have kept."""
        mission = self.mission
        poses = mission.initial_poses or {}
        robots = [
            RobotConfig(pose=poses.get(robot_id) or self._first_pose(i))
            for i, robot_id in enumerate(mission.ring)
        ]
        target = mission.target
        if target is None:
            first = self.used_target_m[0, 0] if self.used_target_m.size else 0.0
            first = first if np.isfinite(first) else 0.0
            target = StaticTarget(position_m=(float(first.real), float(first.imag)))
        steps = max(len(self.t_s) - 1, 1)
        return Scenario.model_construct(
            name=mission.mission_id, duration_s=steps * self.dt_s, dt_s=self.dt_s,
            formation=mission.formation, control=mission.control, target=target,
            robots=robots, obstacles=list(mission.obstacles),
        )  # fmt: skip

    def _first_pose(self, index: int) -> tuple[float, float, float]:
        """Robot `index`'s first estimated pose in the run, or the origin if it had none."""
        known = np.flatnonzero(np.isfinite(self.position_m[:, index]))
        if len(known) == 0:
            return (0.0, 0.0, 0.0)
        k = known[0]
        at = self.position_m[k, index]
        return (float(at.real), float(at.imag), float(self.heading_rad[k, index]))


def _hold(times: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Each grid time's latest sample at or before it (the first sample before any)."""
    index = np.clip(np.searchsorted(times, grid + 1e-9, side="right") - 1, 0, len(times) - 1)
    return values[index]


def _missions(recorded: dict[str, list[Recorded]]) -> list[Mission]:
    return [r.message for r in recorded.get("Mission", []) if isinstance(r.message, Mission)]


class MissionNotFlownError(FleetError):
    """A recorded mission whose robots' states all came before its start time."""

    def __init__(self, message: str, why: str) -> None:
        super().__init__(message)
        self.why = why


def load_fleet_run(
    path: Path, until_s: float | None = None, mission_id: str | None = None,
    recorded: dict[str, list[Recorded]] | None = None,
) -> FleetRun:  # fmt: skip
    """The run of one mission in a recording: `mission_id`'s, or the last one's. Where the
    recording holds several, its robots' states are those that name the mission, and the
    truths those within their time. `recorded`: the recording already read (else it is)."""
    if recorded is None:
        recorded = read_recording(path)
    missions = _missions(recorded)
    if not missions:
        raise FleetError(f"{path}: no mission was recorded")
    ids = list(dict.fromkeys(m.mission_id for m in missions))
    if mission_id is not None and mission_id not in ids:
        raise FleetError(f"{path}: no mission {mission_id!r} (it holds {', '.join(ids)})")
    chosen = mission_id or missions[-1].mission_id
    mission = [m for m in missions if m.mission_id == chosen][-1]
    several = len(ids) > 1
    state_records = recorded.get("RobotState", [])
    if several:  # the states that name this mission, not another's nor none
        state_records = [
            r for r in state_records
            if getattr(r.message, "mission_id", None) == mission.mission_id
        ]  # fmt: skip
    states = _by_robot(state_records, mission)
    if not any(states.values()):
        raise FleetError(f"{path}: no robot states were recorded for mission {chosen}")
    dt_s = 1.0 / mission.loop_hz
    last_s = max(s[-1].stamp_s for s in states.values() if s) - mission.t0_s
    if last_s < 0.0:  # pushed, then replaced (or the recording stopped) before its start
        why = f"its robots' last state came {-last_s:.1f} s before its start time"
        raise MissionNotFlownError(f"{path}: mission {chosen} never began: {why}", why)
    if until_s is not None:
        last_s = min(last_s, until_s)
    grid = np.arange(math.floor(last_s / dt_s + 1e-9) + 1) * dt_s
    n = len(mission.ring)
    shape = (len(grid), n)
    position = np.full(shape, np.nan + 0j)
    heading, v, w = np.full(shape, np.nan), np.zeros(shape), np.zeros(shape)
    bias, used_target = np.full(shape, np.nan + 0j), np.full(shape, np.nan + 0j)
    alive = np.zeros(shape, dtype=bool)
    for i, robot_id in enumerate(mission.ring):
        samples = [s for s in states[robot_id] if s.stamp_s - mission.t0_s <= last_s + 1e-9]
        if not samples:
            continue
        times = np.array([s.stamp_s - mission.t0_s for s in samples])
        rows = np.array([_state_row(s) for s in samples])
        held = _hold(times, rows, grid)
        age_s = grid - _hold(times, times, grid)
        alive[:, i] = (age_s >= -1e-9) & (age_s <= mission.state_timeout_s + 1e-9)
        position[:, i] = held[:, 0]
        heading[:, i] = held[:, 1].real
        bias[:, i] = held[:, 2]
        used_target[:, i] = held[:, 3]
        v[:, i], w[:, i] = held[:, 4].real, held[:, 5].real
    true_position = true_heading = None
    truth_records = recorded.get("SimTruth", [])
    if several:  # truths carry no mission: those within the mission's states' time
        first_s = min(s[0].stamp_s for s in states.values() if s)
        last_s_all = max(s[-1].stamp_s for s in states.values() if s)
        truth_records = [
            r for r in truth_records
            if first_s <= getattr(r.message, "stamp_s", -1.0) <= last_s_all
        ]  # fmt: skip
    truths = _by_robot(truth_records, mission)
    if any(truths.values()):
        true_position = np.full(shape, np.nan + 0j)
        true_heading = np.full(shape, np.nan)
        for i, robot_id in enumerate(mission.ring):
            samples = truths[robot_id]
            if not samples:
                continue
            times = np.array([s.stamp_s - mission.t0_s for s in samples])
            rows = np.array([complex(s.x_m, s.y_m) for s in samples])
            headings = np.array([s.theta_rad for s in samples])
            true_position[:, i] = _hold(times, rows, grid)
            true_heading[:, i] = _hold(times, headings, grid)
    true_target = None
    if mission.target is not None:
        true_target, _ = target_trajectory(mission.target, grid)
    return FleetRun(
        mission, grid, position, heading, bias, used_target, v, w, true_position,
        true_heading, true_target, alive,
    )  # fmt: skip


def _by_robot(records: list[Recorded], mission: Mission) -> dict[str, list[Any]]:
    """Each ring robot's messages in stamp order. A lockstep run's are its ticks': where
    any message carries a tick, those that carry none (an agent's connecting state, sent
    before its first tick) are left out."""
    out: dict[str, list[Any]] = {robot_id: [] for robot_id in mission.ring}
    for record in records:
        message = record.message
        assert isinstance(message, RobotState | SimTruth)
        if message.robot_id in out:
            out[message.robot_id].append(message)
    if any(s.sim_tick is not None for samples in out.values() for s in samples):
        out = {r: [s for s in samples if s.sim_tick is not None] for r, samples in out.items()}
    for samples in out.values():
        samples.sort(key=lambda s: s.stamp_s)
    return out


def _state_row(state: RobotState) -> list[complex]:
    if state.x_m is None or state.y_m is None or state.theta_rad is None:
        unknown = complex(np.nan, np.nan)
        return [unknown, complex(np.nan), unknown, unknown, complex(0.0), complex(0.0)]
    bias = complex(state.bias_x_m or 0.0, state.bias_y_m or 0.0)
    if state.radius_m is None or state.phase_rad is None:
        target = complex(np.nan, np.nan)
    else:
        target = bias - state.radius_m * complex(
            math.cos(state.phase_rad), math.sin(state.phase_rad)
        )
    return [
        complex(state.x_m, state.y_m), complex(state.theta_rad), bias, target,
        complex(state.v_m_s), complex(state.w_rad_s),
    ]  # fmt: skip


def _metrics(
    run: FleetRun, bias_m: np.ndarray, target_m: np.ndarray, clearance_m: np.ndarray,
    separation_m: np.ndarray,
) -> tuple[RunMetrics, FormationErrors]:  # fmt: skip
    """Run metrics for bias points about per-robot targets (T, n), on the tick grid."""
    steps = len(run.t_s) - 1
    formation = run.mission.formation
    accumulator = MetricsAccumulator(
        formation.spec(), run.dt_s, steps, (), alive=None if run.alive.all() else run.alive,
        dropout=formation.dropout,
    )  # fmt: skip
    # errors depend on p̄ = p' − p₀ only: pass the relative positions about a zero target
    errors = accumulator.update(
        0, bias_m - target_m, np.zeros(len(run.t_s), dtype=np.complex128), run.v_m_s,
        run.w_rad_s, clearance_m, separation_m,
    )  # fmt: skip
    return accumulator.result(), errors


def summarise(run: FleetRun, wall_s: float) -> dict[str, Any]:
    """The in-process summary's keys for the controller's view, plus the truth's."""
    mission, g = run.mission, run.mission.control.gains()
    est_bias = bias_point(run.position_m, unit(np.nan_to_num(run.heading_rad)), g.bias_m)
    used_target = run.used_target_m
    est_prox = repulsion_and_proximity(est_bias, obstacle_set(mission.obstacles), g)[1]
    result, _ = _metrics(
        run, est_bias, used_target, est_prox.obstacle_clearance_m, est_prox.robot_separation_m
    )
    duration_s = float(run.t_s[-1])
    summary: dict[str, Any] = {
        "scenario": mission.mission_id,
        "robots": len(mission.ring),
        "duration_s": duration_s,
        "dt_s": run.dt_s,
        "spacing_law": mission.formation.spacing_law,
        "repulsion": mission.control.repulsion,
        "settle_time_s": _number(result.settle_time_s),
        "final": {
            "radius_err_max_m": _number(result.final_radius_err_max_m),
            "spacing_err_max_rad": _number(result.final_spacing_err_max_rad),
            "phase1_err_rad": _number(result.final_phase1_err_rad),
        },
        "min_obstacle_clearance_m": None,
        "min_robot_separation_m": None,
        "max_speed_m_s": _number(result.max_speed_m_s),
        "max_turn_rate_rad_s": _number(result.max_turn_rate_rad_s),
        "sim_wall_time_s": wall_s,
        "realtime_factor": duration_s / wall_s if wall_s > 0 else None,
    }
    if run.true_position_m is not None and run.true_heading_rad is not None:
        true_bias = bias_point(run.true_position_m, unit(run.true_heading_rad), g.bias_m)
        true_target = run.true_target_m[:, None] if run.true_target_m is not None else used_target
        prox = repulsion_and_proximity(true_bias, obstacle_set(mission.obstacles), g)[1]
        truth, _ = _metrics(
            run, true_bias, np.broadcast_to(true_target, true_bias.shape),
            prox.obstacle_clearance_m, prox.robot_separation_m,
        )  # fmt: skip
        localization_m = np.abs(run.position_m - run.true_position_m)
        summary.update(
            truth_final={
                "radius_err_max_m": _number(truth.final_radius_err_max_m),
                "spacing_err_max_rad": _number(truth.final_spacing_err_max_rad),
                "phase1_err_rad": _number(truth.final_phase1_err_rad),
            },
            truth_settle_time_s=_number(truth.settle_time_s),
            min_obstacle_clearance_m=_number(truth.min_obstacle_clearance_m),
            min_robot_separation_m=_number(truth.min_robot_separation_m),
            localization_err_max_m=_number(np.nanmax(localization_m)),
            localization_err_final_m=_number(np.nanmax(localization_m[-1])),
        )
    return summary


def errors_and_trace(run: FleetRun) -> tuple[FormationErrors, Trace, np.ndarray]:
    """What the six panels draw: errors, a trace of the estimated run, the target path."""
    g = run.mission.control.gains()
    bias = bias_point(run.position_m, unit(np.nan_to_num(run.heading_rad)), g.bias_m)
    prox = repulsion_and_proximity(bias, obstacle_set(run.mission.obstacles), g)[1]
    _, errors = _metrics(
        run, bias, run.used_target_m, prox.obstacle_clearance_m, prox.robot_separation_m
    )
    steps = len(run.t_s) - 1
    trace = Trace(steps, (len(run.mission.ring),))
    trace.position_m[:] = run.position_m
    trace.heading_rad[:] = run.heading_rad
    trace.bias_m[:] = bias
    trace.v_m_s[:] = run.v_m_s
    trace.w_rad_s[:] = run.w_rad_s
    trace.clearance_m[:] = prox.obstacle_clearance_m
    trace.separation_m[:] = prox.robot_separation_m
    target = run.true_target_m
    if target is None:
        target = np.nanmean(run.used_target_m, axis=1)
    return errors, trace, target


def plot_recording(
    path: Path, out_dir: Path, mission_id: str | None = None
) -> dict[str, tuple[Path, list[Path]]]:
    """The simulator's six panels (and the overview) from a recording: of `mission_id`
    into `out_dir`, or of each mission it holds (into a folder per mission id where it
    holds several). Mission id → (its folder, the files written), or → the reason it was
    not drawn: a mission of several that never began (replaced before its start time);
    one named, or the only one, that never began is an error, as is none drawn."""
    recorded = read_recording(path)  # once, for every mission in it
    ids = (
        [mission_id]
        if mission_id
        else list(dict.fromkeys(m.mission_id for m in _missions(recorded)))
    )
    if not ids:
        raise FleetError(f"{path}: no mission was recorded")
    drawn: dict[str, tuple[Path, list[Path]] | str] = {}
    for mid in ids:
        folder = out_dir if len(ids) == 1 else out_dir / mid
        try:
            run = load_fleet_run(path, mission_id=mid, recorded=recorded)
        except MissionNotFlownError as err:
            if len(ids) == 1:
                raise
            drawn[mid] = f"not drawn: it never began ({err.why})"
            continue
        drawn[mid] = (folder, plot_fleet_run(run, folder))
    if all(isinstance(result, str) for result in drawn.values()):
        raise FleetError(f"{path}: none of its missions ({', '.join(ids)}) ever began")
    return drawn


def plot_fleet_run(run: FleetRun, out_dir: Path) -> list[Path]:
    """The simulator's six panels (and the overview) of a loaded run."""
    from fleet.sim import plots

    output_folder(out_dir)
    errors, trace, target = errors_and_trace(run)
    return plots.plot_run(out_dir, run.scenario(), run.t_s, target, trace, errors)
