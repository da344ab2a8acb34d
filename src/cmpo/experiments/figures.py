"""PNG figures in the layout of the paper's Figs. 4–12, from the files that runs wrote.

- tracking (Figs. 4, 5, 6, 8, 9, 10): :func:`tracking_from_files` rebuilds each controller's
  run from its ``trajectory.csv`` and draws it with :func:`cmpo.evaluation.plots.plot_tracking`
  (positions, errors and torques per joint, gains when scheduled);
- learning curves (Figs. 7, 11, 12): :func:`curves_figure` draws panels of :class:`Series`,
  each the mean over seeds with its shaded 95 % bootstrap band (:func:`band_series`), against
  env steps; a panel may carry a second y axis (ξ against the reward, Fig. 7C);
- bar and box plots (Figs. 9–12 summaries, ablation, sensitivity): :func:`bars_figure`, each
  seed a dot over the bar (mean, with the CI as error bar) or box.

Every figure has a title, axis labels with units and a legend, so it reads without the report.
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import matplotlib

matplotlib.use("Agg")  # headless: figures are files
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import ArrayLike, NDArray

from cmpo.evaluation.plots import plot_tracking
from cmpo.evaluation.rollout import EpisodeRecord
from cmpo.experiments.results import read_trajectory
from cmpo.experiments.stats import bootstrap_ci, common_grid, curve_band, interpolate_curves

__all__ = [
    "BarPanel",
    "Panel",
    "Series",
    "band_series",
    "bars_figure",
    "curves_figure",
    "tracking_from_files",
]

LETTERS = "ABCDEFGHIJKL"


@dataclass(frozen=True)
class Series:
    """One line with a shaded band: the mean of several curves on a common grid."""

    label: str
    """Legend entry."""
    x: NDArray[np.float64]
    """Grid (env steps)."""
    mean: NDArray[np.float64]
    """Mean over seeds."""
    low: NDArray[np.float64]
    """Lower edge of the band."""
    high: NDArray[np.float64]
    """Upper edge of the band."""
    n: int = 1
    """Number of curves (seeds) behind it."""
    colour: str | None = None
    """Matplotlib colour; None takes the next of the cycle (the same setting can then keep one
    colour across panels)."""


#: One colour per algorithm (and the PID's) in every figure: the experiments' and the
#: benchmark scripts', so that a colour means the same algorithm wherever it is read.
ALGO_COLOURS = {"sac": "C0", "mbpo": "C1", "ampo": "C2", "cmpo": "C3", "pid": "k"}


def band_series(
    label: str,
    curves: Sequence[tuple[ArrayLike, ArrayLike]],
    num: int | None = None,
    colour: str | None = None,
) -> Series | None:
    """Mean and 95 % bootstrap band of ``curves`` ``(x, y)``, or None if there are none.

    The curves are interpolated onto the x range all of them cover. ``colour`` fixes the
    line's colour (e.g. :data:`ALGO_COLOURS`), so that a missing series does not shift the
    others' colours.
    """
    arrays = [
        (np.asarray(x, float).reshape(-1), np.asarray(y, float).reshape(-1)) for x, y in curves
    ]
    usable = [(x, y) for x, y in arrays if x.size > 0]
    if not usable:
        return None
    grid = common_grid([x for x, _ in usable], num)
    ys = interpolate_curves(usable, grid)
    mean, low, high = curve_band(ys)
    return Series(f"{label} (n={len(usable)})", grid, mean, low, high, len(usable), colour)


@dataclass(frozen=True)
class Panel:
    """One axes of a curves figure."""

    title: str
    """Panel title (the letter is added)."""
    ylabel: str
    """Left y-axis label, with unit."""
    series: Sequence[Series]
    """Lines on the left axis."""
    xlabel: str = "env steps"
    """x-axis label."""
    right: Sequence[Series] = ()
    """Lines on a second, right y axis (dashed)."""
    right_ylabel: str = ""
    """Right y-axis label."""
    logy: bool = False
    """Logarithmic left y axis."""
    hlines: Mapping[str, float] = field(default_factory=dict)
    """Horizontal reference lines: label → y."""
    letter: str | None = None
    """Panel letter as in the paper's figure (default: A, B, … in order)."""


