"""Option values are refused while the arguments are parsed, naming what was expected:
before any session, process or file is opened, never as a traceback later on."""

import pytest

from fleet.cli import main as fleet_main
from ground_station.cli import main as ground_main


@pytest.mark.parametrize(
    ("main", "argv", "complaint"),
    [
        (fleet_main, ["sim-clock", "--speedup", "abc"], "--speedup: takes a number or max"),
        (fleet_main, ["sim-clock", "--period-s", "0"], "--period-s: must be a positive"),
        (fleet_main, ["sim-clock", "--until-s", "nan"], "--until-s: must be a positive"),
        (fleet_main, ["sim-clock", "--start-timeout-s", "inf"], "--start-timeout-s"),
        (fleet_main, ["sim-clock", "--absolute-pose-hz", "-1"], "--absolute-pose-hz"),
        (fleet_main, ["sim-clock", "--pose-fix-latency-s", "-1"], "from 0 to 1e+09, got -1"),
        (fleet_main, ["sim", "paper-exp-1", "--monte-carlo", "2", "--seed", "-1"], "--seed"),
        (fleet_main, ["sim", "paper-case-1", "--speedup", "1e-300"], "from 0.001 to 1e+06"),
        (fleet_main, ["sim", "paper-case-1", "--pose-fix-std-m", "-1"], "--pose-fix-std-m"),
        (ground_main, ["monitor", "--once", "inf"], "--once: must be a positive"),
        (ground_main, ["record", "x.mcap", "--duration-s", "0"], "--duration-s"),
        (ground_main, ["run", "paper-exp-1", "--t0-s", "nan"], "--t0-s: must be a time"),
        (ground_main, ["mission", "push", "paper-case-1", "--t0-s", "1e12"], "--t0-s"),
        (ground_main, ["target", "--t0-s", "inf"], "--t0-s"),
        # finite, but past what a clock's wait, a message's bound or a counter can hold
        (ground_main, ["record", "x.mcap", "--duration-s", "1e10"], "up to 1e+09, got 1e10"),
        (ground_main, ["monitor", "--once", "1e308"], "--once: must be a positive time in s up"),
        (ground_main, ["run", "paper-exp-1", "--roster-hz", "1e308"], "rate in Hz up to 1000"),
        (
            ground_main,
            ["view", "x.mcap", "--view-backlog", "99999999999999999999"],
            "--view-backlog: must be from 1 to 1000000",
        ),
        (fleet_main, ["sim-clock", "--period-s", "1e308"], "period in s up to 10, got 1e308"),
        (fleet_main, ["sim-clock", "--until-s", "1e308"], "--until-s: must be a positive time"),
        (
            fleet_main,
            ["sim", "paper-case-1", "--distributed", "--absolute-pose-hz", "1e308"],
            "--absolute-pose-hz: must be a positive rate in Hz up to 1000",
        ),
    ],
)
def test_a_bad_value_is_refused_at_the_argument(capsys, main, argv, complaint):
    with pytest.raises(SystemExit) as stopped:
        main(argv)
    assert stopped.value.code == 2
    err = capsys.readouterr().err
    assert complaint in err and "Traceback" not in err


def test_a_lockstep_clock_refuses_more_ticks_than_a_run_may_have(capsys):
    # each value is within its bounds; together they are more ticks than a float counts
    argv = ["sim-clock", "--period-s", "5e-324", "--connect", "tcp/127.0.0.1:9"]
    assert fleet_main(argv) == 2
    assert "inf ticks; at most 10,000,000" in capsys.readouterr().err


def test_a_lockstep_clock_refuses_a_bad_participant_before_it_connects(capsys):
    assert fleet_main(["sim-clock", "--expect", "r1,R2", "--connect", "tcp/127.0.0.1:9"]) == 2
    assert "--expect robot id 'R2'" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("main", "argv", "complaint"),
    [
        (ground_main, ["record", "x.mcap", "--fleet-id", ""], "--fleet-id: fleet id ''"),
        (ground_main, ["run", "--no-router", "--listen", "tcp/127.0.0.1:9"], "--listen is where"),
        (ground_main, ["run", "paper-case-1", "--roster-hz", "3"],
         "--roster-hz 3: a roster every 0.333333 s is too slow"),
        (ground_main, ["run", "paper-case-1", "--roster-hz", "0"], "--roster-hz"),
        (fleet_main, ["sim", "paper-case-1", "--distributed", "--firmware",
                      "frame_fault_rate=2"], "--firmware: simulated firmware: frame_fault_rate"),
        (fleet_main, ["sim", "paper-case-1", "--distributed", "--firmware",
                      "physics_step_s=1e308"], "physics_step_s=1e+308: must be finite, > 0 and < 1"),
        (fleet_main, ["sim", "paper-case-1", "--distributed", "--firmware",
                      "frame_fault_rate=0.1", "--firmware", "frame_fault_rate=0.2"],
         "--firmware frame_fault_rate: given twice"),
        (fleet_main, ["sim", "paper-case-1", "--distributed", "--link-tcp", "bogus",
                      "--link-delayed-acks"],
         "--link-tcp, --link-delayed-acks: for emulated links only (--link-profile NAME)"),
        (fleet_main, ["sim", "paper-case-1", "--absolute-pose-hz", "30"],
         "--absolute-pose-hz: for --distributed runs only"),
        (fleet_main, ["sim", "paper-case-1", "--out", ""], "--out: an empty path"),
        (fleet_main, ["sim", "paper-case-1", "--distributed", "--fleet-id", "Lab"],
         "--fleet-id: fleet id 'Lab'"),
        (ground_main, ["certs", "init", "d", "--fleet-id", "A B", "--robots", "r1"],
         "--fleet-id: fleet id 'A B'"),
        (ground_main, ["certs", "init", "", "--fleet-id", "f", "--robots", "r1"], "empty path"),
    ],
)  # fmt: skip
def test_options_that_cannot_work_together_or_at_all_are_refused_first(capsys, main, argv,
                                                                       complaint):  # fmt: skip
    try:  # refused by argparse (SystemExit) or by the command (its return): 2 either way
        code = main(argv)
    except SystemExit as stopped:
        code = stopped.code
    assert code == 2
    assert complaint in capsys.readouterr().err
