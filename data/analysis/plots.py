"""Figures in the style of the paper: Fig. 3 (one subject over time), Fig. 4 (per subject) and
Fig. 5 (NASA TLX per strategy).

Figs. 3 and 4 take the time series of data/timeseries.py (as pandas DataFrames), Fig. 5 a long
table of TLX scores; all write PNG files.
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


def figure_5(
    tlx: pd.DataFrame,
    path: str | Path,
    titles: Mapping[str, str],
    strategies: list[str],
    title: str = "",
) -> Path:
    """NASA TLX per strategy, as the paper's Fig. 5: one panel per score (`titles`, e.g. raw
    and weighted TLX, then the six subscales), a box per strategy with every subject's value
    over it (slightly jittered; a subject's points joined across strategies). `tlx` is a long
    table (subject, strategy, measure, value), NaN where a TLX is missing."""
    path = Path(path)
    cols = 4
    rows = -(-len(titles) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.1 * rows), squeeze=False)
    x = np.arange(len(strategies))
    rng = np.random.default_rng(0)  # the same jitter on every run
    for ax, (measure, label) in zip(axes.flat, titles.items(), strict=False):
        part = tlx[tlx["measure"] == measure]
        wide = part.pivot_table(
            index="subject", columns="strategy", values="value", aggfunc="mean", dropna=False
        ).reindex(columns=strategies)
        boxes = [wide[s].dropna().to_numpy() for s in strategies]
        drawn = [i for i, b in enumerate(boxes) if len(b)]
        if drawn:
            bp = ax.boxplot(
                [boxes[i] for i in drawn],
                positions=x[drawn],
                widths=0.55,
                patch_artist=True,
                showfliers=False,
                medianprops={"color": "k"},
            )
            for patch, i in zip(bp["boxes"], drawn, strict=True):
                patch.set_facecolor(COLORS.get(strategies[i], "#adb5bd"))
                patch.set_alpha(0.35)
        for _, values in wide.iterrows():
            jitter = x + rng.uniform(-0.12, 0.12, len(x))
            ax.plot(jitter, values.to_numpy(), color="#495057", lw=0.5, alpha=0.5)
            ax.scatter(jitter, values.to_numpy(), color="#212529", s=12, zorder=3)
        ax.set_xticks(x, [s.upper() for s in strategies])
        ax.set_ylim(-5, 105)
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    for ax in list(axes.flat)[len(titles) :]:
        ax.axis("off")
    axes[0][0].set_ylabel("score (0-100)")
    fig.suptitle(title or "NASA TLX per strategy (box: subjects; dots: each subject)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
