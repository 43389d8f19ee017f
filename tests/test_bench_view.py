"""`fleet bench view --json`: a tiny run of the real view, recorder and router has every
documented key, with values of the right type and range (never asserted as speeds)."""

import json
import math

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
