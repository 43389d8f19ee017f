"""`fleet bench view --json`: a tiny run of the real view, recorder and router has every
documented key, with values of the right type and range (never asserted as speeds)."""

import json
import math
import os

from fleet.cli import main


def test_bench_view_tiny_run_reports_every_key(capsys):
    assert main(["bench", "view", "--json", "--sizes", "2", "--seconds", "1"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert {"view_cpu_percent", "live_bytes_per_s", "mcap_bytes_per_hour"} <= set(report)
    [cpu] = report["view_cpu_percent"]
    assert cpu["robots"] == 2 and math.isfinite(cpu["percent"]) and cpu["percent"] > 0
    for key in ("live_bytes_per_s", "mcap_bytes_per_hour"):
        [entry] = report[key]
        assert entry["robots"] == 2 and entry["value"] > 0, key  # a viewer read, a file grew
    [split] = report["view_cpu_by_thread_percent"]
    assert set(split["percent"]) == {"python", "zenoh", "server", "other"}
    assert sum(split["percent"].values()) <= cpu["percent"] + 1.0
    [messages] = report["viewer_messages_per_s"]
    # a frame at 20 Hz is a scene, /tf and two plot rows at least
    assert messages["robots"] == 2 and messages["value"] > 20 * 4 * 0.5
    [late] = report["player_late_max_s"]
    assert late["robots"] == 2 and 0.0 <= late["value"] < 10.0


def test_a_thread_and_a_process_stat_give_a_name_and_seconds(tmp_path):
    from fleet.sim.agent_bench.probes import stat_cpu_s

    ticks = os.sysconf("SC_CLK_TCK")
    # a thread name with a space and a parenthesis, as the kernel writes it
    stat = tmp_path / "stat"
    stat.write_text(f"42 (rx-0 (a) b) S 1 42 42 0 -1 4194560 10 0 0 0 {3 * ticks} {ticks} 0 0")
    assert stat_cpu_s(stat) == ("rx-0 (a) b", 4.0)
