"""Ablations (paper Section 7.2.3, Fig. 11): claim C10.

Runs: CMPO on ``basic`` and its three ablations (``--no-expansion``, ``--no-posneg``,
``--no-scheduler``; SPEC §7), one per seed (5 by default).

Each ablation is tested for the one effect the paper reports for it, declared before the
runs (one test each, so noise cannot pass by either of two routes):

- no expansion: "reward convergence is less stable" — a larger instability (mean drop between
  consecutive evaluations) over the second half of training, where the curves converge; the
  first half holds the collapse after the near-random start that every variant shows;
- no positive–negative intrinsic: "the rate of convergence ... substantially reduced" — a
  smaller area under the eval-return curve;
- no scheduler: "the same distress" — a smaller area under the curve as well.

A diverged evaluation scores the worst return the evaluation allows (docs/spec-notes.md §60).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cmpo.experiments.base import Context, Experiment, iqm_cell, summary_cell
from cmpo.experiments.figures import BarPanel, Panel, band_series, bars_figure, curves_figure
from cmpo.experiments.report import ClaimResult, compare, markdown_table
from cmpo.experiments.spec import Budget, Plan, RunSpec
from cmpo.experiments.stats import area_under_curve, instability

#: Ablation name → overrides (Fig. 11's three modules).
ABLATIONS = {
    "no-expansion": {"cmpo.expansion": False},
    "no-posneg": {"cmpo.posneg": False},
    "no-scheduler": {"cmpo.scheduler": False},
}
#: Ablation name → the effect the paper reports for it: "slower" (smaller area under the
#: curve) or "less stable" (larger late instability).
EFFECTS = {"no-expansion": "less stable", "no-posneg": "slower", "no-scheduler": "slower"}
#: Instability is measured from this fraction of the training budget on.
LATE_FROM = 0.5


def ablation_runs(budget: Budget, seeds: int) -> dict[str, list[RunSpec]]:
    """``CMPO`` and each ablation → its runs on basic."""
    out = {"CMPO": [budget.run("cmpo", "basic", s) for s in range(seeds)]}
    for name, overrides in ABLATIONS.items():
        out[name] = [budget.run("cmpo", "basic", s, overrides) for s in range(seeds)]
    return out


def late_instability(x: NDArray[np.float64], y: NDArray[np.float64], start: float) -> float:
    """Instability of the evaluations at ``x >= start`` (the converging part of a curve).

    >>> late_instability(np.array([1.0, 2, 3, 4]), np.array([9.0, 0, 5, 4]), 2.5)
    1.0
    """
    return instability(y[x >= start])


class Ablation(Experiment):
    """C10 (Fig. 11): CMPO without curiosity expansion, positive–negative or scheduler."""

    name = "ablation"
    claims = ("C10",)
    default_seeds = 5
    summary = "C10: CMPO without expansion, positive-negative intrinsic or scheduler (Fig. 11)"

    def declare(self, seeds: int, budget: Budget) -> Plan:
        """Full CMPO and the three ablations per seed."""
        return Plan(tuple(r for rs in ablation_runs(budget, seeds).values() for r in rs))

    def analyse(self, ctx: Context) -> list[ClaimResult]:
        """C10 with Fig. 11 (curves and a box summary)."""
        runs = ablation_runs(ctx.budget, ctx.seeds)
        curves = {k: ctx.curves(v, "return") for k, v in runs.items()}
        auc: dict[str, NDArray[np.float64]] = {
            k: np.array([area_under_curve(x, y) for x, y in c]) for k, c in curves.items()
        }
        late = LATE_FROM * ctx.budget.config().total_steps
        unstable = {
            k: np.array([late_instability(x, y, late) for x, y in c]) for k, c in curves.items()
        }
        final = {k: np.array([y[-1] for _, y in c]) for k, c in curves.items()}
        path = ctx.folder / "fig11_ablation_curves.png"
        curves_figure(
            [
                Panel(
                    "evaluation return, mean and 95 % CI",
                    "eval return",
                    [s for k, c in curves.items() if (s := band_series(k, c)) is not None],
                )
            ],
            path,
            f"Fig. 11: CMPO and its ablations on basic ({ctx.seeds} seeds)",
        )
        box = ctx.folder / "fig11_ablation_summary.png"
        bars_figure(
            [
                BarPanel("area under the eval-return curve", "AUC (mean eval return)", auc, "box"),
                BarPanel("last evaluation return", "eval return", final, "box"),
                BarPanel(
                    "late instability (mean drop between evaluations, second half)",
                    "mean drop",
                    unstable,
                    "box",
                ),
            ],
            box,
            "Fig. 11: ablation summary (every dot a seed)",
        )
        conditions = [
            compare(
                f"removing {name.removeprefix('no-')} makes learning less stable",
                unstable[name],
                unstable["CMPO"],
                "higher",
                (f"{name} late instability", "CMPO late instability"),
            )
            if EFFECTS[name] == "less stable"
            else compare(
                f"removing {name.removeprefix('no-')} slows learning",
                auc["CMPO"],
                auc[name],
                "higher",
                ("CMPO AUC", f"{name} AUC"),
            )
            for name in ABLATIONS
        ]
        table = markdown_table(
            [
                "variant",
                "runs",
                "AUC (mean eval return)",
                "AUC IQM",
                "last eval return",
                "late instability",
            ],
            [
                [
                    k,
                    f"{len(curves[k])}/{len(runs[k])}",
                    summary_cell(auc[k], 1.0, 4),
                    iqm_cell(auc[k]),
                    summary_cell(final[k], 1.0, 4),
                    summary_cell(unstable[k]),
                ]
                for k in runs
            ],
        )
        return [
            ClaimResult(
                "C10",
                "removing any of expansion, positive–negative or scheduler slows or "
                "destabilises learning",
                "Fig. 11",
                conditions,
                table,
                [path.name, box.name],
                "no-expansion keeps η = η₀, no-posneg makes every sign +1, no-scheduler keeps "
                f"ξ = ξ₀ = {ctx.budget.config().cmpo.xi_init:g} (SPEC §7). Where the full "
                "CMPO's ξ sits on its clip bound all along (see C5), no-scheduler compares two "
                "fixed real-data shares rather than a schedule against none.",
            )
        ]


EXPERIMENT = Ablation()
