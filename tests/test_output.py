"""Commands that write files make their folder or refuse in one line, never a traceback."""

import pytest

from fleet.cli import main as fleet_main
from fleet.errors import FleetError
from fleet.output import output_file, output_folder
from ground_station.cli import main as ground_main


def test_a_folder_is_made_with_its_parents_or_refused(tmp_path):
    made = output_folder(tmp_path / "a" / "b")
    assert made.is_dir()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(FleetError, match=f"cannot create output folder {blocker}"):
        output_folder(blocker)


def test_every_command_that_writes_a_folder_refuses_one_it_cannot_make(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert fleet_main(["sim", "paper-case-1", "--distributed", "--out", str(blocker)]) == 2
    assert ground_main(["certs", "init", str(blocker), "--fleet-id", "f", "--robots", "r1"]) == 2
    assert fleet_main(["bench", "agent", "--keep", str(blocker)]) == 2
    err = capsys.readouterr().err
    assert err.count("cannot create") == 3 and "Traceback" not in err
    assert blocker.read_text() == "x"


def test_a_file_to_write_later_is_checked_now(tmp_path):
    assert output_file(tmp_path / "stats.json", "--stats-out") == tmp_path / "stats.json"
    for bad in (tmp_path, tmp_path / "no" / "stats.json"):
        with pytest.raises(FleetError, match=r"--stats-out .* is a folder or in no folder"):
            output_file(bad, "--stats-out")
