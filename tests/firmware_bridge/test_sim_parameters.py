"""The simulated firmware's parameters: one declaration behind FirmwareConfig, the
`fleet firmware-sim` flags, string options and the table in docs/firmware-bridge.md."""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import pytest

from firmware_bridge.sim_firmware import parameters
from firmware_bridge.sim_firmware.config import FirmwareConfig, firmware_config_from_options
from firmware_bridge.sim_firmware.model import FirmwareModel
from firmware_bridge.sim_firmware.parameters import (
    CONFIG_PARAMETERS,
    PARAMETERS,
    SEED,
    format_value,
    parse_option,
    parse_seed,
)
from fleet import defaults
from fleet.errors import FleetError

DOC = (Path(__file__).resolve().parents[2] / "docs" / "firmware-bridge.md").read_text(
    encoding="utf-8"
)


def test_one_declaration_per_config_field_with_the_same_default():
    fields = dataclasses.fields(FirmwareConfig)
    assert [p.name for p in CONFIG_PARAMETERS] == [f.name for f in fields]
    for p, f in zip(CONFIG_PARAMETERS, fields, strict=True):
        assert p.default == f.default and type(p.default) is type(f.default), p.name
    assert SEED.default == defaults.SIM_SEED == FirmwareModel.seed
    assert SEED.name not in {f.name for f in fields}


@pytest.mark.parametrize("parameter", PARAMETERS, ids=lambda p: p.name)
def test_every_default_is_allowed_and_survives_its_own_text(parameter):
    assert parameter.problem(parameter.default) is None
    assert parse_option(parameter.name, format_value(parameter.default)) == parameter.default


@pytest.mark.parametrize("parameter", CONFIG_PARAMETERS, ids=lambda p: p.name)
def test_every_config_field_is_checked_against_its_declaration(parameter):
    # NaN is outside every kind of value a parameter takes.
    with pytest.raises(FleetError, match=rf"simulated firmware: {parameter.name}=nan: must be"):
        FirmwareConfig(**{parameter.name: math.nan})


def test_a_bad_config_names_every_bad_field():
    with pytest.raises(FleetError) as raised:
        FirmwareConfig(wheel_radius_m=-1.0, counts_per_rev=1440.0, firmware_name="too-long-a-name")
    message = str(raised.value)
    for name in ("wheel_radius_m=-1.0", "counts_per_rev=1440.0", "firmware_name="):
        assert name in message
    assert "wheel_separation_m" not in message


@pytest.mark.parametrize(
    ("field", "value", "why"),
    [
        ("telemetry_hz", 100.5, "whole number"),
        ("telemetry_hz", 0.0, "1..1000"),
        ("telemetry_hz", 1001.0, "1..1000"),
        ("watchdog_s", 0.2005, "whole milliseconds"),
        ("watchdog_s", 0.0099, "whole milliseconds"),
        ("watchdog_s", 0.009, "0.01..10"),
        ("watchdog_s", 10.001, "0.01..10"),
    ],
)
def test_values_the_handshake_cannot_carry_are_refused_not_rounded(field, value, why):
    with pytest.raises(FleetError, match=rf"{field}={value!r}: must be .*{why}"):
        FirmwareConfig(**{field: value})


@pytest.mark.parametrize(("watchdog_s", "telemetry_hz"), [(0.7, 30), (0.01, 1.0), (10.0, 1000)])
def test_exact_values_reach_the_handshake_unchanged(watchdog_s, telemetry_hz):
    # 1000 Hz of telemetry needs a link faster than 115200 baud
    config = FirmwareConfig(watchdog_s=watchdog_s, telemetry_hz=telemetry_hz, baudrate=921_600)
    model = FirmwareModel(config)
    hello = model.hello_reply()
    assert (hello.watchdog_ms / 1000, hello.telemetry_hz) == (watchdog_s, telemetry_hz)


