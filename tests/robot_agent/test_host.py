"""`robot-agent host`: several agents in one real process, stopped together."""

import json
import signal

import pytest

from fleet.sim.processes import ChildGroup, command, nowhere_endpoint


def _config(folder, robot_id, motor="loopback://"):
    path = folder / f"{robot_id}.toml"
    path.write_text(f'robot_id = "{robot_id}"\nmotor_controller = "{motor}"\n')
    return str(path)


def test_one_agent_that_fails_stops_the_others_and_the_process_says_which(tmp_path):
    # r2 waits for a router that is not there; r1's motor controller cannot open
    configs = [_config(tmp_path, "r1", "/dev/zf-no-such-port"), _config(tmp_path, "r2")]
    argv = ["host", "--connect", nowhere_endpoint()]
    for path in configs:
        argv += ["--config", path]
    with ChildGroup(tmp_path / "logs") as children:
        host = children.start("host", command("robot_agent.cli", *argv))
        assert host.process.wait(60) == 2
        said = host.wait_for_line("robot-agent host: error:", 5)
    assert "r1: cannot open serial device /dev/zf-no-such-port" in said
    assert "r2" not in said.split("agents failed:")[1]  # r2 stopped, it did not fail


def test_sigterm_stops_every_agent_and_each_writes_its_figures(tmp_path):
    configs = [_config(tmp_path, f"r{k}") for k in (1, 2, 3)]
    argv = ["host", "--connect", nowhere_endpoint(), "--stats-dir", str(tmp_path / "stats")]
    for path in configs:
        argv += ["--config", path]
    with ChildGroup(tmp_path / "logs") as children:
        host = children.start("host", command("robot_agent.cli", *argv))
        for k in (1, 2, 3):
            line = host.wait_for_line(f"robot-agent r{k}: waiting for the router", 60)
            assert line.strip() == f"robot-agent r{k}: waiting for the router"  # whole lines
        host.signal(signal.SIGTERM)
        assert host.process.wait(30) == 0
    # stopped before their loops: no figures of a loop, but each agent's file, its share
    for k in (1, 2, 3):
        stats = json.loads((tmp_path / "stats" / f"r{k}.stats.json").read_text())
        assert stats["process_agents"] == 3 and stats["loop"] is None
        assert stats["rss_mb"] * 3 == pytest.approx(stats["process_rss_mb"])
        assert stats["process_rss_mb"] > 0


def test_a_robot_id_given_twice_is_refused_before_anything_starts(tmp_path, capsys):
    from robot_agent.cli import main

    path = _config(tmp_path, "r1")
    assert main(["host", "--config", path, "--config", path]) == 2
    assert "robot ids given more than once: r1" in capsys.readouterr().err


def test_from_python_3_12_a_host_of_several_agents_refuses_to_profile_them(
    tmp_path, capsys, monkeypatch
):
    """cProfile is built on sys.monitoring from 3.12: one profiler a process."""
    import sys

    from robot_agent.cli import main

    argv = ["host", "--config", _config(tmp_path, "r1"), "--config", _config(tmp_path, "r2"),
            "--profile-dir", str(tmp_path / "profiles")]  # fmt: skip
    monkeypatch.setattr(sys, "version_info", (3, 12, 0, "final", 0))
    assert main(argv) == 2
    assert "profile agents one to a process" in capsys.readouterr().err
