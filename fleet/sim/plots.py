"""The paper's six panels (Figs. 3–5) for a run, and a settle-time histogram for a batch.

Each panel is written as its own PNG, plus `overview.png` with all six together.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path

from fleet.extras import require

try:
    import matplotlib
except ImportError:  # an extra: a robot does not plot
    require("matplotlib", "plotting")
    raise

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

from fleet.law import ComplexArray, FloatArray
from fleet.scenario import Scenario
from fleet.sim.metrics import FormationErrors
from fleet.sim.trace import Trace


def _trajectories(ax: Axes, scenario: Scenario, target_m: ComplexArray, trace: Trace) -> None:
    spec = scenario.formation_spec()
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ax.plot(target_m.real, target_m.imag, "k--", lw=1.2, label="target")
    ax.plot(target_m.real[-1], target_m.imag[-1], "k*", ms=10)
    circle = np.exp(1j * np.linspace(0.0, 2.0 * np.pi, 200))
    for i in range(spec.robots):
        colour = colours[i % len(colours)]
        path = trace.position_m[:, i]
        ax.plot(path.real, path.imag, color=colour, lw=1.2, label=f"robot {i + 1}")
        ax.plot(path.real[0], path.imag[0], "o", color=colour, mfc="none")
        ax.plot(path.real[-1], path.imag[-1], "o", color=colour)
        ring = target_m[-1] + spec.rho_desired_m[i] * circle
        ax.plot(ring.real, ring.imag, ":", color=colour, lw=0.8)
    for obstacle in scenario.obstacles:
        x_m, y_m = obstacle.position_m
        ax.plot(x_m, y_m, "kx", ms=8)
        ax.add_patch(
            plt.Circle(
                (x_m, y_m), obstacle.radius_m + scenario.control.rho0_m, color="grey", alpha=0.15
            )
        )
        if obstacle.radius_m > 0:
            ax.add_patch(plt.Circle((x_m, y_m), obstacle.radius_m, color="grey", alpha=0.6))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("(a) trajectories (grey: obstacles' ρ₀ zone)")
    ax.legend(fontsize="small", loc="best")


def _series(
    ax: Axes, t_s: FloatArray, values: FloatArray, title: str, ylabel: str, label: str
) -> None:
    values = values if values.ndim > 1 else values[:, None]
    for i in range(values.shape[1]):
        ax.plot(
            t_s, values[:, i], lw=1.2, label=f"{label} {i + 1}" if values.shape[1] > 1 else None
        )
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if values.shape[1] > 1:
        ax.legend(fontsize="small", loc="best")


def plot_run(
    out_dir: Path, scenario: Scenario, t_s: FloatArray, target_m: ComplexArray, trace: Trace,
    errors: FormationErrors,
) -> list[Path]:  # fmt: skip
    """Write the six panels and an overview; returns the files written."""
    series = (  # file, values, title, y label, legend prefix
        ("phase_error", errors.phase1_err_rad, "(b) phase error of robot 1", "ϕ₁ − ϕ₁ᵈ (rad)", ""),
        ("distance_errors", errors.radius_err_m, "(c) distance errors", "ρᵢ − ρᵢᵈ (m)", "robot"),
        ("spacing_errors", errors.spacing_err_rad, "(d) spacing errors", "Δϕᵢ − Δϕᵢᵈ (rad)", "Δϕ"),
        ("linear_speeds", trace.v_m_s, "(e) linear speeds", "v (m/s)", "robot"),
        ("angular_speeds", trace.w_rad_s, "(f) angular speeds", "ω (rad/s)", "robot"),
    )
    panels: dict[str, Callable[[Axes], None]] = {
        "trajectories": lambda ax: _trajectories(ax, scenario, target_m, trace)
    }
    for name, values, title, ylabel, label in series:
        panels[name] = partial(
            _series, t_s=t_s, values=values, title=title, ylabel=ylabel, label=label
        )
    written = []
    for name, draw in panels.items():
        fig, ax = plt.subplots(
            figsize=(6.4, 4.8 if name != "trajectories" else 6.4), layout="constrained"
        )
        draw(ax)
        written.append(out_dir / f"{name}.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
    fig, axes = plt.subplots(2, 3, figsize=(16, 9.5), layout="constrained")
    for ax, draw in zip(axes.ravel(), panels.values(), strict=True):
        draw(ax)
    fig.suptitle(f"{scenario.name} ({scenario.formation.spacing_law} spacing law)")
    written.append(out_dir / "overview.png")
    fig.savefig(written[-1], dpi=90)
    plt.close(fig)
    return written


def plot_monte_carlo(out_dir: Path, scenario: Scenario, settle_time_s: FloatArray) -> Path:
    settled = settle_time_s[np.isfinite(settle_time_s)]
    fig, ax = plt.subplots(figsize=(6.4, 4.8), layout="constrained")
    ax.hist(settled, bins=30, color="tab:blue")
    ax.set_xlabel("settle time (s)")
    ax.set_ylabel("runs")
    runs = f"{len(settled)}/{len(settle_time_s)} runs"
    ax.set_title(f"{scenario.name}: {runs} settled within {scenario.duration_s:g} s")
    path = out_dir / "settle-times.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
