"""The same small computation run back to back and run once per period: how much slower
this machine makes code that wakes up at 50 Hz.

`uv run python -m benchmarks.cadence [--period-ms 20] [--rounds 300] [--spin-ms 0]`.
Three workloads of the robot agent's size: two EKF steps (what an agent does per tick, in
plain floats), the same filter's matrix algebra done with numpy on 6×6 arrays (as the EKF
was first written), and a pure-Python loop. Each is timed with the thread's CPU clock (so
time spent waiting for a core is not counted): `hot`, run again and again; `cadenced`, run
once after sleeping one period, as an agent's tick is. The rounds alternate between the
two, so the machine's load falls on both alike. A ratio near 1 means the machine keeps a
sleeping thread's code and data warm; a large one means every tick starts cold, and a
tick's cost in a fleet is that many times its cost in a tight loop. `--spin-ms S` sleeps
the period less S, then spins S on the clock before the cadenced run: if the wake's cost
were the core's clock winding up, that would take it away; if it is the caches, it would
not.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable

import numpy as np

from robot_agent.ekf import H_VELOCITY, PlanarEkf


def _ekf_steps() -> Callable[[], None]:
    ekf = PlanarEkf(x0=(0.0, 0.0, 0.0, 0.2, 0.1, 0.0))

    def run() -> None:
        ekf.step(0.01, (0.2, 0.1, 0.1), (1e-4, 1e-3, 1e-4))
        ekf.step(0.01, (0.2, 0.1, 0.1), (1e-4, 1e-3, 1e-4))

    return run


def _numpy_steps() -> Callable[[], None]:
    H = H_VELOCITY
    P = np.eye(6) * 1e-2
    F = np.eye(6)
    F[0, 2], F[1, 2], F[2, 4] = 0.01, 0.02, 0.01
    R = np.diag([1e-4, 1e-3, 1e-4])

    def run() -> None:
        for _ in range(2):  # predict-update-move, as two EKF steps
            pht = P @ H.T
            K = pht @ np.linalg.inv(H @ pht + R)
            IKH = np.eye(6) - K @ H
            updated = IKH @ P @ IKH.T + K @ R @ K.T
            moved = F @ updated @ F.T
            _ = (moved + moved.T) * 0.5

    return run


def _python_loop() -> None:
    total = 0.0
    for k in range(300):
        total += math.sin(k * 0.1)


def _cpu_us(work: Callable[[], None]) -> float:
    start = time.thread_time_ns()
    work()
    return (time.thread_time_ns() - start) / 1e3


def _sleep_then_spin(period_s: float, spin_s: float) -> None:
    time.sleep(period_s - spin_s)
    until_s = time.perf_counter() + spin_s
    while time.perf_counter() < until_s:
        pass


def measure(
    work: Callable[[], None], period_s: float, rounds: int, spin_s: float = 0.0
) -> dict[str, float]:
    hot, cadenced = [], []
    for _ in range(rounds):
        work()  # warm
        hot.append(_cpu_us(work))
        _sleep_then_spin(period_s, spin_s)
        cadenced.append(_cpu_us(work))
    hot.sort()
    cadenced.sort()

    def q(values: list[float], p: float) -> float:
        return values[min(len(values) - 1, int(p * len(values)))]

    return {
        "hot_p50_us": q(hot, 0.5),
        "cadenced_p50_us": q(cadenced, 0.5),
        "cadenced_p99_us": q(cadenced, 0.99),
        "ratio_p50": q(cadenced, 0.5) / q(hot, 0.5),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--period-ms", type=float, default=20.0)
    parser.add_argument("--rounds", type=int, default=300)
    parser.add_argument("--spin-ms", type=float, default=0.0)
    args = parser.parse_args()
    if not 0.0 <= args.spin_ms <= args.period_ms:
        parser.error("--spin-ms must be between 0 and --period-ms")
    workloads = (
        ("two EKF steps", _ekf_steps()),
        ("numpy 6×6 algebra", _numpy_steps()),
        ("pure-Python loop", _python_loop),
    )
    for name, work in workloads:
        r = measure(work, args.period_ms / 1e3, args.rounds, args.spin_ms / 1e3)
        print(
            f"{name:17s} hot p50 {r['hot_p50_us']:7.1f} µs; once per {args.period_ms:g} ms: "
            f"p50 {r['cadenced_p50_us']:7.1f} µs, p99 {r['cadenced_p99_us']:7.1f} µs "
            f"({r['ratio_p50']:.1f}× the hot p50)"
        )


if __name__ == "__main__":
    main()
