"""Disturbance (paper Section 7.2.2, Fig. 10): claim C9.

Runs: CMPO on ``basic`` per seed (trained with p_d = 0.75). Evaluations: each trained agent
on ``basic`` with disturbance probabilities p_d ∈ {0, 0.25, 0.5, 0.75, 1} (30 s, disturbance
seed 1000 + seed).

C9 holds when the rmse barely changes (the mean rmse at p_d = 1 within ±25 % of that at
p_d = 0) and the input cost rises with p_d (positive per-seed slope of input cost against p_d).
"""

from __future__ import annotations

import numpy as np

from cmpo.experiments.base import (
    MRAD,
    Context,
    Experiment,
    agent_eval,
    cmpo_runs,
    median_tracking,
    paired_values,
    plan_of,
    tracking_table,
)
from cmpo.experiments.figures import BarPanel, bars_figure
from cmpo.experiments.report import ClaimResult, sign, within
from cmpo.experiments.spec import Budget, EvalSpec, Plan
from cmpo.experiments.stats import slope

#: Disturbance probabilities p_d of the evaluations.
PROBABILITIES = (0.0, 0.25, 0.5, 0.75, 1.0)
#: "Barely changes": mean rmse at the largest p_d within ±25 % of that at the smallest.
BARELY = 0.25


def _evals(budget: Budget, seeds: int) -> dict[float, list[EvalSpec]]:
    runs = cmpo_runs(budget, seeds)
    return {p: [agent_eval(budget, r, "basic", p) for r in runs] for p in PROBABILITIES}


class Disturbance(Experiment):
    """C9 (Fig. 10): the trained CMPO agent under disturbance probabilities 0–1."""

    name = "disturbance"
    claims = ("C9",)
    default_seeds = 3
    summary = "C9: trained CMPO under disturbance probabilities 0-1 (Fig. 10)"

    def declare(self, seeds: int, budget: Budget) -> Plan:
        """CMPO per seed, each agent evaluated at every p_d."""
        return plan_of(cmpo_runs(budget, seeds), _evals(budget, seeds))

    def analyse(self, ctx: Context) -> list[ClaimResult]:
        """C9 with Fig. 10 (tracking per p_d and a bar summary)."""
        ev = _evals(ctx.budget, ctx.seeds)
        labels = {p: f"p_d={p:g}" for p in PROBABILITIES}
        figures = []
        made = median_tracking(
            ctx,
            ev[0.75] if 0.75 in ev else ev[PROBABILITIES[-1]],
            {labels[p]: ev[p] for p in PROBABILITIES},
            "fig10_tracking.png",
            lambda i: f"Fig. 10: CMPO under disturbance probabilities (seed {i})",
        )
        if made is not None:
            figures.append(made)
        path = ctx.folder / "fig10_summary.png"
        bars_figure(
            [
                BarPanel(
                    "rmse (t ≥ 5 s)",
                    "rmse [mrad]",
                    {labels[p]: ctx.eval_values(ev[p], "rmse") for p in PROBABILITIES},
                    scale=MRAD,
                ),
                BarPanel(
                    "input cost (mean τ², both joints)",
                    "input cost [N²m²]",
                    {labels[p]: ctx.eval_values(ev[p], "input_cost") for p in PROBABILITIES},
                ),
            ],
            path,
            f"Fig. 10: CMPO against the disturbance probability ({ctx.seeds} seeds)",
            ncols=2,
        )
        figures.append(path.name)
        slopes = []
        for s in range(ctx.seeds):
            costs = [ctx.eval_value(ev[p][s], "input_cost") for p in PROBABILITIES]
            if all(np.isfinite(costs)):
                slopes.append(slope(PROBABILITIES, costs))
        lo, hi = PROBABILITIES[0], PROBABILITIES[-1]
        conditions = [
            within(
                f"the rmse barely changes: p_d = {hi:g} within ±{BARELY:.0%} of p_d = {lo:g}",
                *paired_values(ctx, ev[hi], ev[lo], "rmse"),
                BARELY,
                (f"p_d={hi:g}", f"p_d={lo:g}"),
                paired=True,  # the same agent and disturbance seed at both probabilities
            ),
            sign(
                "more disturbance, more input: slope of input cost against p_d > 0",
                np.array(slopes),
                True,
                "slope",
                1.0,
                " N²m² per unit p_d",
            ),
        ]
        return [
            ClaimResult(
                "C9",
                "disturbance probability barely changes tracking; more disturbance, more input",
                "Fig. 10",
                conditions,
                tracking_table(ctx, {labels[p]: ev[p] for p in PROBABILITIES}),
                figures,
                "The agents are trained with p_d = 0.75 and evaluated at each p_d; a disturbance "
                "is d ~ U(−2, 2) N·m per joint and step (SPEC §1).",
            )
        ]


EXPERIMENT = Disturbance()
