"""An in-process simulated run as a fleet recording (`fleet sim SCENARIO --mcap`).

The simulator's trace becomes what a distributed run records: the mission, the target
(its motion model's position and velocity) and, for every robot still in the fleet, a
`RobotState` and a `SimTruth` each step (the simulator has no estimator: the state is the
truth), on the fleet's keys, with the view's frames at `view_hz` of simulated time drawn
from those messages as they are written (`FrameDrawer`), as `add_view_frames` draws a
lockstep fleet's recording. So
an in-process run, a distributed run and a live fleet open alike in Foxglove and in
`ground-station plot`. It costs more than the stepping does: off unless asked for.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fleet import defaults
from fleet.formation import FormationSpec
from fleet.keys import FleetKeys
from fleet.messages import FleetMessage, FleetStatus, RobotState, SimTruth, TargetState, encode
from fleet.mission import mission_from_scenario
from fleet.recording import McapRecorder
from fleet.scenario import Scenario
from fleet.sim.trace import Trace
from fleet.target import target_trajectory
from ground_station.view_rebuild import FrameDrawer


def write_run_mcap(path: Path, scenario: Scenario, t_s: np.ndarray, trace: Trace) -> int:
    """Write the run; returns the number of fleet messages recorded."""
    keys = FleetKeys(defaults.FLEET_ID)
    mission = mission_from_scenario(scenario, 0.0)
    ring = mission.ring
    spec = mission.formation.spec()
    alive = scenario.alive(t_s)
    target_m, velocity = target_trajectory(scenario.target, t_s)
    recorder = McapRecorder(path, keys)
    # the frames drawn as the messages are recorded, as from any lockstep recording
    # (`add_view_frames`), without reading the file back
    drawer = FrameDrawer(recorder, defaults.VIEW_HZ)
    recorded = 0

    def record(key: str, message: FleetMessage, t: float) -> None:
        nonlocal recorded
        log_ns = round(t * 1e9)
        drawer.before(log_ns)
        # built here from the trace, so valid already: recorded without decoding it again
        payload = encode(message)
        recorded += recorder.record(
            key, payload, message.encoding(), log_time_ns=log_ns, checked=message
        )
        drawer.feed(key, message)

    try:
        record(keys.mission, mission, 0.0)
        record(keys.status, FleetStatus(seq=0, stamp_s=0.0, state="running"), 0.0)
        for k, t in enumerate(t_s.tolist()):
            target = TargetState(
                seq=k, stamp_s=t, x_m=float(target_m[k].real), y_m=float(target_m[k].imag),
                vx_m_s=float(velocity[k].real), vy_m_s=float(velocity[k].imag), source="model",
            )  # fmt: skip
            record(keys.target, target, t)
            ring_now = spec.for_alive(alive[k], mission.formation.dropout)
            for i, robot_id in enumerate(ring):
                if not alive[k, i]:
                    continue  # it has left: it says nothing, as an agent that is gone
                for key, message in _robot_messages(
                    keys, robot_id, i, k, t, trace, complex(target_m[k]), ring_now, ring
                ):
                    record(key, message, t)
        drawer.finish()
    finally:
        recorder.close()
    return recorded


def _robot_messages(
    keys: FleetKeys, robot_id: str, i: int, k: int, t: float, trace: Trace, target: complex,
    ring_now: FormationSpec, ring: list[str],
) -> list[tuple[str, FleetMessage]]:  # fmt: skip
    position, bias = complex(trace.position_m[k, i]), complex(trace.bias_m[k, i])
    theta = math.remainder(float(trace.heading_rad[k, i]), math.tau)
    v, w = float(trace.v_m_s[k, i]), float(trace.w_rad_s[k, i])
    radial = bias - target
    front_id = None
    if not ring_now.is_anchor[i]:
        front_id = ring[int(ring_now.front_index[i])]
    state = RobotState(
        robot_id=robot_id, seq=k, stamp_s=t, x_m=position.real, y_m=position.imag,
        theta_rad=theta, bias_x_m=bias.real, bias_y_m=bias.imag,
        phase_rad=math.atan2(radial.imag, radial.real), radius_m=abs(radial), v_m_s=v,
        w_rad_s=w, mode="running", reason="", front_id=front_id, target_age_s=0.0,
        link="simulated", rejected=0, deadline_misses=0, sim_tick=k,
    )  # fmt: skip
    truth = SimTruth(
        robot_id=robot_id, stamp_s=t, x_m=position.real, y_m=position.imag, theta_rad=theta,
        v_m_s=v, w_rad_s=w, sim_tick=k,
    )  # fmt: skip
    return [(keys.robot_state(robot_id), state), (keys.truth(robot_id), truth)]
