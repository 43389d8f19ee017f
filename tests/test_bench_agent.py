"""`fleet bench agent --json`: a tiny run of real agent processes has every documented key,
with values of the right type and range (speeds are measured, never asserted here)."""

import json
import math
import os
import sys

import pytest

from fleet.cli import main
from fleet.sim import link_hosts

KEYS = {
    "tick_p50_ms",
    "tick_p99_ms",
    "agent_tick_p50_ms",
    "agent_tick_p99_ms",
    "jitter_p99_ms",
    "target_age_p50_ms",
    "target_age_p99_ms",
    "zenoh_oneway_p99_ms",
    "estop_latency_ms",
    "monitor_estop_ms",
    "monitor_estop_p50_ms",
    "estop_command_cold_ms",
    "estop_command_warm_ms",
    "agent_rss_mb",
    "agent_start_s",
    "fleets",
    "lockstep_realtime_factor",
    "python",
    "backend",
    "link_profile",
}


def _positive(value):
    return isinstance(value, float) and math.isfinite(value) and value > 0


@pytest.mark.parametrize("backend", ["loopback", "sim-pty"])
def test_bench_agent_tiny_run_reports_every_key(backend, capsys):
    # as root (CI is), the loopback fleet's agents are hosts of their own on busy WLAN
    # links, and the operator's e-stops go over them
    links = backend == "loopback" and link_hosts.missing() is None
    code = main(
        [
            "bench", "agent", "--json", "--sizes", "2", "--seconds", "1",
            "--lockstep-sizes", "2", "--lockstep-duration-s", "1", "--repeats", "1",
            "--backend", backend, "--estop-rounds", "1" if backend == "loopback" else "0",
            *(["--link-profile", "wlan-busy"] if links else []),
        ]
    )  # fmt: skip
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) == KEYS
    assert report["backend"] == backend
    assert report["link_profile"] == ("wlan-busy" if links else None)
    if backend == "sim-pty":  # the firmware in a process of its own: nothing simulated in
        assert report["agent_tick_p99_ms"] == report["tick_p99_ms"]  # the agent's tick
    else:
        assert report["agent_tick_p99_ms"] < report["tick_p99_ms"]
    operator = {"monitor_estop_ms", "monitor_estop_p50_ms", "estop_command_cold_ms",
                "estop_command_warm_ms"}  # fmt: skip
    for key in KEYS - {"fleets", "lockstep_realtime_factor", "jitter_p99_ms", "python",
                       "backend", "link_profile"} - operator:  # fmt: skip
        assert _positive(report[key]), (key, report[key])
    # the operator's e-stops: measured with --estop-rounds 1 (the monitor's key once, the
    # command twice), not run with 0
    for key in operator:
        if backend == "loopback":
            assert _positive(report[key]), (key, report[key])
        else:
            assert report[key] is None, (key, report[key])
    assert isinstance(report["jitter_p99_ms"], float) and report["jitter_p99_ms"] >= 0
    assert report["tick_p50_ms"] <= report["tick_p99_ms"]
    # the agent's own part is the whole less the simulated MCU's, tick by tick
    assert report["agent_tick_p50_ms"] <= report["agent_tick_p99_ms"]
    assert report["agent_tick_p50_ms"] <= report["tick_p50_ms"]
    assert report["agent_tick_p99_ms"] <= report["tick_p99_ms"]
    assert report["python"] == sys.version
    assert report["target_age_p50_ms"] <= report["target_age_p99_ms"]
    assert report["agent_rss_mb"] < 10_000

    assert [fleet["robots"] for fleet in report["fleets"]] == [2]
    for fleet in report["fleets"]:
        assert set(fleet) == {"robots", "deadline_miss_rate", "cpu_percent"}
        assert 0.0 <= fleet["deadline_miss_rate"] <= 1.0
        # 100 % is one core: the agents use some, and no more than the machine has
        assert 0.0 < fleet["cpu_percent"] <= 120.0 * (os.cpu_count() or 1)

    assert [run["robots"] for run in report["lockstep_realtime_factor"]] == [2]
    for run in report["lockstep_realtime_factor"]:
        assert set(run) == {"robots", "factor"}
        assert _positive(run["factor"])


@pytest.mark.parametrize("bad", ["0", "100", "fifty"])
def test_bench_agent_refuses_a_realtime_priority_linux_does_not_take(bad, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["bench", "agent", "--realtime-priority", bad])
    assert exit_.value.code == 2
    assert "--realtime-priority" in capsys.readouterr().err