def _draw_series(
    ax: plt.Axes, series: Sequence[Series], style: str = "-", first_colour: int = 0
) -> None:
    for k, s in enumerate(series):
        colour = s.colour or f"C{(first_colour + k) % 10}"
        ax.plot(s.x, s.mean, style, lw=1.4, color=colour, label=s.label)
        ax.fill_between(s.x, s.low, s.high, color=colour, alpha=0.2, lw=0)
        if len(s.x) == 1:
            ax.plot(s.x, s.mean, "o", color=colour)


def curves_figure(
    panels: Sequence[Panel], path: str | Path, title: str, ncols: int = 2, sharey: bool = False
) -> Path:
    """Save learning-curve panels (mean ± 95 % CI against env steps) as one PNG.

    ``sharey`` gives every panel the same y range (panels meant to be compared side by side).
    """
    if not panels:
        raise ValueError("curves_figure needs at least one panel")
    ncols = min(ncols, len(panels))
    nrows = -(-len(panels) // ncols)
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(6.0 * ncols, 4.4 * nrows), squeeze=False, sharey=sharey
    )
    for i, panel in enumerate(panels):
        ax = axes[i // ncols, i % ncols]
        _draw_series(ax, panel.series)
        for label, y in panel.hlines.items():
            ax.axhline(y, color="k", ls=":", lw=1.0, label=label)
        if panel.logy:
            ax.set_yscale("log")
        ax.set_xlabel(panel.xlabel)
        ax.set_ylabel(panel.ylabel)
        letter = panel.letter if panel.letter is not None else LETTERS[i]
        ax.set_title(_wrapped(f"({letter}) {panel.title}", 6.0), fontsize=10, loc="left")
        ax.grid(alpha=0.3)
        handles, labels = ax.get_legend_handles_labels()
        if panel.right:
            twin = ax.twinx()
            _draw_series(twin, panel.right, "--", first_colour=len(panel.series))
            twin.set_ylabel(panel.right_ylabel)
            h2, l2 = twin.get_legend_handles_labels()
            handles, labels = handles + h2, labels + l2
        if not panel.series and not panel.right:
            ax.text(0.5, 0.5, "no finished runs", ha="center", va="center", transform=ax.transAxes)
        if handles:  # below the axes: a legend inside would cover some curve
            ax.legend(
                handles, labels, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16),
                ncol=min(len(labels), 3), frameon=False,
            )  # fmt: skip
    return _finish(fig, axes, len(panels), title, path)


@dataclass(frozen=True)
class BarPanel:
    """One axes of a bar or box figure: a metric per group, one sample per seed."""

    title: str
    """Panel title (the letter is added)."""
    ylabel: str
    """y-axis label, with unit."""
    groups: Mapping[str, ArrayLike]
    """Group label → samples (seeds)."""
    kind: Literal["bar", "box"] = "bar"
    """Bars of the mean with CI error bars, or box plots."""
    logy: bool = False
    """Logarithmic y axis."""
    scale: float = 1.0
    """Factor applied to the samples (e.g. 1e3 for rad → mrad)."""


