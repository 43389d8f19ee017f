"""`fleet bench faults`: its parts on their own, and the whole command on a short run."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from firmware_bridge import fault_bench as serial_faults
from fleet.errors import FleetError
from fleet.sim import fault_bench

KEYS = {
    "dropout_detect_s", "reform_settle_s", "rejoin_settle_s", "router_restart_recover_s",
    "serial_reconnect_s", "estop_latency_ms", "fuzz_cases", "fuzz_crashes",
    "bad_wheel_commands", "details",
}  # fmt: skip


def test_serial_fuzz_reaches_the_command_path_and_never_sets_a_bad_wheel_speed():
    result = serial_faults.fuzz(2000, seed=4)
    assert (result["fuzz_crashes"], result["bad_wheel_commands"]) == (0, 0)
    assert result["wheel_setpoints"] == 4000
    # the frames were not all thrown away at the door: many pass every check, and the
    # non-finite wheel commands among them were refused with a FAULT
    assert result["rejected"] > 100 and result["accepted"] > 100 and result["faults_sent"] > 0


def test_bad_wheel_commands_in_a_record_are_counted(tmp_path):
    lines = [
        {"type": "Hello"},
        {"type": "SetWheelSpeeds", "left_rad_s": 1.0, "right_rad_s": math.nan},
        {"type": "SetWheelSpeeds", "left_rad_s": 1e9, "right_rad_s": 0.5},
    ]
    (tmp_path / "r1.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    assert fault_bench.bad_wheel_setpoints(tmp_path) == (2, 4)
    (tmp_path / "r1.jsonl").write_text("")
    with pytest.raises(FleetError, match="no wheel commands"):
        fault_bench.bad_wheel_setpoints(tmp_path)


def test_the_command_injects_every_fault_and_prints_the_record(tmp_path):
    argv = [
        sys.executable, "-m", "fleet.cli", "bench", "faults", "--json", "--repeats", "1",
        "--fuzz-s", "0.3", "--serial-fuzz-frames", "200", "--serial-gone-s", "0",
        "--keep", str(tmp_path),
    ]  # fmt: skip
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    record = json.loads(done.stdout)
    assert set(record) == KEYS
    faults = record["details"]["faults"]
    assert set(faults) == {"freeze", "kill", "partition", "ground station"}
    assert fault_bench.DROPOUTS == ("freeze", "kill", "partition")  # not the ground station
    assert record["dropout_detect_s"] == max(faults[k]["detect_s"] for k in fault_bench.DROPOUTS)
    assert 0.0 < record["dropout_detect_s"] <= fault_bench.AIM_DROPOUT_DETECT_S
    # the e-stop's wall-clock latency is a figure, judged against its aim by the bench (its
    # bound in fleet-clock ticks is asserted with the lockstep fleet): here, one e-stop
    # reached every robot per repeat, and the record reports the worst of them
    estops = record["details"]["estop_ms"]
    assert len(estops) == 1 and record["estop_latency_ms"] == max(estops)
    assert record["router_restart_recover_s"] >= 0
    assert 0.0 <= record["serial_reconnect_s"] < 10.0
    assert record["fuzz_cases"] > 200 and record["details"]["zenoh_fuzz_cases"] > 0
    assert (record["fuzz_crashes"], record["bad_wheel_commands"]) == (0, 0)
    assert record["details"]["wheel_setpoints_checked"] > 1000
    # the formation part, in process: hold keeps every survivor's slot, nothing to re-form;
    # redistribute moves r2 onto the slot next to where r3 stopped, and r3's body (a
    # repeller) holds it off for good
    policies = {r["policy"]: r["s"] for r in record["reform_settle_s"]}
    assert policies == {"hold": 0.0, "redistribute": None}
    assert record["details"]["settle_s"] < fault_bench.LEAVE_AT_S
    assert 0.0 < record["rejoin_settle_s"] < fault_bench.AFTER_S
    # the firmware records the bench judged are kept; the r3 killed with SIGKILL wrote
    # none (its commands are lost with it), the r3 started again did
    records = {p.stem for p in (tmp_path / "fleet" / "firmware").glob("*.jsonl")}
    assert records == {"r1", "r2", "r4", "r5", "r3-again"}
