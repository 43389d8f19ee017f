import subprocess
import sys

import pytest

COMMANDS = [
    ("fleet",), ("fleet", "sim"), ("fleet", "schema"), ("fleet", "sim-clock"),
    ("fleet", "bench"), ("robot-agent",), ("ground-station",),
    *[("ground-station", sub) for sub in (
        "router", "run", "mission", "target", "monitor", "estop", "clear", "start", "stop",
        "record", "plot",
    )],
    ("ground-station", "mission", "push"),
]  # fmt: skip


def _main(program):
    if program == "fleet":
        from fleet.cli import main
    elif program == "robot-agent":
        from robot_agent.cli import main
    else:
        from ground_station.cli import main
    return main


@pytest.mark.parametrize("words", COMMANDS, ids=" ".join)
def test_every_command_has_help(words, capsys):
    with pytest.raises(SystemExit) as exit_:
        _main(words[0])([*words[1:], "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage:") and "-h, --help" in out


@pytest.mark.parametrize("module", ["fleet.cli", "robot_agent.cli", "ground_station.cli"])
def test_the_installed_commands_answer_help(module):
    result = subprocess.run(
        [sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=60,
        check=False,
    )  # fmt: skip
    assert result.returncode == 0 and result.stdout.startswith("usage:")


def test_fleet_schema_prints_every_message_with_its_key():
    import json

    result = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "schema"], capture_output=True, text=True,
        timeout=60, check=True,
    )  # fmt: skip
    catalogue = json.loads(result.stdout)
    assert catalogue["TargetState"]["key"] == "fleet/{fleet_id}/ground/target"
    assert catalogue["RobotState"]["schema"]["title"] == "RobotState"


def test_a_wildcard_or_malformed_feed_key_is_refused_before_anything_starts():
    done = subprocess.run(
        [sys.executable, "-m", "ground_station.cli", "target", "--from", "a//b"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "--from: key 'a//b' must be one key" in done.stderr
