"""Fine-tuning (paper Section 7.2.1, Figs. 6 and 7B): claim C3.

Runs: CMPO on ``basic`` per seed (the source), and CMPO on ``large-change`` started from it
(``--init-from``) for 20 % of the source's env steps. Evaluations (disturbance seed
1000 + seed): the source agent on ``basic`` and, zero-shot, on ``large-change``; the
fine-tuned agent and the tuned PID on ``large-change``.

C3 holds when (a) the source agent converges slower on ``large-change`` than on ``basic``:
its settling time (the time after which every joint's ``|e|`` stays within 0.05 rad; the
whole run if never) is longer; (b) fine-tuning lowers the rmse on ``large-change``; and
(c) it recovers the source's own level: the fine-tuned rmse on ``large-change`` is at most
1.25 × the source's rmse on ``basic`` (per seed).
"""

from __future__ import annotations

import dataclasses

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
    settling_cell,
    settling_times,
    tracking_table,
)
from cmpo.experiments.figures import Panel, band_series, curves_figure
from cmpo.experiments.report import ClaimResult, at_most, compare, markdown_table
from cmpo.experiments.spec import Budget, EvalSpec, Plan, RunSpec

#: Fine-tuning budget as a share of the source run's env steps ("~20 %", Section 7.2.1).
FINETUNE_SHARE = 0.2
#: Band of the settling time [rad].
SETTLING_BAND = 0.05
#: "Recovered": fine-tuned rmse on large-change at most this × the source's rmse on basic.
RECOVERY = 1.25


def finetune_runs(budget: Budget, seeds: int) -> list[tuple[RunSpec, RunSpec]]:
    """(source, fine-tuned) per seed.

    The fine-tuned run starts from the source's networks, so a budget's PID start
    (``train.init_policy="pid"``, the ``pid-start`` preset) is turned off for it; under the
    other presets that override equals the default and drops out of the run's name.
    """
    steps = max(1, round(FINETUNE_SHARE * budget.config().total_steps))
    overrides = {"total_steps": steps, "train.init_policy": "random"}
    return [
        (src, budget.run("cmpo", "large-change", src.seed, overrides, src))
        for src in cmpo_runs(budget, seeds)
    ]


def _evals(budget: Budget, seeds: int) -> dict[str, list[EvalSpec]]:
    pairs = finetune_runs(budget, seeds)
    return {
        "source-basic": [agent_eval(budget, s, "basic") for s, _ in pairs],
        "source-large": [agent_eval(budget, s, "large-change") for s, _ in pairs],
        "ft-large": [agent_eval(budget, f, "large-change") for _, f in pairs],
        "pid-large": [classical_eval(budget, "pid", "large-change", s) for s in range(seeds)],
    }


