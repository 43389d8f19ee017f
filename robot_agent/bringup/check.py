"""`robot-agent check`: the link, then the robot on blocks, then on the floor.

Each phase is announced and confirmed before anything moves. What is measured is judged
by `diagnosis`; a fault the blocks phase finds and the protocol can correct (a wheel that
runs away) is corrected for the floor phase, which then tells which correction is right.
Readings are taken as the robot config corrects them: its [wiring] is in force on the
link, and its [imu] mounting applied to the gyro and the accelerometer.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import statistics
from dataclasses import dataclass
from pathlib import Path

from robot_agent.bringup.diagnosis import (
    BlocksFacts,
    Diagnosis,
    FloorFacts,
    LinkFacts,
    WheelTest,
    judge_blocks,
    judge_floor,
    judge_link,
    steadied,
)
from robot_agent.bringup.operator import Operator, PoseMeasure
from robot_agent.bringup.session import DriveSession, Frame, wheel_rates_rad_s
from robot_agent.config import ImuConfig

_HALF_SPEED_S = 0.1


@dataclass(frozen=True)
class CheckPlan:
    """How hard the check drives the robot."""

    wheel_rad_s: float = 3.0  # a wheel alone on blocks: a small speed (0.1 m/s here)
    hold_s: float = 1.0  # each wheel test; the rate is taken over its second half
    pings: int = 50
    rate_window_s: float = 1.0  # telemetry counted over this long
    straight_m: float = 0.5
    speed_m_s: float = 0.15
    turn_rad: float = math.pi
    turn_rate_rad_s: float = 1.0
    still_s: float = 1.0  # standing, to read gravity and the gyro's bias
    settle_s: float = 0.5  # standing after a motion, before it is measured


def _steady(frames: list[Frame]) -> list[Frame]:
    """The second half of a hold: past the wheels' ramp."""
    return frames[len(frames) // 2 :]


def usb_serial_of(url: str) -> tuple[str | None, int | None]:
    """("ttyUSB0", its latency timer in ms or None) if `url` is a USB serial adapter's
    device (a /dev/serial/by-id/ link resolves to it), else (None, None)."""
    if "://" in url:
        return None, None
    name = os.path.basename(os.path.realpath(url))
    if not re.fullmatch(r"ttyUSB\d+", name):
        return None, None
    timer = Path(f"/sys/bus/usb-serial/devices/{name}/latency_timer")
    try:
        return name, int(timer.read_text().strip())
    except (OSError, ValueError):
        return name, None


class BringUpCheck:
    """One check of one robot: `run()` gives the diagnosis."""

    def __init__(
        self, session: DriveSession, operator: Operator, measure: PoseMeasure, url: str,
        in_force: int, imu: ImuConfig, plan: CheckPlan | None = None,
    ) -> None:  # fmt: skip
        self.session = session
        self.operator = operator
        self.measure = measure
        self.url = url
        self.in_force = in_force
        self.imu_sign = -1.0 if imu.mounted_upside_down else 1.0
        self.imu = imu
        self.plan = plan or CheckPlan()
        self.diagnosis = Diagnosis(wiring=in_force)
        self._on_link = in_force  # the corrections the link has in force now

    def run(self, phases: tuple[str, ...] = ("blocks", "floor")) -> Diagnosis:
        say = self.operator.say
        firmware = self.session.open()
        say(
            f"connected: {firmware.firmware_name} {firmware.firmware_major}."
            f"{firmware.firmware_minor}, protocol {firmware.protocol_version}"
        )
        if "blocks" in phases:
            self._place(on_blocks=True)
            judge_link(self._link_facts(), self.diagnosis)
            judge_blocks(self._blocks_facts(), self.in_force, self.diagnosis)
        if "floor" in phases:
            if not self.diagnosis.floor_possible:
                say("floor phase skipped: the robot cannot drive safely (see the failures)")
                return self.diagnosis
            if self.diagnosis.wiring != self.in_force:
                say("  for the floor phase: the corrections the blocks phase found")
            self._set_wiring(self.diagnosis.wiring)
            blocks_faults = list(self.diagnosis.faults)
            self._place(on_blocks=False)
            if judge_floor(self._floor_facts(), blocks_faults, self.diagnosis):
                # a wheel went the wrong way: corrected, and driven again for the rest
                self._set_wiring(self.diagnosis.wiring)
                say("  corrected that wheel for the rest of the phase: driving again")
                judge_floor(self._floor_facts(), [], self.diagnosis)
        return self.diagnosis

    def _set_wiring(self, flags: int) -> None:
        if flags != self._on_link:
            self.session.motor.set_wiring(flags)
            self._on_link = flags

    # --- placing -------------------------------------------------------------------------
    def _place(self, on_blocks: bool) -> None:
        plan = self.plan
        if on_blocks:
            self.operator.say(
                "\nPhase 1, on blocks: put the robot on blocks, its wheels off the ground. "
                f"Each wheel will turn alone at {plan.wheel_rad_s:g} rad/s for "
                f"{plan.hold_s:g} s, then both, then the watchdog stops them."
            )
            self.operator.confirm("Is the robot on blocks, and may its wheels turn?")
        else:
            self.operator.say(
                f"\nPhase 2, on the floor: set the robot down with {plan.straight_m + 0.3:g} m "
                f"of clear floor ahead and room to turn. It will drive {plan.straight_m:g} m "
                f"straight at {plan.speed_m_s:g} m/s, then turn in place by "
                f"{math.degrees(plan.turn_rad):g}° counter-clockwise."
            )
            self.operator.confirm(
                "Is the robot on the floor, with room around it, and may it drive?"
            )
        place = getattr(self.session.motor, "place", None)
        if callable(place):  # a simulated robot: the operator's hands are the simulation's
            place(on_blocks)

    # --- the link ------------------------------------------------------------------------
    def _link_facts(self) -> LinkFacts:
        session, plan = self.session, self.plan
        firmware = session.firmware
        assert firmware is not None
        session.stand_still(0.2)
        frames = session.idle(plan.rate_window_s)
        span_s = (frames[-1].telemetry.mcu_time_us - frames[0].telemetry.mcu_time_us) % (1 << 32)
        achieved_hz = (len(frames) - 1) / (span_s * 1e-6) if span_s else 0.0
        rtts = sorted(session.motor.ping() for _ in range(plan.pings))
        p99 = rtts[min(len(rtts) - 1, math.ceil(0.99 * len(rtts)) - 1)]
        usb, timer = usb_serial_of(self.url)
        stats = getattr(session.motor, "stats", None)
        rejected = sum(stats().rejected.values()) if callable(stats) else 0
        return LinkFacts(
            url=self.url,
            protocol_version=firmware.protocol_version,
            firmware=(
                f"{firmware.firmware_name} {firmware.firmware_major}.{firmware.firmware_minor}"
            ),
            counts_per_rev=firmware.counts_per_rev,
            telemetry_hz=firmware.telemetry_hz,
            telemetry_hz_achieved=achieved_hz,
            ping_p50_s=statistics.median(rtts),
            ping_p99_s=p99,
            frames=len(session.frames),
            lost_frames=_lost(session),
            rejected_frames=rejected,
            usb_serial=usb,
            latency_timer_ms=timer,
        )

    # --- on blocks -----------------------------------------------------------------------
    def _rates(self, left: float, right: float) -> WheelTest:
        frames = _steady(self.session.hold(self.plan.hold_s, left, right))
        rates = wheel_rates_rad_s(frames, self.session.counts_per_rev)
        self.session.stand_still(self.plan.settle_s)
        return WheelTest((left, right), rates)

    def _blocks_facts(self) -> BlocksFacts:
        session, w = self.session, self.plan.wheel_rad_s
        accel_z = self._accel_z(session.stand_still(self.plan.still_s))
        alone = (self._rates(w, 0.0), self._rates(0.0, w))
        self._set_wiring(steadied(alone, self.in_force))  # no loop runs away from here on
        both = self._rates(w, w)
        braking_after_s, still_after_s = self._watchdog()
        firmware = session.firmware
        assert firmware is not None
        period_s = 1.0 / firmware.telemetry_hz
        return BlocksFacts(
            accel_z_m_s2=accel_z,
            alone=alone,
            both=both,
            watchdog_s=session.watchdog_s,
            stopped_after_s=braking_after_s,
            still_after_s=still_after_s,
            # the watchdog, three telemetry periods to see it, a command period's lateness,
            # and the time a braked wheel takes to lose half its speed (a small motor's
            # time constant is tens of milliseconds)
            stop_bound_s=session.watchdog_s
            + 3 * period_s
            + session.command_period_s
            + _HALF_SPEED_S,
        )

    def _watchdog(self) -> tuple[float | None, float | None]:
        """Drive both wheels, then send nothing: how long after the last command the
        wheels were braking (both below half their speed: the watchdog's reaction, not
        the motor's spin-down), and how long until they stood still (None: not within
        two watchdog periods and 0.3 s)."""
        session = self.session
        w = self.plan.wheel_rad_s
        session.hold(self.plan.hold_s, w, w)
        last_command_s = session.last_command_s
        frames = session.idle(2 * session.watchdog_s + 0.3)
        session.stand_still(self.plan.settle_s)
        per_count = math.tau / session.counts_per_rev
        braking_s = still_s = None
        for before, after in itertools.pairwise(frames):
            dt_s = ((after.telemetry.mcu_time_us - before.telemetry.mcu_time_us) % (1 << 32)) * 1e-6
            if dt_s <= 0.0:
                continue
            rates = (
                abs(after.telemetry.ticks_left - before.telemetry.ticks_left) * per_count / dt_s,
                abs(after.telemetry.ticks_right - before.telemetry.ticks_right) * per_count / dt_s,
            )
            since_s = max(0.0, after.host_s - last_command_s)
            if braking_s is None and max(rates) < w / 2:
                braking_s = since_s
            if still_s is None and max(rates) == 0.0:
                still_s = since_s
        return braking_s, still_s

    def _accel_z(self, frames: list[Frame]) -> float:
        return self.imu_sign * statistics.fmean(f.telemetry.accel_z_m_s2 for f in frames)

    def _gyro_bias(self, frames: list[Frame]) -> float:
        return statistics.fmean(f.telemetry.gyro_z_rad_s for f in frames)

    # --- on the floor --------------------------------------------------------------------
    def _floor_facts(self) -> FloorFacts:
        session, plan = self.session, self.plan
        gain = self.imu.gyro_z_gain
        rest = session.stand_still(plan.still_s)
        accel_z, bias = self._accel_z(rest), self._gyro_bias(rest)
        self.measure.start()
        session.reset_pose()
        session.drive_straight(plan.straight_m, plan.speed_m_s)
        session.stand_still(plan.settle_s)
        straight_encoder_m = session.pose.x_m
        straight_gyro = (session.gyro_angle_rad - bias * self._moving_s()) * gain
        self.operator.say("  the straight drive is done")
        measured_m = self.measure.end_distance()
        rest = session.stand_still(plan.still_s)
        bias = self._gyro_bias(rest)
        session.reset_pose()
        session.turn(plan.turn_rad, plan.turn_rate_rad_s)
        session.stand_still(plan.settle_s)
        turn_gyro = (session.gyro_angle_rad - bias * self._moving_s()) * gain
        return FloorFacts(
            straight_encoder_m=straight_encoder_m,
            straight_measured_m=measured_m,
            straight_gyro_rad=straight_gyro,
            turn_encoder_rad=session.turned_rad,
            turn_gyro_rad=turn_gyro,
            accel_z_m_s2=accel_z,
        )

    def _moving_s(self) -> float:
        return self.session.integrated_s


def _lost(session: DriveSession) -> int:
    odometry = session.odometry
    return 0 if odometry is None else odometry.dropped_frames
