"""The advanced controller (paper Section 7.2.2, Fig. 9): claim C8.

Runs: CMPO on ``basic`` per seed. Evaluations on ``basic`` (30 s, disturbance seed
1000 + seed): the sliding-mode controller (SPEC §5) with model errors ε ∈ {0, 0.1, 0.2, 0.3},
the trained CMPO agents and the tuned PID (for reference).

C8 holds when, against CMPO, sliding mode with the exact model (ε = 0) has the lower rmse but
the higher input cost and input fluctuation; its rmse rises with ε (positive per-seed slope);
and at the largest ε its rmse is above CMPO's.
"""

from __future__ import annotations

import numpy as np

from cmpo.experiments.base import (
    MRAD,
    Context,
    Experiment,
    agent_eval,
    classical_eval,
    cmpo_runs,
    median_tracking,
    plan_of,
    tracking_table,
)
from cmpo.experiments.figures import BarPanel, bars_figure
from cmpo.experiments.report import ClaimResult, compare, sign
from cmpo.experiments.spec import Budget, EvalSpec, Plan
from cmpo.experiments.stats import slope

#: Model errors ε of the sliding-mode controller's nominal model.
MODEL_ERRORS = (0.0, 0.1, 0.2, 0.3)


def _evals(budget: Budget, seeds: int) -> dict[str, list[EvalSpec]]:
    out = {
        f"smc{e:g}": [
            classical_eval(budget, "smc", "basic", s, model_error=e) for s in range(seeds)
        ]
        for e in MODEL_ERRORS
    }
    out["cmpo"] = [agent_eval(budget, r) for r in cmpo_runs(budget, seeds)]
    out["pid"] = [classical_eval(budget, "pid", "basic", s) for s in range(seeds)]
    return out


class Advanced(Experiment):
    """C8 (Fig. 9): sliding mode with model error against CMPO on basic."""

    name = "advanced"
    claims = ("C8",)
    default_seeds = 3
    summary = "C8: sliding mode with model errors 0-30 % vs CMPO on basic (Fig. 9)"

    def declare(self, seeds: int, budget: Budget) -> Plan:
        """CMPO per seed; sliding mode at each ε, CMPO and PID evaluated on basic."""
        return plan_of(cmpo_runs(budget, seeds), _evals(budget, seeds))

    def analyse(self, ctx: Context) -> list[ClaimResult]:
        """C8 with Fig. 9 (tracking and a bar summary)."""
        ev = _evals(ctx.budget, ctx.seeds)
        labels = {f"smc{e:g}": f"SMC ε={e:g}" for e in MODEL_ERRORS}
        labels.update(cmpo="CMPO", pid="PID (tuned)")
        figures = []
        made = median_tracking(
            ctx,
            ev["cmpo"],
            {labels[k]: ev[k] for k in labels if k != "pid"},
            "fig9_tracking.png",
            lambda i: f"Fig. 9: sliding mode with model error vs CMPO on basic (seed {i})",
        )
        if made is not None:
            figures.append(made)
        path = ctx.folder / "fig9_summary.png"
        bars_figure(
            [
                BarPanel(
                    "rmse (t ≥ 5 s)",
                    "rmse [mrad]",
                    {labels[k]: ctx.eval_values(ev[k], "rmse") for k in labels},
                    scale=MRAD,
                    logy=True,
                ),
                BarPanel(
                    "input cost (mean τ², both joints)",
                    "input cost [N²m²]",
                    {labels[k]: ctx.eval_values(ev[k], "input_cost") for k in labels},
                ),
                BarPanel(
                    "input fluctuation (mean |Δτ|, both joints)",
                    "fluctuation [N·m]",
                    {labels[k]: ctx.eval_values(ev[k], "input_fluctuation") for k in labels},
                ),
            ],
            path,
            f"Fig. 9: the advanced controller and CMPO on basic ({ctx.seeds} seeds)",
        )
        figures.append(path.name)
        slopes = []
        for s in range(ctx.seeds):
            rmses = [ctx.eval_value(ev[f"smc{e:g}"][s], "rmse") for e in MODEL_ERRORS]
            if all(np.isfinite(rmses)):
                slopes.append(slope(MODEL_ERRORS, rmses))
        worst = f"smc{MODEL_ERRORS[-1]:g}"

        def values(key: str, metric: str) -> np.ndarray:
            return ctx.eval_values(ev[key], metric)

        conditions = [
            compare(
                "with an exact model (ε = 0) sliding mode tracks better than CMPO",
                values("smc0", "rmse"),
                values("cmpo", "rmse"),
                "lower",
                ("SMC ε=0", "CMPO"),
                MRAD,
                " mrad",
            ),
            compare(
                "...but uses more input (input cost) than CMPO",
                values("smc0", "input_cost"),
                values("cmpo", "input_cost"),
                "higher",
                ("SMC ε=0", "CMPO"),
                1.0,
                " N²m²",
            ),
            compare(
                "...and a more fluctuating input than CMPO",
                values("smc0", "input_fluctuation"),
                values("cmpo", "input_fluctuation"),
                "higher",
                ("SMC ε=0", "CMPO"),
                1.0,
                " N·m",
            ),
            sign(
                "sliding mode degrades with model error (slope of rmse against ε > 0)",
                np.array(slopes),
                True,
                "slope",
                MRAD,
                " mrad per unit ε",
            ),
            compare(
                f"at ε = {MODEL_ERRORS[-1]:g} sliding mode falls behind CMPO (higher rmse)",
                values(worst, "rmse"),
                values("cmpo", "rmse"),
                "higher",
                (labels[worst], "CMPO"),
                MRAD,
                " mrad",
            ),
        ]
        return [
            ClaimResult(
                "C8",
                "sliding mode is best with an exact model but uses the most, most fluctuating "
                "input; it degrades with model error and falls behind CMPO",
                "Fig. 9",
                conditions,
                tracking_table(ctx, {labels[k]: ev[k] for k in labels}),
                figures,
                "Model error ε scales the nominal masses, inertias and payload of the sliding-"
                "mode model by (1 + ε) (SPEC §1, §5); the plant is basic.",
            )
        ]


EXPERIMENT = Advanced()
