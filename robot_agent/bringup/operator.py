"""The person at the robot, and how the end of a motion is measured.

Nothing moves before the operator has been told what will move and has confirmed (`--yes`
confirms for a script). The end pose of a motion, relative to where it started, comes
from a tape measure read by the operator, from pose fixes over Zenoh (motion capture,
UWB: `--pose-fix`), or, for a simulated robot, from its true pose with a tape measure's
noise. All three give the pose in the start frame: x forward along the start heading,
y to the left, θ counter-clockwise, in metres and radians.
"""

from __future__ import annotations

import math
import random
import sys
from collections.abc import Callable
from typing import Protocol, TextIO

from firmware_bridge.motor import TrueState
from fleet.errors import FleetError

RelativePose = tuple[float, float, float]


class DeclinedError(FleetError):
    """The operator declined, or gave no answer: the command stops there, the robot
    standing (what it drove before stays driven; nothing is written)."""


class Operator(Protocol):
    def say(self, text: str) -> None: ...
    def confirm(self, prompt: str) -> None:
        """Return once the operator agrees; DeclinedError if they do not."""
        ...

    def ask_number(self, prompt: str) -> float:
        """A number the operator reads off (a tape measure, a protractor)."""
        ...


class TerminalOperator:
    """The operator at this terminal (stdin, stdout); `yes` confirms every step."""

    def __init__(
        self, yes: bool = False, stdin: TextIO | None = None, out: TextIO | None = None
    ) -> None:
        self.yes = yes
        self._in = stdin or sys.stdin
        self._out = out or sys.stdout

    def say(self, text: str) -> None:
        print(text, file=self._out, flush=True)

    def _line(self, prompt: str) -> str:
        print(prompt, end=" ", file=self._out, flush=True)
        line = self._in.readline()
        if not line:
            raise DeclinedError("no answer (end of input): stopped here")
        return line.strip()

    def confirm(self, prompt: str) -> None:
        if self.yes:
            self.say(f"{prompt} [--yes]")
            return
        answer = self._line(f"{prompt} [y/N]").lower()
        if answer not in ("y", "yes"):
            raise DeclinedError(f"not confirmed ({answer or 'no answer'}): stopped")

    def ask_number(self, prompt: str) -> float:
        for _ in range(3):
            text = self._line(prompt)
            try:
                value = float(text)
            except ValueError:
                self.say(f"  {text!r} is not a number")
                continue
            if math.isfinite(value):
                return value
            self.say(f"  {text!r} is not a finite number")
        raise DeclinedError("no number given: stopped")


class PoseMeasure(Protocol):
    def start(self) -> None:
        """Mark where the robot stands now: the start of a motion."""
        ...

    def end(self) -> RelativePose:
        """Where the robot stands now, in the start frame."""
        ...

    def end_distance(self) -> float:
        """How far forward of the start (along its heading) the robot stands now, m."""
        ...

    def end_heading(self) -> float:
        """How far the robot's heading is turned from the start's, counter-clockwise, rad
        in (−π, π]."""
        ...


def relative_pose(start: RelativePose, end: RelativePose) -> RelativePose:
    """`end` (world frame) in the frame of `start` (world frame)."""
    dx, dy = end[0] - start[0], end[1] - start[1]
    c, s = math.cos(start[2]), math.sin(start[2])
    return (c * dx + s * dy, -s * dx + c * dy, math.remainder(end[2] - start[2], math.tau))


class TapeMeasure:
    """The operator marks the start on the floor and measures the end against the mark."""

    def __init__(self, operator: Operator) -> None:
        self.operator = operator

    def start(self) -> None:
        self.operator.say("  mark the floor under the robot's centre, and a line along its heading")

    def end(self) -> RelativePose:
        ask = self.operator.ask_number
        forward_m = ask("  measured: forward of the mark along its line, m (negative: behind):")
        left_m = ask("  measured: left of the line, m (negative: right):")
        turned_deg = ask("  measured: heading against the line, degrees counter-clockwise:")
        return forward_m, left_m, math.radians(turned_deg)

    def end_distance(self) -> float:
        return self.operator.ask_number(
            "  measured: how far forward of the mark did it stop, m (negative: behind)?"
        )

    def end_heading(self) -> float:
        turned_deg = self.operator.ask_number(
            "  measured: its heading against the line, degrees counter-clockwise:"
        )
        return math.remainder(math.radians(turned_deg), math.tau)


class SimulatedTape:
    """A simulated robot measured as a tape measure would: its true pose with Gaussian
    noise of `std_m` on each coordinate and `std_rad` on the heading (seeded)."""

    def __init__(
        self, truth: Callable[[], TrueState | None], std_m: float = 0.01,
        std_rad: float = math.radians(1.0), seed: int = 0,
    ) -> None:  # fmt: skip
        self._truth = truth
        self.std_m = std_m
        self.std_rad = std_rad
        self._rng = random.Random(seed)
        self._start: RelativePose | None = None

    def _now(self) -> RelativePose:
        truth = self._truth()
        if truth is None:
            raise FleetError("this motor controller has no true pose: measure by hand")
        return truth.x_m, truth.y_m, truth.theta_rad

    def start(self) -> None:
        self._start = self._now()

    def end(self) -> RelativePose:
        if self._start is None:
            raise FleetError("no start was marked")
        x, y, th = relative_pose(self._start, self._now())
        gauss = self._rng.gauss
        return (
            x + gauss(0.0, self.std_m),
            y + gauss(0.0, self.std_m),
            math.remainder(th + gauss(0.0, self.std_rad), math.tau),
        )

    def end_distance(self) -> float:
        return self.end()[0]

    def end_heading(self) -> float:
        return self.end()[2]


class SimulatedOperator:
    """Confirms everything and reads no numbers: for simulated robots measured by a
    `SimulatedTape` or pose fixes."""

    def __init__(self, out: Callable[[str], None] | None = None) -> None:
        self._out = out

    def say(self, text: str) -> None:
        if self._out is not None:
            self._out(text)

    def confirm(self, prompt: str) -> None:
        self.say(f"{prompt} [simulated operator: yes]")

    def ask_number(self, prompt: str) -> float:
        raise FleetError(f"a simulated operator reads no numbers ({prompt.strip()})")
