"""Tracking figures laid out like the paper's Fig. 4: positions, errors and torques per joint."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import matplotlib

matplotlib.use("Agg")  # headless: figures are files
import matplotlib.pyplot as plt
import numpy as np

from cmpo.control.gains import ACTION_LABELS
from cmpo.evaluation.rollout import EpisodeRecord

#: Line styles of Kp, Ki and Kd in the gains row.
GAIN_STYLES: tuple[Literal["-", "--", ":"], ...] = ("-", "--", ":")


def plot_tracking(records: dict[str, EpisodeRecord], path: str | Path, title: str = "") -> Path:
    """Save a figure of one or more controllers' runs on the same task.

    Rows: (A, B) positions against the desired trajectory, (C, D) tracking errors, (E, F)
    applied torques, and a gains row when any controller scheduled its gains; one column per
    joint. The error panels use a symmetric-log scale so that mrad and rad both show.
    """
    if not records:
        raise ValueError("plot_tracking needs at least one record")
    scheduled = [
        n
        for n, r in records.items()
        if np.isfinite(r.gains).all() and len(r.gains) and np.ptp(r.gains, axis=0).max() > 0
    ]
    rows = 4 if scheduled else 3
    fig, axes = plt.subplots(rows, 2, figsize=(11, 2.6 * rows + 0.4), sharex=True, squeeze=False)
    first = next(iter(records.values()))
    color: dict[str, str] = {}
    letters = "ABCDEFGH"
    what: tuple[str, ...] = (
        "position",
        "tracking error e = q_d − q (symlog, linear within ±1 mrad)",
        "torque",
    )
    what += ("gains (log)",) if scheduled else ()
    for j in range(2):
        ax = axes[0, j]
        ax.plot(first.t, first.q_des[:, j], "k--", lw=1.2, label="desired")
        for name, r in records.items():
            (line,) = ax.plot(r.t, r.q[:, j], lw=1.0, label=name)
            color[name] = line.get_color()
            axes[1, j].plot(r.t, r.error[:, j], lw=0.8, color=color[name])
            axes[2, j].plot(r.t, r.torque[:, j], lw=0.6, color=color[name], alpha=0.8)
        ax.set_ylabel(f"q{j + 1} [rad]")
        axes[1, j].set_ylabel(f"e{j + 1} [rad]")
        axes[1, j].set_yscale("symlog", linthresh=1e-3)
        axes[2, j].set_ylabel(f"τ{j + 1} [N·m]")
        if scheduled:
            # a controller's colour as above; Kp, Ki, Kd by line style (one legend for any number)
            for name in scheduled:
                g = records[name].gains
                for i, style in zip((j, 2 + j, 4 + j), GAIN_STYLES, strict=True):
                    axes[3, j].plot(records[name].t, g[:, i], style, color=color[name], lw=0.8)
            axes[3, j].set_yscale("log")
            axes[3, j].set_ylabel("gain")
            styles = [
                plt.Line2D([], [], color="k", linestyle=style, lw=0.8, label=ACTION_LABELS[i])
                for i, style in zip((j, 2 + j, 4 + j), GAIN_STYLES, strict=True)
            ]
            axes[3, j].legend(handles=styles, fontsize=7, ncol=3)
        for i in range(rows):
            axes[i, j].grid(alpha=0.3)
            axes[i, j].set_title(
                f"({letters[2 * i + j]}) {what[i]}, joint {j + 1}", fontsize=9, loc="left"
            )
        axes[-1, j].set_xlabel("t [s]")
    # One legend for every panel, above them: none covers a curve.
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=min(len(labels), 4), fontsize=8,
               bbox_to_anchor=(0.5, 1.0 - 0.32 / fig.get_figheight()))  # fmt: skip
    if title:
        fig.suptitle(title, y=1.0 - 0.05 / fig.get_figheight())
    legend_rows = math.ceil(len(labels) / 4)
    fig.tight_layout(rect=(0, 0, 1, 1 - (0.3 + 0.25 * legend_rows) / fig.get_figheight()))
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
