"""Generalization (paper Section 7.2.1, Figs. 4 and 5): claims C1 and C2.

Runs: CMPO on ``basic``, one per seed. Evaluations (30 s, disturbance seed 1000 + seed): each
trained agent and the shipped tuned PID on ``basic`` and on ``small-change`` (same agent, same
gains). C1 compares the tracking error on ``basic``; C2 asks that both controllers track on
``small-change`` about as well as on ``basic`` (mean rmse within ±25 %) and that CMPO uses
less input (mean τ², summed over joints) than the PID there.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from cmpo.experiments.base import (
    MRAD,
    Context,
    Experiment,
    agent_eval,
    classical_eval,
    cmpo_runs,
    median_tracking,
    paired_values,
    plan_of,
    tracking_table,
)
from cmpo.experiments.report import ClaimResult, compare, within
from cmpo.experiments.spec import Budget, EvalSpec, Plan

#: "Similar tracking": the mean rmse on small-change within ±25 % of that on basic.
SIMILAR = 0.25


def _evals(budget: Budget, seeds: int) -> dict[str, list[EvalSpec]]:
    runs = cmpo_runs(budget, seeds)
    return {
        "cmpo-basic": [agent_eval(budget, r, "basic") for r in runs],
        "cmpo-small": [agent_eval(budget, r, "small-change") for r in runs],
        "pid-basic": [classical_eval(budget, "pid", "basic", s) for s in range(seeds)],
        "pid-small": [classical_eval(budget, "pid", "small-change", s) for s in range(seeds)],
    }


def _tracking_title(fig: str, variant: str, pid: list[EvalSpec], i: int) -> str:
    return (
        f"{fig.replace('fig', 'Fig. ')}: CMPO vs tuned PID on {variant} "
        f"(seed {i}, the median-rmse agent; disturbance seed {pid[i].seed})"
    )


class Generalization(Experiment):
    """C1 (Fig. 4) and C2 (Fig. 5): CMPO against the tuned PID on basic and small-change."""

    name = "generalization"
    claims = ("C1", "C2")
    default_seeds = 3
    summary = "C1, C2: trained CMPO vs tuned PID on basic and on small-change (Figs. 4, 5)"

    def declare(self, seeds: int, budget: Budget) -> Plan:
        """CMPO on basic per seed; agent and PID evaluations on basic and small-change."""
        return plan_of(cmpo_runs(budget, seeds), _evals(budget, seeds))

    def analyse(self, ctx: Context) -> list[ClaimResult]:
        """C1 and C2 with their tracking figures."""
        ev = _evals(ctx.budget, ctx.seeds)
        figures = {}
        for variant, fig, key in (("basic", "fig4", "basic"), ("small-change", "fig5", "small")):
            agent, pid = ev[f"cmpo-{key}"], ev[f"pid-{key}"]
            made = median_tracking(
                ctx,
                agent,
                {"CMPO": agent, "PID (tuned)": pid},
                f"{fig}_{variant}_tracking.png",
                functools.partial(_tracking_title, fig, variant, pid),
            )
            if made is not None:
                figures[key] = made

        def rmse(k: str) -> NDArray[np.float64]:
            return ctx.eval_values(ev[k], "rmse")

        c1 = ClaimResult(
            "C1",
            "on basic, trained CMPO's converged tracking error beats the tuned PID",
            "Fig. 4",
            [
                compare(
                    "CMPO's rmse (t ≥ 5 s, mean over joints) on basic is below the tuned PID's",
                    rmse("cmpo-basic"),
                    rmse("pid-basic"),
                    "lower",
                    ("CMPO", "PID"),
                    MRAD,
                    " mrad",
                )
            ],
            tracking_table(ctx, {"CMPO": ev["cmpo-basic"], "PID (tuned)": ev["pid-basic"]}),
            [figures["basic"]] if "basic" in figures else [],
            f"{ctx.budget.config().task.eval_duration:g} s evaluations on disturbance seeds "
            "1000 + seed; the PID has the shipped gains tuned on basic.",
        )
        c2 = ClaimResult(
            "C2",
            "on small-change, same agent and gains: similar tracking, CMPO uses less input",
            "Fig. 5",
            [
                within(
                    f"CMPO tracks small-change like basic (rmse ratio within ±{SIMILAR:.0%})",
                    *paired_values(ctx, ev["cmpo-small"], ev["cmpo-basic"], "rmse"),
                    SIMILAR,
                    ("small", "basic"),
                    paired=True,  # the same agent and disturbance seed on both arms
                ),
                within(
                    f"the PID tracks small-change like basic (rmse ratio within ±{SIMILAR:.0%})",
                    *paired_values(ctx, ev["pid-small"], ev["pid-basic"], "rmse"),
                    SIMILAR,
                    ("small", "basic"),
                    paired=True,
                ),
                compare(
                    "CMPO's input cost (mean τ², summed over joints) on small-change is below "
                    "the PID's",
                    ctx.eval_values(ev["cmpo-small"], "input_cost"),
                    ctx.eval_values(ev["pid-small"], "input_cost"),
                    "lower",
                    ("CMPO", "PID"),
                    1.0,
                    " N²m²",
                ),
            ],
            tracking_table(
                ctx,
                {
                    "CMPO on small-change": ev["cmpo-small"],
                    "PID on small-change": ev["pid-small"],
                    "CMPO on basic": ev["cmpo-basic"],
                    "PID on basic": ev["pid-basic"],
                },
            ),
            [figures["small"]] if "small" in figures else [],
            "The agent trained on basic and the PID gains tuned on basic, unchanged.",
        )
        return [c1, c2]


EXPERIMENT = Generalization()