def bars_figure(panels: Sequence[BarPanel], path: str | Path, title: str, ncols: int = 3) -> Path:
    """Save bar or box panels (every seed a dot) as one PNG."""
    if not panels:
        raise ValueError("bars_figure needs at least one panel")
    ncols = min(ncols, len(panels))
    nrows = -(-len(panels) // ncols)
    width = max(4.5, 0.9 * max(len(p.groups) for p in panels) + 1.5)
    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, 3.8 * nrows), squeeze=False)
    rng = np.random.default_rng(0)  # jitter of the dots, fixed so that re-plots are identical
    for i, panel in enumerate(panels):
        ax = axes[i // ncols, i % ncols]
        labels = list(panel.groups)
        data = [np.asarray(panel.groups[k], dtype=float).reshape(-1) * panel.scale for k in labels]
        data = [d[np.isfinite(d)] for d in data]
        pos = np.arange(len(labels))
        if panel.kind == "box" and labels:
            filled = [d if d.size else np.array([np.nan]) for d in data]
            # No fliers: every seed is a dot already (a flier would show it twice).
            ax.boxplot(filled, positions=pos, widths=0.5, showmeans=True, showfliers=False)
            key = [
                plt.Line2D([], [], color="C1", label="median (box: quartiles)"),
                plt.Line2D([], [], color="C2", marker="^", ls="", label="mean"),
                plt.Line2D([], [], color="k", marker=".", ls="", label="one seed"),
            ]
            ax.legend(handles=key, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2),
                      ncol=3, frameon=False)  # fmt: skip
        elif panel.kind == "bar":
            means = np.array([d.mean() if d.size else np.nan for d in data])
            cis = [bootstrap_ci(d) if d.size else (np.nan, np.nan) for d in data]
            err = np.array(
                [[m - lo, hi - m] for m, (lo, hi) in zip(means, cis, strict=True)]
            ).T.reshape(2, len(labels))
            if panel.logy:  # a bar's length means nothing on a log axis: the mean as a point
                ax.errorbar(pos, means, yerr=err, fmt="o", color="C0", capsize=4, ms=7)
            else:
                ax.bar(pos, means, yerr=err, capsize=4, color="C0", alpha=0.55)
        for p, d in zip(pos, data, strict=True):
            ax.plot(p + rng.uniform(-0.12, 0.12, d.size), d, "k.", ms=5, alpha=0.8)
            if d.size == 0:  # at the group's x, just above the axes' bottom, whatever the y range
                ax.text(
                    p, 0.04, "missing", ha="center", fontsize=7, transform=ax.get_xaxis_transform()
                )
        ax.set_xticks(pos, labels, rotation=20 if len(labels) > 3 else 0, fontsize=8)
        ax.set_xlim(-0.6, max(len(labels), 1) - 0.4)  # a bar's room for every group, points too
        if panel.logy and any(np.any(d > 0) for d in data):  # log of nothing fails
            ax.set_yscale("log")
        ax.set_ylabel(panel.ylabel)
        ax.set_title(_wrapped(f"({LETTERS[i]}) {panel.title}", width), fontsize=10, loc="left")
        ax.grid(alpha=0.3, axis="y")
    return _finish(fig, axes, len(panels), title, path)


def tracking_from_files(files: Mapping[str, Path], path: str | Path, title: str) -> Path | None:
    """The Fig. 4 layout for the controllers whose ``trajectory.csv`` files are given.

    Controllers whose file is missing are left out; None if none is there.
    """
    records: dict[str, EpisodeRecord] = {}
    for label, file in files.items():
        record = read_trajectory(file)
        if record is not None:
            records[label] = record
    if not records:
        return None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return plot_tracking(records, path, title=title)


def _wrapped(title: str, inches: float) -> str:
    """``title`` in lines that fit a panel ``inches`` wide (10 pt: ~12 characters per inch).

    A long title is otherwise cut off by its neighbour.

    >>> _wrapped("(A) a title of some length", 1.5).splitlines()
    ['(A) a title of', 'some length']
    """
    return textwrap.fill(title, width=max(10, int(12.5 * inches)))


def _finish(fig: Any, axes: Any, used: int, title: str, path: str | Path) -> Path:
    """Blank the unused cells of the ``axes`` grid, title the figure and write it to ``path``."""
    nrows, ncols = axes.shape
    for j in range(used, nrows * ncols):
        axes[j // ncols, j % ncols].axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
