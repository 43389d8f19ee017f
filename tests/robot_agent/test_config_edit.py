"""The bring-up tools' corrections written into the robot config: the operator's comments
and layout kept, the result a valid configuration, or the file left as it was."""

from __future__ import annotations

import os
import stat

import pytest

from fleet.errors import FleetError
from robot_agent.bringup.config_edit import update_robot_config
from robot_agent.config import parse_robot_config

CONFIG = """\
# Robot r1, the lab's first: keep this header
robot_id = "r1"
motor_controller = "loopback://"   # the simulated motor controller

[wheels]
# measured with calipers, then calibrated
wheel_radius_m = 0.033
wheel_separation_m = 0.16   # centre to centre of the tyres

[zenoh]
profile = "local"
"""


@pytest.fixture
def config_file(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text(CONFIG, encoding="utf-8")
    path.chmod(0o640)
    return path


def test_values_are_set_in_place_and_every_comment_survives(config_file):
    summary = update_robot_config(
        config_file,
        {
            "wheels": {"wheel_separation_m": 0.1648, "left_wheel_radius_multiplier": 0.992556},
            "wiring": {"left_motor_reversed": True},
        },
    )
    text = config_file.read_text(encoding="utf-8")
    assert text.startswith("# Robot r1, the lab's first: keep this header\n")
    assert 'motor_controller = "loopback://"   # the simulated motor controller\n' in text
    assert "# measured with calipers, then calibrated\nwheel_radius_m = 0.033\n" in text
    # the changed line keeps its place and its comment; the new key joins its table
    assert (
        "wheel_separation_m = 0.1648   # centre to centre of the tyres\n"
        "left_wheel_radius_multiplier = 0.992556\n\n[zenoh]\n"
    ) in text
    # the missing table is added at the end
    assert text.endswith('[zenoh]\nprofile = "local"\n\n[wiring]\nleft_motor_reversed = true\n')
    assert summary.splitlines() == [
        "wheels.wheel_separation_m: 0.16 → 0.1648",
        "wheels.left_wheel_radius_multiplier: (not set) → 0.992556",
        "wiring.left_motor_reversed: (not set) → true",
    ]


def test_the_result_is_the_same_config_with_the_changes(config_file):
    before = parse_robot_config(CONFIG, "robot.toml")
    update_robot_config(
        config_file, {"wheels": {"wheel_separation_m": 0.1648}, "wiring": {"swapped": True}}
    )
    after = parse_robot_config(config_file.read_text(encoding="utf-8"), "robot.toml")
    expected = before.model_copy(
        update={
            "wheels": before.wheels.model_copy(update={"wheel_separation_m": 0.1648}),
            "wiring": before.wiring.model_copy(update={"swapped": True}),
        }
    )
    assert after == expected


def test_floats_are_written_with_the_digits_they_need_and_no_more(config_file):
    value = 0.16 * 1.03  # 0.16480000000000003: those digits are the value
    update_robot_config(
        config_file, {"wheels": {"wheel_separation_m": value, "wheel_radius_m": 0.0331}}
    )
    after = parse_robot_config(config_file.read_text(encoding="utf-8"), "robot.toml")
    assert after.wheels.wheel_separation_m == value
    text = config_file.read_text(encoding="utf-8")
    assert f"wheel_separation_m = {value!r}   #" in text
    assert "wheel_radius_m = 0.0331\n" in text


def test_an_invalid_value_is_refused_and_the_file_left_byte_for_byte(config_file):
    before = config_file.read_bytes()
    with pytest.raises(FleetError, match=r"robot\.toml.*\n.*wheels\.wheel_separation_m"):
        update_robot_config(config_file, {"wheels": {"wheel_separation_m": -0.16}})
    with pytest.raises(FleetError, match=r"wiring\.swapped"):
        update_robot_config(config_file, {"wiring": {"swapped": "yes"}})
    assert config_file.read_bytes() == before
    assert sorted(p.name for p in config_file.parent.iterdir()) == ["robot.toml"]


def test_the_file_keeps_its_mode_and_nothing_is_left_beside_it(config_file):
    update_robot_config(config_file, {"wheels": {"wheel_separation_m": 0.1648}})
    assert stat.S_IMODE(config_file.stat().st_mode) == 0o640
    assert sorted(p.name for p in config_file.parent.iterdir()) == ["robot.toml"]


def test_no_change_leaves_the_file_untouched(config_file):
    os.utime(config_file, (1_000_000_000, 1_000_000_000))
    summary = update_robot_config(config_file, {"wheels": {"wheel_separation_m": 0.16}})
    assert summary == "no changes"
    assert config_file.stat().st_mtime == 1_000_000_000


def test_a_link_is_followed_and_kept(config_file):
    link = config_file.parent / "current.toml"
    link.symlink_to(config_file.name)
    update_robot_config(link, {"wheels": {"wheel_separation_m": 0.1648}})
    assert link.is_symlink()
    assert "wheel_separation_m = 0.1648" in config_file.read_text(encoding="utf-8")


def test_windows_line_endings_stay_windows_line_endings(config_file):
    config_file.write_bytes(CONFIG.replace("\n", "\r\n").encode("utf-8"))
    update_robot_config(config_file, {"wheels": {"left_wheel_radius_multiplier": 1.01}})
    data = config_file.read_bytes()
    assert b"left_wheel_radius_multiplier = 1.01\r\n" in data
    assert data.count(b"\n") == data.count(b"\r\n")


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"robot_id = \xff\n", "not UTF-8"),
        (b'robot_id = "r1"\n[wheels\n', "not valid TOML"),
        (b'robot_id = "r1"\nwheels = 3\nmotor_controller = "loopback://"\n', "not a table"),
    ],
)
def test_a_file_that_is_not_a_utf8_toml_config_is_named_in_the_error(tmp_path, content, message):
    path = tmp_path / "broken.toml"
    path.write_bytes(content)
    with pytest.raises(FleetError, match=f"broken\\.toml.*{message}|{message}.*broken\\.toml"):
        update_robot_config(path, {"wheels": {"wheel_separation_m": 0.1648}})
    assert path.read_bytes() == content


def test_a_missing_file_is_an_error_naming_it(tmp_path):
    with pytest.raises(FleetError, match=r"cannot read robot configuration .*absent\.toml"):
        update_robot_config(tmp_path / "absent.toml", {"wheels": {"wheel_radius_m": 0.033}})
