"""Figures in the style of the paper: Fig. 3 (one subject over time) and Fig. 4 (per subject).

Both take the time series of data/timeseries.py (as pandas DataFrames) and write PNG files.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402

from data.timeseries import vector  # noqa: E402

from .metrics import cycle_rows  # noqa: E402

COLORS = {"fla": "#1f77b4", "fha": "#d62728", "fva": "#2ca02c", "mpva": "#9467bd"}
MODE_SHADE = {"assist": "#e8f4e8", "resist": "#fbe9e7"}


def _shade_modes(ax: Axes, frame: pd.DataFrame) -> None:
    """Shade the assistive and resistive cycles of a trial."""
    rows = cycle_rows(frame)
    if rows.empty:
        return
    for _, part in rows.groupby((rows["cycle"] != rows["cycle"].shift()).cumsum()):
        phase = part["phase"].iloc[0]
        ax.axvspan(part["t"].iloc[0], part["t"].iloc[-1], color=MODE_SHADE[phase], zorder=0, lw=0)


def figure_3(
    trials: Mapping[str, pd.DataFrame], path: str | Path, title: str = "", axis: str = "y"
) -> Path:
    """Deviation, force, stiffness and damping over time, one line per strategy; assist (green)
    and resist (red) cycles shaded. `axis` picks the gain axis shown (the direction of motion)."""
    path = Path(path)
    fig, axes = plt.subplots(4, 1, figsize=(10, 10), sharex=True)
    first = next(iter(trials.values()))
    for ax in axes:
        _shade_modes(ax, first)
    for name, frame in trials.items():
        rows = frame[frame["phase"] != "settle"]
        t = rows["t"]
        color = COLORS.get(name)
        label = name.upper()
        axes[0].plot(t, rows["error"], color=color, lw=1.2, label=label)
        axes[1].plot(t, np.linalg.norm(rows[vector("f")], axis=1), color=color, lw=0.8, label=label)
        axes[2].plot(t, rows[f"K_{axis}"], color=color, lw=1.2, label=label)
        axes[3].plot(t, rows[f"D_{axis}"], color=color, lw=1.2, label=label)
    axes[0].set_ylabel("deviation |p_r - p| [m]")
    axes[1].set_ylabel("force |f| [N]")
    axes[2].set_ylabel(f"stiffness K_{axis} [N/m]")
    axes[3].set_ylabel(f"damping D_{axis} [N s/m]")
    axes[3].set_xlabel("time [s]  (green: assist, red: resist)")
    axes[0].legend(loc="upper right", ncol=len(trials))
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(title or "Deviation, force, stiffness and damping")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_4(per_trial: pd.DataFrame, path: str | Path, title: str = "") -> Path:
    """Per subject and strategy: mean error with its std, mean and max input power, max output
    power. `per_trial` has one row per trial with columns subject, strategy and the metrics of
    data.analysis.metrics (mae is the mean of the error norm, error_std its spread)."""
    path = Path(path)
    subjects = list(dict.fromkeys(per_trial["subject"]))
    strategies = list(dict.fromkeys(per_trial["strategy"]))
    x = np.arange(len(subjects))
    width = 0.8 / max(len(strategies), 1)
    fig, axes = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    for i, strategy in enumerate(strategies):
        part = per_trial[per_trial["strategy"] == strategy].set_index("subject").reindex(subjects)
        offset = (i - (len(strategies) - 1) / 2) * width
        color = COLORS.get(strategy)
        label = strategy.upper()
        axes[0].bar(
            x + offset,
            part["mae"],
            width,
            yerr=part["error_std"],
            color=color,
            capsize=2,
            label=label,
        )
        axes[1].bar(x + offset, part["p_in_mean"], width, color=color, label=f"{label} mean")
        axes[1].scatter(x + offset, part["p_in_max"], color=color, marker="^", s=18, zorder=3)
        axes[2].bar(x + offset, part["p_out_max"], width, color=color, label=label)
    axes[0].set_ylabel("tracking error mean ± std [m]")
    axes[1].set_ylabel("input power [W]\n(bars mean, ▲ max)")
    axes[2].set_ylabel("max output power [W]")
    axes[2].axhline(0.0, color="k", lw=0.6)
    axes[2].set_xticks(x, subjects)
    axes[2].set_xlabel("subject")
    axes[0].legend(ncol=len(strategies))
    for ax in axes:
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title or "Error, input power and passivity per subject")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
