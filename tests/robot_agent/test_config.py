import pytest

from fleet.errors import FleetError
from robot_agent.config import load_robot_config, parse_robot_config

GOOD = """
robot_id = "r1"
fleet_id = "lab"
motor_controller = "/dev/serial/by-id/usb-FTDI-if00"
initial_pose = [0.5, -1.0, 0.25]

[wheels]
wheel_radius_m = 0.035
wheel_separation_m = 0.17
left_wheel_radius_multiplier = 1.01

[zenoh]
profile = "wlan"
connect = ["tcp/192.0.2.10:7447"]
"""


def test_a_robot_config_is_read_with_its_wheel_geometry():
    config = parse_robot_config(GOOD, "robot.toml")
    assert config.robot_id == "r1" and config.initial_pose == (0.5, -1.0, 0.25)
    geometry = config.wheels.geometry()
    assert geometry.left_radius_m == pytest.approx(0.035 * 1.01)
    assert config.zenoh.profile == "wlan" and config.estimator.still_at_start_s == 1.0


def test_the_loop_runs_on_the_normal_scheduler_unless_a_realtime_priority_is_given():
    assert parse_robot_config(GOOD, "robot.toml").loop.realtime_priority is None
    text = GOOD.replace("[zenoh]", "[loop]\nrealtime_priority = 50\n\n[zenoh]")
    assert parse_robot_config(text, "robot.toml").loop.realtime_priority == 50


def test_first_pose_fix_is_an_initial_pose():
    text = GOOD.replace("[0.5, -1.0, 0.25]", '"first_pose_fix"')
    assert parse_robot_config(text, "robot.toml").initial_pose == "first_pose_fix"


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (('robot_id = "r1"', 'robot_id = "ground"'), "robot_id"),
        (('robot_id = "r1"', 'robot_id = "R 1"'), "robot_id"),
        (("wheel_radius_m = 0.035", "wheel_radius_m = -0.035"), "wheels.wheel_radius_m"),
        (("wheel_radius_m = 0.035", 'wheel_radius_m = "0.035"'), "wheels.wheel_radius_m"),
        (('profile = "wlan"', 'profile = "mesh"'), "zenoh.profile"),
        (("[wheels]", "[wheels]\nwheel_diameter = 0.07"), "wheels.wheel_diameter"),
        (('motor_controller = "/dev/serial/by-id/usb-FTDI-if00"\n', ""), "motor_controller"),
        (("[zenoh]", "[loop]\nrealtime_priority = 0\n[zenoh]"), "loop.realtime_priority"),
        (("[zenoh]", "[loop]\nrealtime_priority = 50.0\n[zenoh]"), "loop.realtime_priority"),
        (("[zenoh]", "[loop]\nrealtime_priority = 100\n[zenoh]"), "loop.realtime_priority"),
        (("tcp/192.0.2.10:7447", "tcp/192.0.2.10:74470"), "zenoh.connect"),
        (("[0.5, -1.0, 0.25]", "[2e6, -1.0, 0.25]"), "initial_pose"),
        (("wheel_radius_m = 0.035", "wheel_radius_m = 35.0"), "wheels.wheel_radius_m"),
        (
            ("left_wheel_radius_multiplier = 1.01", "left_wheel_radius_multiplier = 1000.0"),
            "wheels.left_wheel_radius_multiplier",
        ),
        (
            ("[zenoh]", "[timeouts]\ntelemetry_timeout_s = 1e300\n[zenoh]"),
            "timeouts.telemetry_timeout_s",
        ),
        (
            ("[zenoh]", "[estimator]\nstill_at_start_s = 1e300\n[zenoh]"),
            "estimator.still_at_start_s",
        ),
        (("/dev/serial/by-id/usb-FTDI-if00", "socket://host:notaport"), "motor_controller"),
        (("/dev/serial/by-id/usb-FTDI-if00", "loopback://seed=abc"), "motor_controller"),
        # finite, but past what the simulated firmware's arithmetic can take
        (
            ("/dev/serial/by-id/usb-FTDI-if00", "loopback://physics_step_s=1e308"),
            "physics_step_s=1e+308: must be finite, > 0 and < 1",
        ),
        (
            ("/dev/serial/by-id/usb-FTDI-if00", "loopback://wheel_separation_m=5e-324"),
            "wheel_separation_m=5e-324: must be finite, > 0.001 and < 10",
        ),
        (("tcp/192.0.2.10:7447", "192.0.2.10:7447"), "zenoh.connect"),
    ],
)
def test_a_bad_field_is_named_with_the_file(change, field):
    with pytest.raises(FleetError) as err:
        parse_robot_config(GOOD.replace(*change), "robot.toml")
    assert "robot.toml" in str(err.value) and field in str(err.value)


