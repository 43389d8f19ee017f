import json
import math

import pytest

from fleet import defaults
from fleet.errors import FleetError
from fleet.keys import FleetKeys, check_feed_key, check_id
from fleet.messages import (
    MESSAGE_TYPES,
    PROCESS_SESSION_ID,
    Command,
    MessageRejectedError,
    Mission,
    RobotState,
    TargetState,
    decode,
    encode,
    schema_catalogue,
)
from fleet.mission import load_mission


def robot_state(**overrides):
    fields = dict(
        robot_id="r1",
        seq=3,
        stamp_s=12.5,
        x_m=1.0,
        y_m=-2.0,
        theta_rad=0.5,
        bias_x_m=1.1,
        bias_y_m=-1.9,
        phase_rad=0.2,
        radius_m=0.9,
        v_m_s=0.1,
        w_rad_s=-0.2,
        mode="running",
        reason="",
        front_id=None,
        target_age_s=0.01,
        link="connected",
        rejected=0,
        deadline_misses=0,
    )
    fields.update(overrides)
    return RobotState(**fields)


def test_a_message_round_trips_and_names_its_schema_in_the_encoding():
    state = robot_state()
    assert decode(RobotState, encode(state), "application/json;RobotState") == state
    assert RobotState.encoding() == "application/json;RobotState"
    assert state.schema_version == 1
    assert state.session_id == PROCESS_SESSION_ID


def test_unknown_fields_are_ignored_so_a_newer_sender_can_add_some():
    data = json.loads(encode(robot_state()))
    data["battery_v"] = 11.9
    assert decode(RobotState, json.dumps(data).encode()).robot_id == "r1"


@pytest.mark.parametrize(
    ("mutate", "kind"),
    [
        (lambda d: d.update(x_m="1.0"), "invalid"),  # a number written as a string
        (lambda d: d.update(x_m=1e300), "invalid"),  # absurd magnitude
        (lambda d: d.update(mode="flying"), "invalid"),
        (lambda d: d.update(robot_id="R1!"), "invalid"),
        (lambda d: d.update(schema_version=2), "invalid"),
        (lambda d: d.pop("seq"), "invalid"),
        (lambda d: d.update(seq=1.5), "invalid"),
    ],
)
def test_fields_are_validated_strictly(mutate, kind):
    data = json.loads(encode(robot_state()))
    mutate(data)
    with pytest.raises(MessageRejectedError) as err:
        decode(RobotState, json.dumps(data).encode())
    assert err.value.kind == kind


@pytest.mark.parametrize("bad", [b"NaN", b"Infinity", b"-Infinity"])
def test_nan_and_infinities_are_refused(bad):
    payload = encode(robot_state()).replace(b'"x_m":1.0', b'"x_m":' + bad)
    assert bad in payload
    with pytest.raises(MessageRejectedError):
        decode(RobotState, payload)


def test_garbage_wrong_schema_and_oversize_are_rejected_by_kind():
    with pytest.raises(MessageRejectedError) as err:
        decode(RobotState, b"\xff\x00garbage")
    assert err.value.kind == "json"
    with pytest.raises(MessageRejectedError) as err:
        decode(RobotState, encode(robot_state()), "application/json;TargetState")
    assert err.value.kind == "schema"
    with pytest.raises(MessageRejectedError) as err:
        decode(RobotState, b" " * (defaults.MESSAGE_MAX_BYTES + 1))
    assert err.value.kind == "oversize"


def test_schema_catalogue_names_every_message_with_its_key_and_schema():
    catalogue = schema_catalogue()
    assert set(catalogue) == {model.__name__ for model in MESSAGE_TYPES}
    assert catalogue["RobotState"]["key"] == "fleet/{fleet_id}/robot/{robot_id}/state"
    required = set(catalogue["RobotState"]["schema"]["required"])
    assert {"robot_id", "seq", "stamp_s", "x_m", "mode", "front_id", "link"} <= required
    assert catalogue["Command"]["schema"]["properties"]["action"]["enum"] == [
        "start",
        "stop",
        "estop",
        "clear",
    ]


def test_every_key_template_matches_the_key_layout():
    keys = FleetKeys("lab")
    spelled = {
        "RobotState": keys.robot_state("r7"),
        "TargetState": keys.target,
        "Mission": keys.mission,
        "Command": keys.cmd,
        "FleetStatus": keys.status,
        "FleetRoster": keys.roster,
        "PoseFix": keys.pose_fix("r7"),
        "PositionFix": keys.target_fix,
        "SimTruth": keys.truth("r7"),
        "SimClock": keys.clock,
    }
    for model in MESSAGE_TYPES:
        template = model.key_template.format(fleet_id="lab", robot_id="r7")
        assert template == spelled[model.__name__]


def test_ids_are_checked_and_reserved_words_refused():
    assert check_id("r_1-a") == "r_1-a"
    for bad in ("", "R1", "a" * 33, "r/1", "r 1"):
        with pytest.raises(FleetError, match="must match"):
            check_id(bad)
    for reserved in ("ground", "router", "monitor", "ca", "world", "target"):
        with pytest.raises(FleetError, match="reserved"):
            check_id(reserved)
    with pytest.raises(FleetError):
        FleetKeys("Bad Fleet")


