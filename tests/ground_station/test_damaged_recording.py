"""A recording damaged after it was written (cut short, or a message's bytes changed)
reads back with everything still readable in it, and says what it could not read."""

import math

import pytest
from tests_fleet_helpers import robot_state

from fleet.errors import FleetError
from fleet.keys import FleetKeys
from fleet.messages import encode
from fleet.mission import mission_from_scenario
from fleet.recording import EncodedSchema, McapRecorder, read_recording
from fleet.scenario_files import load_scenario
from ground_station.cli import main

HZ = 50.0
TICKS = 50


def write(path, bad_payloads=()):
    """paper-case-1's mission and a second of its five robots' states, a chunk each (so a
    file cut short keeps every chunk before the cut); `bad_payloads` go in as RobotStates
    of r1 after the good ones, as bytes damaged on the disk would read."""
    mission = mission_from_scenario(load_scenario("paper-case-1"), 0.0)
    keys = FleetKeys("lab")
    recorder = McapRecorder(path, keys, flush_period_s=0.0)
    recorder.record(keys.mission, encode(mission), mission.encoding(), 0)
    for k in range(TICKS):
        t = k / HZ
        for i, robot_id in enumerate(mission.ring):
            x = float(i) + 0.1 * t
            state = robot_state(
                robot_id, seq=k, stamp_s=t, x_m=x, y_m=0.0, theta_rad=0.0, bias_x_m=x,
                bias_y_m=0.0, radius_m=math.hypot(x, 0.0), phase_rad=0.0,
            )  # fmt: skip
            recorder.record(keys.robot_state(robot_id), encode(state), state.encoding(),
                            round(t * 1e9))  # fmt: skip
    schema = EncodedSchema("RobotState", "jsonschema", b"{}")  # the name picks the model
    for j, payload in enumerate(bad_payloads):
        recorder.record_encoded(keys.robot_state("r1"), schema, "json", payload,
                                round((1.0 + j / HZ) * 1e9))  # fmt: skip
    recorder.close()
    return 1 + TICKS * len(mission.ring)


def count(recorded):
    return sum(len(records) for records in recorded.values())


@pytest.mark.parametrize("cut_bytes", [1, 30])
def test_a_recording_cut_short_at_its_end_keeps_every_message(tmp_path, capsys, cut_bytes):
    path = tmp_path / "run.mcap"
    total = write(path)
    assert count(read_recording(path)) == total and capsys.readouterr().err == ""
    path.write_bytes(path.read_bytes()[:-cut_bytes])  # the summary and footer are at the end
    assert count(read_recording(path)) == total
    assert f"{path}: damaged or cut short after its first {total} messages" in (
        capsys.readouterr().err
    )
    assert main(["plot", str(path), "--out", str(tmp_path / "plots")]) == 0
    assert "wrote 7 plots" in capsys.readouterr().out


def test_a_recording_cut_in_its_middle_keeps_the_chunks_before_the_cut(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    total = write(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    kept = count(read_recording(path))
    assert 0.3 * total < kept < 0.7 * total, kept  # a chunk a message: about half are in
    assert f"damaged or cut short after its first {kept} messages" in capsys.readouterr().err


@pytest.mark.parametrize("offset", [0, 7, 19])  # bytes about the file's middle
def test_a_changed_byte_in_a_chunk_ends_the_reading_there_and_says_so(tmp_path, capsys, offset):
    """Each chunk's CRC is checked: a changed byte never passes as other values, and the
    chunks before it are kept (a chunk a message, as `write` makes them)."""
    path = tmp_path / "run.mcap"
    total = write(path)
    data = bytearray(path.read_bytes())
    at = len(data) // 2 + offset
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))
    kept = count(read_recording(path))
    assert 0.3 * total < kept < 0.7 * total, kept
    err = capsys.readouterr().err
    assert f"{path}: damaged or cut short after its first {kept} messages" in err


def test_a_damaged_message_is_skipped_and_named_and_the_rest_kept(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    good = robot_state("r1", seq=99, stamp_s=1.0).model_dump_json().encode()
    total = write(path, [b"{", good.replace(b'"stamp_s":1.0', b'"stamp_s":NaN')])
    recorded = read_recording(path)
    assert count(recorded) == total
    assert all(r.message.seq < TICKS for r in recorded["RobotState"])
    err = capsys.readouterr().err
    assert (
        f"{path}: 2 damaged message(s) skipped, the first RobotState on fleet/lab/robot/r1/state: (top level): Invalid JSON"
        in err
    )
    assert "Traceback" not in err and "errors.pydantic.dev" not in err


def test_a_file_that_is_no_recording_at_all_is_still_refused(tmp_path):
    path = tmp_path / "run.mcap"
    path.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    with pytest.raises(FleetError, match="not a readable fleet recording"):
        read_recording(path)