def test_a_missing_file_and_bad_toml_are_clear_errors(tmp_path):
    with pytest.raises(FleetError, match="cannot read"):
        load_robot_config(tmp_path / "nope.toml")
    (tmp_path / "bad.toml").write_text("robot_id = ")
    with pytest.raises(FleetError, match="not valid TOML"):
        load_robot_config(tmp_path / "bad.toml")


def test_a_config_that_is_not_utf8_text_is_a_clear_error(tmp_path):
    path = tmp_path / "r.toml"
    path.write_bytes(b'robot_id = "\xff"\n')
    with pytest.raises(FleetError, match="is not UTF-8 text"):
        load_robot_config(path)


def test_a_stats_file_it_could_never_write_is_refused_at_start(tmp_path, capsys):
    from robot_agent.cli import main

    config = tmp_path / "r.toml"
    config.write_text('robot_id = "r1"\nmotor_controller = "loopback://"\n')
    assert main(["--config", str(config), "--stats-out", str(tmp_path)]) == 2
    assert "--stats-out" in capsys.readouterr().err


def test_a_profile_missing_its_router_names_the_file_and_its_key(tmp_path, capsys):
    from robot_agent.cli import main

    config = tmp_path / "r.toml"
    config.write_text(
        'robot_id = "r1"\nmotor_controller = "loopback://"\n[zenoh]\nprofile = "wlan"\n'
    )
    assert main(["--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert str(config) in err and "[zenoh] connect" in err


def test_relative_zenoh_paths_are_taken_from_the_files_folder(tmp_path):
    folder = tmp_path / "etc"
    folder.mkdir()
    (folder / "r.toml").write_text(
        'robot_id = "r1"\nmotor_controller = "loopback://"\n[zenoh]\n'
        'config_file = "zenoh.json5"\ncerts = "/etc/zenoh-fleet/certs"\n'
    )
    zenoh = load_robot_config(folder / "r.toml").zenoh
    assert zenoh.config_file == folder / "zenoh.json5"
    assert str(zenoh.certs) == "/etc/zenoh-fleet/certs"  # absolute: as it is


@pytest.mark.parametrize(
    ("line", "said"),
    [
        ('initial_pose = [0.0, "a", 0.0]', "initial_pose: got [0.0, 'a', 0.0]: expected a list of 3"
         " numbers (item 2: expected a number, got 'a') or \"first_pose_fix\""),
        ('initial_pose = "somewhere"', "initial_pose: got 'somewhere': expected a list of 3 "
         'numbers or "first_pose_fix"'),
        ("initial_pose = [0.0, 0.0]", "item 3: missing (required field)"),
        ("[loop]\nrealtime_priority = 200", "loop.realtime_priority: must be less than or equal "
         "to 99, got 200"),
    ],
)  # fmt: skip
def test_a_bad_value_is_said_in_words_never_in_pydantics_type_names(line, said):
    text = 'robot_id = "r1"\nmotor_controller = "loopback://"\n' + line + "\n"
    with pytest.raises(FleetError) as caught:
        parse_robot_config(text, "r.toml")
    message = str(caught.value)
    assert said in message, message
    for internal in ("tuple[", "literal[", "constrained-", "function-", "union["):
        assert internal not in message, message


def test_an_unknown_motor_controller_option_lists_every_option_a_url_takes():
    text = 'robot_id = "r1"\nmotor_controller = "loopback://colour=red"\n'
    with pytest.raises(FleetError) as caught:
        parse_robot_config(text, "r.toml")
    known = str(caught.value).split("(known: ", 1)[1]
    assert known.startswith("seed, record, wheel_radius_m,") and "frame_fault_rate" in known