def test_robot_of_reads_the_robot_from_its_keys_only():
    keys = FleetKeys("f")
    assert keys.robot_of(keys.robot_state("r2")) == "r2"
    assert keys.robot_of(keys.truth("r3")) == "r3"
    assert keys.robot_of(keys.alive_robot("r4")) == "r4"
    assert keys.robot_of("fleet/other/robot/r2/state") is None
    assert keys.robot_of(keys.target) is None


def test_a_scenario_becomes_a_mission_with_ring_ids_and_poses():
    mission = load_mission("paper-case-1", t0_s=100.0)
    assert mission.ring == ["r1", "r2", "r3", "r4", "r5"]
    assert mission.initial_poses["r2"] == (4.0, -2.0, math.pi)
    assert mission.t0_s == 100.0 and mission.loop_hz == defaults.LOOP_HZ
    assert decode(Mission, encode(mission)) == mission
    assert dict(mission.ring_slot) == {"r1": 0, "r2": 1, "r3": 2, "r4": 3, "r5": 4}
    assert "ring_slot" not in json.loads(encode(mission))  # not sent: not a field
    # a copy with another ring has that ring's slots, never the original's
    renamed = mission.model_copy(update={"ring": ["a", "b", "c", "d", "e"], "initial_poses": None})
    assert renamed.ring_slot["e"] == 4 and "r1" not in renamed.ring_slot


def test_a_mission_message_whose_ring_cannot_fly_its_formation_is_rejected():
    """A ring with more robots than radii, or a robot twice, would break every reader's
    formation (the agents', the view's): the message is refused where it is parsed."""
    mission = load_mission("paper-case-1", t0_s=0.0)
    data = json.loads(encode(mission))
    for ring, why in ((["r1", "r2", "r3", "r4", "r5", "r6"], "one radius per robot"),
                      (["r1", "r1", "r3", "r4", "r5"], "names a robot twice")):  # fmt: skip
        payload = json.dumps(dict(data, ring=ring, initial_poses=None)).encode()
        with pytest.raises(MessageRejectedError, match=why):
            decode(Mission, payload, mission.encoding())


def test_a_mission_file_is_validated_with_one_clear_error(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text(
        'mission_id = "demo"\nring = ["r1", "ground"]\n[formation]\nradii_m = [1.0, 1.0]\n'
        "spacings_rad = [3.141592653589793, 3.141592653589793]\nphase1_rad = 0.0\n"
    )
    with pytest.raises(FleetError, match=r"m\.toml.*reserved"):
        load_mission(path, 0.0)
    path.write_text(path.read_text().replace('"ground"', '"r2"') + "[runtime]\nloop_hz = 20.0\n")
    mission = load_mission(path, 5.0)
    assert mission.ring == ["r1", "r2"] and mission.loop_hz == 20.0 and mission.target is None


def test_a_scenario_that_cannot_fly_as_a_mission_says_why(tmp_path):
    from importlib import resources

    text = resources.files("fleet.scenarios").joinpath("paper-case-1.toml").read_text()
    unnamed = tmp_path / "my exp!.toml"  # no name line: the mission id comes from the file
    unnamed.write_text("\n".join(line for line in text.splitlines() if "name =" not in line))
    with pytest.raises(FleetError, match=r"cannot fly as a mission\n  mission_id"):
        load_mission(unnamed, 0.0)
    obstacles = "".join(
        f"[[obstacles]]\nposition_m = [{50 + k * 0.0123456789:.10f}, 40.123456789]\n"
        "radius_m = 0.00123456789\n"
        for k in range(990)
    )
    crowded = tmp_path / "crowded.toml"  # fine to simulate, too big to send to the agents
    crowded.write_text(text + obstacles)
    with pytest.raises(FleetError, match="bytes as a message, above the 65,536"):
        load_mission(crowded, 0.0)
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 600 + "]" * 600)
    with pytest.raises(FleetError, match="nested too deeply"):
        load_mission(deep, 0.0)


@pytest.mark.parametrize(
    ("runtime", "complaint"),
    [
        ("target_hz = 1.0\ntarget_timeout_s = 0.5\n", "longer than one target period"),
        ("loop_hz = 1.0\nstate_timeout_s = 0.5\n", "longer than one loop period"),
    ],
)
def test_timeouts_shorter_than_a_period_are_refused(tmp_path, runtime, complaint):
    path = tmp_path / "m.toml"
    path.write_text(
        'mission_id = "demo"\nring = ["r1", "r2"]\n[formation]\nradii_m = [1.0, 1.0]\n'
        "spacings_rad = [3.141592653589793, 3.141592653589793]\nphase1_rad = 0.0\n"
        "[runtime]\n" + runtime
    )
    with pytest.raises(FleetError, match=complaint):
        load_mission(path, 0.0)


def test_commands_and_targets_validate():
    command = Command(seq=1, stamp_s=1.0, action="estop")
    assert command.robot_id is None
    target = TargetState(seq=0, stamp_s=1.0, x_m=0, y_m=0, vx_m_s=0.2, vy_m_s=0, source="model")
    assert decode(TargetState, encode(target)).vx_m_s == 0.2


def test_an_outside_feeds_key_is_one_key():
    for good in ("mocap/target", "vicon/rigid_body-3/pose", "gnss"):
        assert check_feed_key(good) == good
    for bad in ("", "a//b", "/a", "a/", "mocap/*", "fleet/**", "a$b", "a?b", "a#b"):
        with pytest.raises(FleetError, match="one key"):
            check_feed_key(bad)
