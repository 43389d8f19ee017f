"""The recorder's timeline in a lockstep run, on a real Zenoh session (no links: its own
puts come back to it): before the first tick a message lands at its own stamp, after it
at the fleet clock's newest time; a malformed or older tick moves nothing."""

from mcap.reader import make_reader
from waiting import eventually

from fleet.bus import FleetBus
from fleet.messages import RobotState, SimClock, TargetState
from ground_station.recorder import start_recording

ISOLATED = {
    "mode": "peer",
    "scouting": {"multicast": {"enabled": False}},
    "listen": {"endpoints": []},
    "connect": {"endpoints": []},
}


def robot_state(stamp_s: float, seq: int, robot_id: str = "r1") -> RobotState:
    return RobotState(
        robot_id=robot_id, seq=seq, stamp_s=stamp_s, x_m=0.0, y_m=0.0, theta_rad=0.0,
        bias_x_m=0.0, bias_y_m=0.0, phase_rad=0.0, radius_m=1.0, v_m_s=0.0, w_rad_s=0.0,
        mode="idle", reason="no mission", front_id=None, target_age_s=None,
        link="connected", rejected=0, deadline_misses=0,
    )  # fmt: skip


def test_a_lockstep_recording_logs_each_message_at_the_newest_tick_heard(tmp_path):
    path = tmp_path / "run.mcap"
    with FleetBus(ISOLATED, "v") as bus:
        keys = bus.keys
        recording = start_recording(bus, path, sim_time=True)

        def put(key, message=None, raw=None):
            before = (recording.recorded, recording.rejected)
            if raw is None:
                bus.publish(key, message)
            else:
                bus.put_raw(key, raw)
            # one at a time: each taken from its queue before the next is sent
            assert eventually(lambda: (recording.recorded, recording.rejected) != before)

        target = TargetState(seq=1, stamp_s=3.5, x_m=0.0, y_m=0.0, vx_m_s=0.0, vy_m_s=0.0,
                             source="model")  # fmt: skip
        put(keys.target, target)  # no tick yet: at its stamp
        put(keys.clock, SimClock(tick=0, t_s=10.0, period_s=0.02))  # at its own time
        put(keys.robot_state("r1"), robot_state(99.0, 1))  # at the tick, not its stamp
        put(keys.clock, raw=b'{"tick": "soon"}')  # malformed: counted, time unchanged
        put(keys.robot_state("r1"), robot_state(99.5, 2))
        put(keys.clock, SimClock(tick=1, t_s=10.02, period_s=0.02))
        put(keys.clock, SimClock(tick=0, t_s=10.0, period_s=0.02))  # older: at the newest
        put(keys.robot_state("r1"), robot_state(99.0, 3))
        put(keys.robot_state("r1"), robot_state(99.0, 4, robot_id="r2"))  # on another's key
        recording.close()
    assert recording.rejected == 2  # the malformed tick and the state on the wrong key
    with path.open("rb") as stream:
        logged = [(c.topic, m.log_time) for _, c, m in make_reader(stream).iter_messages()]
    assert logged == [
        (keys.target, 3_500_000_000),
        (keys.clock, 10_000_000_000),
        (keys.robot_state("r1"), 10_000_000_000),
        (keys.robot_state("r1"), 10_000_000_000),
        (keys.clock, 10_020_000_000),
        (keys.clock, 10_020_000_000),
        (keys.robot_state("r1"), 10_020_000_000),
    ]
