import argparse
import subprocess
import sys

import pytest


def _command_words(program, parser):
    """Every command and subcommand a parser has, as the words that name it."""
    words = [(program,)]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                words += [(program, *rest) for rest in _command_words(name, sub)]
    return words


def _every_command():
    from fleet.cli import build_parser as fleet_parser
    from ground_station.cli import build_parser as ground_parser
    from robot_agent.bringup.cli import build_parser as bringup_parser
    from robot_agent.cli import build_parser as agent_parser

    out = []
    for program, build in (("fleet", fleet_parser), ("robot-agent", agent_parser),
                           ("ground-station", ground_parser)):  # fmt: skip
        out += [(program, *words[1:]) for words in _command_words(program, build())]
    # `robot-agent check|calibrate`: the bring-up tools beside the agent's own options
    out += [words for words in _command_words("robot-agent", bringup_parser()) if len(words) > 1]
    out.append(("robot-agent", "host"))  # several agents in one process (simulation)
    return out


COMMANDS = _every_command()


def test_the_command_list_is_walked_from_the_parsers():
    # the list above is read from the parsers, so a new subcommand is in it by itself
    assert ("ground-station", "certs", "init") in COMMANDS
    assert ("fleet", "bench", "agent") in COMMANDS and ("ground-station", "view") in COMMANDS
    assert ("robot-agent", "check") in COMMANDS and ("robot-agent", "calibrate") in COMMANDS
    assert len(COMMANDS) == len(set(COMMANDS)) > 25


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


def _parsers():
    """(words, parser) for every command and subcommand."""
    from fleet.cli import build_parser as fleet_parser
    from ground_station.cli import build_parser as ground_parser
    from robot_agent.bringup.cli import build_parser as bringup_parser
    from robot_agent.cli import build_parser as agent_parser

    def walk(words, parser):
        yield words, parser
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                helps = {a.dest: a.help for a in action._choices_actions}
                for name, sub in action.choices.items():
                    yield from walk((*words, name), sub)
                    if not helps.get(name):
                        yield (*words, name), None  # no one-line description in the list

    for program, build in (("fleet", fleet_parser), ("robot-agent", agent_parser),
                           ("ground-station", ground_parser)):  # fmt: skip
        yield from walk((program,), build())
    yield from list(walk(("robot-agent",), bringup_parser()))[1:]


def test_every_subcommand_has_a_description_and_every_option_a_help_text():
    missing = []
    for words, parser in _parsers():
        name = " ".join(words)
        if parser is None:
            missing.append(f"{name}: no one-line description")
            continue
        for action in parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            if not action.help or action.help == argparse.SUPPRESS:
                flag = "/".join(action.option_strings) or action.dest
                missing.append(f"{name} {flag}: no help text")
    assert not missing, "\n".join(missing)
