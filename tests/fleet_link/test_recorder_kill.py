"""A recorder killed mid-run (SIGKILL: no chance to finish the file) leaves a recording
that reads back, with the mcap library, up to its last flushed chunk: what is lost is at
most the last flush period."""

import signal
import time

from waiting import eventually

from fleet.bus import FleetBus
from fleet.messages import TargetState
from fleet.recording import FLUSH_PERIOD_S, read_recording
from fleet.sim.processes import ChildGroup, command
from fleet.zenoh_config import client_config_dict

RATE_HZ = 50.0


def test_a_killed_recorder_loses_at_most_its_last_flush_period(router, tmp_path):
    out = tmp_path / "run.mcap"
    sent_at: dict[int, float] = {}
    with ChildGroup(tmp_path / "logs") as children:
        recorder = children.start(
            "recorder",
            command("ground_station.cli", "record", str(out), "--connect", router,
                    "--fleet-id", "kill"),
        )  # fmt: skip
        recorder.wait_for_line("recording: ", 60.0)
        with FleetBus(client_config_dict("local", [router]), "kill") as bus:
            bus.declare_stream(bus.keys.target, TargetState)
            seq = 0

            def publish() -> None:
                nonlocal seq
                stamp_s = time.time()
                bus.publish(bus.keys.target, TargetState(
                    seq=seq, stamp_s=stamp_s, x_m=0.0, y_m=0.0, vx_m_s=0.0, vy_m_s=0.0,
                    source="model",
                ))  # fmt: skip
                sent_at[seq] = time.monotonic()
                seq += 1
                time.sleep(1.0 / RATE_HZ)

            def flushed() -> bool:
                return bool(read_recording(out).get("TargetState"))

            # until the recorder has flushed a chunk, then kill it between two flushes
            assert eventually(lambda: publish() or flushed(), 60.0)
            for _ in range(round(0.7 * RATE_HZ)):
                publish()
            killed_s = time.monotonic()
            recorder.signal(signal.SIGKILL)
            assert recorder.process.wait(10.0) == -signal.SIGKILL
    recorded = [r.message.seq for r in read_recording(out)["TargetState"]]
    assert recorded, "nothing came back"
    first = recorded[0]
    assert recorded == list(range(first, first + len(recorded)))  # nothing missing inside
    lost_s = killed_s - sent_at[recorded[-1]]
    # a chunk goes out at most FLUSH_PERIOD_S after the previous one; 0.5 s for a loaded
    # machine's scheduling of the recorder's 20 ms drain
    assert 0.0 <= lost_s <= FLUSH_PERIOD_S + 0.5