def test_options_as_a_url_query_gives_them():
    config = firmware_config_from_options(
        {"wheel_radius_error": "0.01", "initial_pose": "1,2,0.5", "initial_ticks": "-3,7"}
    )
    assert config == FirmwareConfig(
        wheel_radius_error=0.01, initial_pose=(1.0, 2.0, 0.5), initial_ticks=(-3, 7)
    )
    assert firmware_config_from_options({}) == FirmwareConfig()
    assert parse_seed("3") == 3


def test_an_unknown_option_is_named():
    with pytest.raises(FleetError, match=r"unknown options 'colour', 'wheel_radius'"):
        firmware_config_from_options({"wheel_radius": "0.03", "colour": "red"})


def test_the_seed_is_not_a_config_option_and_the_error_says_where_it_goes():
    with pytest.raises(FleetError, match=r"unknown option 'seed'.*parse_seed"):
        firmware_config_from_options({"seed": "3"})
    with pytest.raises(FleetError, match=r"seed='x': not an integer"):
        parse_seed("x")


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"initial_pose": "1,2"}, r"initial_pose='1,2': not 3 comma-separated numbers"),
        ({"initial_pose": "1,2,nan"}, r"initial_pose=\(1.0, 2.0, nan\): must be 3 finite"),
        ({"counts_per_rev": "1440.0"}, r"counts_per_rev='1440.0': not an integer"),
        ({"wheel_radius_m": "big"}, r"wheel_radius_m='big': not a number"),
        ({"telemetry_hz": "99.5"}, r"telemetry_hz=99.5: must be a whole number"),
        ({"watchdog_s": "0.2005"}, r"watchdog_s=0.2005: must be .* whole milliseconds"),
        ({"initial_ticks": "0,2147483648"}, r"initial_ticks=\(0, 2147483648\): must be"),
    ],
)
def test_a_bad_option_value_is_named(options, message):
    with pytest.raises(FleetError, match=message):
        firmware_config_from_options(options)


def test_every_bad_option_value_is_named_at_once():
    with pytest.raises(FleetError, match=r"wheel_radius_m='x'.*; telemetry_hz=0.5"):
        firmware_config_from_options({"wheel_radius_m": "x", "telemetry_hz": "0.5"})


def _firmware_sim_args(argv: list[str]) -> argparse.Namespace:
    from fleet.cli import build_parser

    return build_parser().parse_args(["firmware-sim", *argv])


def test_every_parameter_is_a_firmware_sim_flag_and_goes_the_way_of_the_options():
    args = _firmware_sim_args(
        ["--seed", "5", "--initial-pose", "1,2,0.5", "--watchdog-s", "0.3", "--telemetry-hz", "50"]
    )
    options = parameters.options_from_arguments(args)
    assert options == {
        "seed": "5",
        "initial_pose": "1,2,0.5",
        "watchdog_s": "0.3",
        "telemetry_hz": "50",
    }
    del options["seed"]
    config = firmware_config_from_options(options)
    assert (config.initial_pose, config.watchdog_ms, config.telemetry_hz) == ((1, 2, 0.5), 300, 50)
    # A flag not given stays out, so its default comes from the declaration.
    assert parameters.options_from_arguments(_firmware_sim_args([])) == {}
    parser = argparse.ArgumentParser()
    parameters.add_arguments(parser)
    flags = {a.option_strings[0] for a in parser._actions if a.option_strings != ["-h", "--help"]}
    assert flags == {p.flag for p in PARAMETERS}


def test_firmware_sim_refuses_a_rate_it_would_have_to_round(capsys):
    from fleet.cli import main

    assert main(["firmware-sim", "--telemetry-hz", "99.5"]) == 2
    assert "telemetry_hz=99.5: must be a whole number" in capsys.readouterr().err
    assert main(["firmware-sim", "--watchdog-s", "0.2005"]) == 2
    assert "watchdog_s=0.2005: must be" in capsys.readouterr().err


def test_the_options_table_in_the_document_is_up_to_date():
    # If this fails: uv run python -m firmware_bridge.sim_firmware.parameters docs/firmware-bridge.md
    assert parameters.generated_section(DOC) == parameters.render_options_table()
    for p in PARAMETERS:
        assert f"`{p.flag}` / `{p.name}`" in DOC