class Finetune(Experiment):
    """C3 (Figs. 6, 7B): the basic agent on large-change, before and after fine-tuning."""

    name = "finetune"
    claims = ("C3",)
    default_seeds = 3
    summary = "C3: the basic CMPO agent on large-change, zero-shot and fine-tuned (Figs. 6, 7B)"

    def declare(self, seeds: int, budget: Budget) -> Plan:
        """Source and fine-tuned runs per seed, and their evaluations."""
        runs = [r for pair in finetune_runs(budget, seeds) for r in pair]
        return plan_of(runs, _evals(budget, seeds))

    def analyse(self, ctx: Context) -> list[ClaimResult]:
        """C3 with the tracking figure (Fig. 6) and the learning curves (Fig. 7B)."""
        pairs = finetune_runs(ctx.budget, ctx.seeds)
        ev = _evals(ctx.budget, ctx.seeds)
        figures = []
        made = median_tracking(
            ctx,
            ev["source-large"],
            {
                "CMPO (basic agent)": ev["source-large"],
                "CMPO fine-tuned": ev["ft-large"],
                "PID (tuned)": ev["pid-large"],
            },
            "fig6_large_change_tracking.png",
            lambda i: (
                f"Fig. 6: on large-change, the basic CMPO agent, fine-tuned CMPO and PID (seed {i})"
            ),
        )
        if made is not None:
            figures.append(made)
        source_curves = ctx.curves([s for s, _ in pairs])
        ft_curves = ctx.curves([f for _, f in pairs])
        series = [
            s
            for s in (
                band_series("trained on basic", source_curves),
                band_series("fine-tuned on large-change", ft_curves),
            )
            if s is not None
        ]
        path = ctx.folder / "fig7b_finetune_curves.png"
        curves_figure(
            [
                Panel(
                    "evaluation return: training on basic vs fine-tuning on large-change",
                    f"eval return ({ctx.budget.config().task.eval_duration:g} s)",
                    series,
                    "env steps of each run",
                )
            ],
            path,
            f"Fig. 7B: fine-tuning on large-change with {FINETUNE_SHARE:.0%} of the original "
            "env steps (the claim and its verdict: report.md)",
        )
        figures.append(path.name)

        settle_basic, never_basic = settling_times(ctx, ev["source-basic"], SETTLING_BAND)
        settle_large, never_large = settling_times(ctx, ev["source-large"], SETTLING_BAND)
        ft_large, src_basic = paired_values(ctx, ev["ft-large"], ev["source-basic"], "rmse")
        ratio = ft_large / src_basic if src_basic.size else src_basic
        settles = compare(
            f"the basic agent settles later on large-change than on basic (|e| ≤ "
            f"{SETTLING_BAND} rad for good)",
            settle_large,
            settle_basic,
            "higher",
            ("large-change", "basic"),
            1.0,
            " s",
        )
        if settle_basic.size and settle_large.size and never_basic.all() and never_large.all():
            # Both sides censored at the duration: "later" cannot be shown, and a zero
            # difference would read as a measurement.
            settles = dataclasses.replace(
                settles,
                status="fails",
                numbers=f"no evaluation settles within the band in {settle_basic.max():.3g} s "
                f"(basic {settle_basic.size}/{settle_basic.size}, large-change "
                f"{settle_large.size}/{settle_large.size} censored): not measurable at this "
                "tracking error",
            )
        ft_rmse, zero_shot = paired_values(ctx, ev["ft-large"], ev["source-large"], "rmse")
        lowers = compare(
            f"fine-tuning ({FINETUNE_SHARE:.0%} of the env steps) lowers the rmse on large-change",
            ft_rmse,
            zero_shot,
            "lower",
            ("fine-tuned", "zero-shot"),
            MRAD,
            " mrad",
            paired=True,
        )
        if ft_rmse.size:
            per_seed = ", ".join(f"{MRAD * d:+.0f}" for d in ft_rmse - zero_shot)
            lowers = dataclasses.replace(
                lowers,
                numbers=f"{lowers.numbers}; per seed (fine-tuned − zero-shot) {per_seed} mrad",
            )
        conditions = [
            settles,
            lowers,
            at_most(
                f"the fine-tuned rmse on large-change is at most {RECOVERY} × the basic agent's "
                "rmse on basic (per seed)",
                ratio,
                RECOVERY,
                "ratio",
            ),
        ]
        table = tracking_table(
            ctx,
            {
                "basic agent on basic": ev["source-basic"],
                "basic agent on large-change": ev["source-large"],
                "fine-tuned on large-change": ev["ft-large"],
                "PID on large-change": ev["pid-large"],
            },
        )
        table += "\n\n" + markdown_table(
            ["", f"settling time [s] (|e| ≤ {SETTLING_BAND} rad)"],
            [
                ["basic agent on basic", settling_cell(settle_basic, never_basic)],
                ["basic agent on large-change", settling_cell(settle_large, never_large)],
                [
                    "fine-tuned on large-change",
                    settling_cell(*settling_times(ctx, ev["ft-large"], SETTLING_BAND)),
                ],
            ],
        )
        steps = pairs[0][1].config(ctx.budget, ctx.layout.run_folder(pairs[0][0])).total_steps
        return [
            ClaimResult(
                "C3",
                "on large-change the basic agent converges slower; fine-tuning with ~20% of "
                "the original training recovers it",
                "Figs. 6, 7B",
                conditions,
                table,
                figures,
                f"Fine-tuning: `cmpo train --env large-change --init-from <basic run> "
                f"--total-steps {steps}` (networks and temperature kept, optimisers fresh).",
            )
        ]


EXPERIMENT = Finetune()
