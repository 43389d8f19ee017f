"""Validating a tick's neighbour states with pydantic or with msgspec: what a faster
validator would take off the agent's tick.

`uv run --with msgspec python -m benchmarks.validation [--rounds 600]`. msgspec is not a
dependency of the project: this measures an alternative that was not taken. Nine
RobotStates (a 10-robot fleet's neighbours, one tick) are decoded and validated with the
project's pydantic model and with a msgspec Struct given the same fields and bounds, each
timed with the thread's CPU clock hot (back to back) and once after sleeping one 20 ms
period, as the agent's loop does; rounds alternate which goes first.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from fleet.messages import RobotState

PERIOD_S = 0.02
Id = Annotated[str, Meta(pattern=r"^[a-z0-9_-]{1,32}$")]
Coordinate = Annotated[float, Meta(ge=-1e6, le=1e6)]
Angle = Annotated[float, Meta(ge=-10.0, le=10.0)]
Speed = Annotated[float, Meta(ge=-100.0, le=100.0)]
Count = Annotated[int, Meta(ge=0)]


class StructRobotState(msgspec.Struct):
    """RobotState's fields and bounds as a msgspec Struct (unknown fields ignored)."""

    robot_id: Id
    seq: Count
    stamp_s: Annotated[float, Meta(ge=0.0)]
    x_m: Coordinate | None
    y_m: Coordinate | None
    theta_rad: Angle | None
    bias_x_m: Coordinate | None
    bias_y_m: Coordinate | None
    phase_rad: Angle | None
    radius_m: Annotated[float, Meta(ge=0.0, le=1e6)] | None
    v_m_s: Speed
    w_rad_s: Speed
    mode: Literal["idle", "waiting", "running", "stopped", "estop", "fault"]
    reason: Annotated[str, Meta(max_length=200)]
    front_id: Id | None
    target_age_s: Annotated[float, Meta(ge=0.0)] | None
    link: Annotated[str, Meta(max_length=32)]
    rejected: Count
    deadline_misses: Count
    schema_version: Literal[1] = 1
    session_id: Annotated[str, Meta(pattern=r"^[0-9a-f]{16}$")] = "0" * 16
    mission_id: Annotated[str, Meta(max_length=64)] | None = None
    sim_tick: Count | None = None


def _payloads() -> list[bytes]:
    return [
        RobotState(
            robot_id=f"r{k}", seq=5, stamp_s=1.7e9, x_m=1.0 + k, y_m=2.0, theta_rad=0.1,
            bias_x_m=1.0, bias_y_m=2.0, phase_rad=0.3, radius_m=2.2, v_m_s=0.1, w_rad_s=0.1,
            mode="running", reason="", front_id="r1", target_age_s=0.01, link="connected",
            rejected=0, deadline_misses=0,
        ).model_dump_json().encode()
        for k in range(2, 11)
    ]  # fmt: skip


def _cpu_us(work: Callable[[], None]) -> float:
    started_ns = time.thread_time_ns()
    work()
    return (time.thread_time_ns() - started_ns) / 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--rounds", type=int, default=600)
    args = parser.parse_args()
    payloads = _payloads()
    decoder = msgspec.json.Decoder(StructRobotState)
    assert [decoder.decode(p).x_m for p in payloads] == [
        RobotState.model_validate_json(p).x_m for p in payloads
    ]

    def with_pydantic() -> None:
        for payload in payloads:
            RobotState.model_validate_json(payload)

    def with_msgspec() -> None:
        for payload in payloads:
            decoder.decode(payload)

    ways = {"pydantic": with_pydantic, "msgspec": with_msgspec}
    hot: dict[str, list[float]] = {name: [] for name in ways}
    cadenced: dict[str, list[float]] = {name: [] for name in ways}
    for k in range(args.rounds):
        for name in sorted(ways, reverse=bool(k % 2)):
            ways[name]()
            hot[name].append(_cpu_us(ways[name]))
            time.sleep(PERIOD_S)
            cadenced[name].append(_cpu_us(ways[name]))
    for name in ways:
        once = sorted(cadenced[name])
        print(f"{name:9s} nine RobotStates: hot p50 {statistics.median(hot[name]):6.1f} µs; "
              f"once per {PERIOD_S * 1e3:g} ms p50 {statistics.median(once):6.1f} µs, "
              f"p99 {once[int(0.99 * len(once))]:6.1f} µs")  # fmt: skip


if __name__ == "__main__":
    main()
