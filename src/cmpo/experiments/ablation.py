"""Ablations (paper Section 7.2.3, Fig. 11): claim C10.

Runs: CMPO on ``basic`` and its three ablations (``--no-expansion``, ``--no-posneg``,
``--no-scheduler``; SPEC §7), one per seed (5 by default).

For each ablation the claim "slows or destabilises learning" holds when either the full CMPO
has the larger area under the eval-return curve (slower without the part) or the ablation has
the larger instability (mean drop between consecutive evaluations); the condition takes the
better of the two statuses, and both numbers are shown.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cmpo.experiments.base import Context, Experiment, summary_cell
from cmpo.experiments.figures import BarPanel, Panel, band_series, bars_figure, curves_figure
from cmpo.experiments.report import ClaimResult, Condition, compare, markdown_table
from cmpo.experiments.spec import Budget, Plan, RunSpec
from cmpo.experiments.stats import area_under_curve, instability

#: Ablation name → overrides (Fig. 11's three modules).
ABLATIONS = {
    "no-expansion": {"cmpo.expansion": False},
    "no-posneg": {"cmpo.posneg": False},
    "no-scheduler": {"cmpo.scheduler": False},
}
_RANK = {"holds": 3, "weak": 2, "fails": 1, "missing": 0}


def ablation_runs(budget: Budget, seeds: int) -> dict[str, list[RunSpec]]:
    """``CMPO`` and each ablation → its runs on basic."""
    out = {"CMPO": [budget.run("cmpo", "basic", s) for s in range(seeds)]}
    for name, overrides in ABLATIONS.items():
        out[name] = [budget.run("cmpo", "basic", s, overrides) for s in range(seeds)]
    return out


def either(text: str, first: Condition, second: Condition) -> Condition:
    """A condition that holds as well as the better of two alternatives.

    >>> a, b = Condition("a", "fails", "1"), Condition("b", "weak", "2")
    >>> either("a or b", a, b).status
    'weak'
    """
    best = first if _RANK[first.status] >= _RANK[second.status] else second
    if "missing" in (first.status, second.status):
        best = first if first.status == "missing" else second
    return Condition(
        text,
        best.status,
        f"slower: {first.status}, {first.numbers}; less stable: {second.status}, {second.numbers}",
    )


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
        unstable = {k: np.array([instability(y) for _, y in c]) for k, c in curves.items()}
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
                    "instability (mean drop between evaluations)", "mean drop", unstable, "box"
                ),
            ],
            box,
            "Fig. 11: ablation summary (every dot a seed)",
        )
        conditions = [
            either(
                f"removing {name.removeprefix('no-')} slows or destabilises learning",
                compare("", auc["CMPO"], auc[name], "higher", ("CMPO AUC", f"{name} AUC")),
                compare(
                    "",
                    unstable[name],
                    unstable["CMPO"],
                    "higher",
                    (f"{name} instability", "CMPO instability"),
                ),
            )
            for name in ABLATIONS
        ]
        table = markdown_table(
            ["variant", "runs", "AUC (mean eval return)", "last eval return", "instability"],
            [
                [
                    k,
                    f"{len(curves[k])}/{len(runs[k])}",
                    summary_cell(auc[k], 1.0, 4),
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
                "ξ = ξ₀ (SPEC §7).",
            )
        ]


EXPERIMENT = Ablation()
