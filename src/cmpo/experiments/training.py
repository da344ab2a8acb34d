"""Training performance (paper Section 7.2.2, Figs. 7A, 7C, 7D and 8): claims C4–C7.

Runs: SAC, MBPO, AMPO and CMPO on ``basic``, one per seed (5 by default, as in Fig. 7A).
Learning curves are the runs' periodic evaluations (``eval.csv``: the deterministic policy on
the fixed evaluation seed) against env steps.

- C4 "learns faster": the normalised area under the eval-return curve (its mean height over
  training) of CMPO exceeds each baseline's; "asymptote above SAC": CMPO's last evaluation
  return is at least SAC's. Env steps to 90 % of the tuned PID's return on the same
  evaluation are tabled as a second sample-efficiency number.
- C5: the per-seed least-squares slope of ξ (``curiosity.csv``) against env steps is positive.
- C6: over the first third of the curiosity updates the adaptive intrinsic reward (column
  ``intrinsic``) is below what the fixed ratio η₀ would give on the same batches
  (``intrinsic_fixed``); over the last third it is still at least 10 % of the fixed one.
- C7: the trained CMPO agent's rmse (30 s, disturbance seed 1000 + seed) is below each
  baseline's.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from cmpo.experiments.base import (
    MRAD,
    Context,
    Experiment,
    agent_eval,
    iqm_cell,
    median_tracking,
    summary_cell,
    tracking_table,
)
from cmpo.experiments.figures import ALGO_COLOURS, Panel, band_series, curves_figure
from cmpo.experiments.report import (
    ClaimResult,
    Condition,
    at_least,
    compare,
    fmt,
    markdown_table,
    sign,
)
from cmpo.experiments.spec import Budget, EvalSpec, Plan, RunSpec
from cmpo.experiments.stats import area_under_curve, slope, steps_to_threshold

ALGOS = ("sac", "mbpo", "ampo", "cmpo")
LABELS = {"sac": "SAC", "mbpo": "MBPO", "ampo": "AMPO", "cmpo": "CMPO"}
#: Sample-efficiency threshold: this share of the tuned PID's return on the same evaluation.
THRESHOLD_SHARE = 0.9
#: C6 "stays effective": the late adaptive intrinsic reward is at least this × the fixed one.
EFFECTIVE_SHARE = 0.1
#: ξ slopes are reported per this many env steps.
PER_STEPS = 10_000


def training_runs(budget: Budget, seeds: int) -> dict[str, list[RunSpec]]:
    """Algorithm → its runs on basic, seeds ``0 … seeds−1``."""
    return {a: [budget.run(a, "basic", s) for s in range(seeds)] for a in ALGOS}


def threshold_eval(budget: Budget) -> EvalSpec:
    """The tuned PID on the runs' own periodic evaluation (same seed, duration, p_d, reward).

    Its return is summed with the runs' own reward (``task.reward_*``), so that the threshold
    is on the scale of their ``eval.csv`` returns whatever the preset's reward.

    Raises:
        ValueError: If the budget averages its evaluations over several seeds
            (``task.arm_eval_runs`` > 1): the threshold is one run on ``eval_seed``.
    """
    task = budget.config().task
    if task.arm_eval_runs != 1:
        raise ValueError(
            f"task.arm_eval_runs={task.arm_eval_runs!r}: C4's PID threshold is one evaluation "
            f"on eval_seed {task.eval_seed}, so the runs' eval.csv must be too; accepted: 1"
        )
    return EvalSpec(
        "pid",
        "basic",
        task.eval_seed,
        disturbance_prob=task.disturbance_prob,
        duration=task.eval_duration,
        reward=(task.reward_sigma, task.reward_varsigma, task.reward_tail),
    )


def _agent_evals(budget: Budget, seeds: int) -> dict[str, list[EvalSpec]]:
    return {
        a: [agent_eval(budget, r) for r in runs] for a, runs in training_runs(budget, seeds).items()
    }


def _thirds(values: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    k = max(1, math.ceil(len(values) / 3))
    return values[:k], values[-k:]


class Training(Experiment):
    """C4–C7 (Figs. 7A, 7C, 7D, 8): CMPO against SAC, MBPO and AMPO on basic."""

    name = "training"
    claims = ("C4", "C5", "C6", "C7")
    default_seeds = 5
    summary = "C4-C7: learning curves, xi and eta of CMPO vs SAC, MBPO, AMPO (Figs. 7, 8)"

    def declare(self, seeds: int, budget: Budget) -> Plan:
        """Four algorithms × seeds on basic, their agents' evaluations, the PID threshold."""
        runs = [r for rs in training_runs(budget, seeds).values() for r in rs]
        evals = [e for es in _agent_evals(budget, seeds).values() for e in es]
        return Plan(tuple(runs), (*evals, threshold_eval(budget)))

    def analyse(self, ctx: Context) -> list[ClaimResult]:
        """C4–C7 with Fig. 7 (A: reward, rmse curves; C: ξ; D: intrinsic) and Fig. 8."""
        runs = training_runs(ctx.budget, ctx.seeds)
        return [
            self._c4(ctx, runs),
            *self._c5_c6(ctx, runs["cmpo"]),
            self._c7(ctx),
        ]

    # ----------------------------------------------------------------- C4
    def _c4(self, ctx: Context, runs: dict[str, list[RunSpec]]) -> ClaimResult:
        pid_return = ctx.eval_value(threshold_eval(ctx.budget), "return")
        pid_rmse = ctx.eval_value(threshold_eval(ctx.budget), "rmse")
        threshold = THRESHOLD_SHARE * pid_return if math.isfinite(pid_return) else math.nan
        returns = {a: ctx.curves(runs[a], "return") for a in ALGOS}
        rmses = {a: ctx.curves(runs[a], "rmse") for a in ALGOS}
        auc = {a: np.array([area_under_curve(x, y) for x, y in returns[a]]) for a in ALGOS}
        final = {a: np.array([y[-1] for _, y in returns[a]]) for a in ALGOS}
        final_rmse = {a: np.array([y[-1] for _, y in rmses[a]]) for a in ALGOS}
        reach = {
            a: np.array([steps_to_threshold(x, y, threshold) for x, y in returns[a]]) for a in ALGOS
        }
        path = ctx.folder / "fig7a_learning_curves.png"
        hlines = (
            {f"{THRESHOLD_SHARE:.0%} of tuned PID": threshold} if math.isfinite(threshold) else {}
        )
        curves_figure(
            [
                Panel(
                    f"evaluation return ({ctx.budget.config().task.eval_duration:g} s, fixed "
                    "seed), mean and 95 % CI",
                    "eval return",
                    [
                        s
                        for a in ALGOS
                        if (s := band_series(LABELS[a], returns[a], colour=ALGO_COLOURS[a]))
                        is not None
                    ],
                    hlines=hlines,
                    letter="A",
                ),
                Panel(
                    "evaluation rmse (t ≥ 5 s, mean over joints)",
                    "rmse [mrad]",
                    [
                        s
                        for a in ALGOS
                        if (
                            s := band_series(
                                LABELS[a],
                                [(x, y * MRAD) for x, y in rmses[a]],
                                colour=ALGO_COLOURS[a],
                            )
                        )
                        is not None
                    ],
                    logy=True,
                    hlines={"tuned PID": pid_rmse * MRAD} if math.isfinite(pid_rmse) else {},
                    letter="A′",
                ),
            ],
            path,
            f"Fig. 7A: learning on basic ({ctx.seeds} seeds)",
        )
        rows = []
        for a in ALGOS:
            r = reach[a]
            reached = r[np.isfinite(r)]
            median = fmt(float(np.median(r))) if r.size else "n/a"
            rows.append(
                [
                    LABELS[a],
                    f"{len(returns[a])}/{len(runs[a])}",
                    summary_cell(auc[a], 1.0, 4),
                    iqm_cell(auc[a]),
                    summary_cell(final[a], 1.0, 4),
                    summary_cell(final_rmse[a], MRAD),
                    f"{median} ({reached.size}/{r.size} reached)",
                ]
            )
        table = markdown_table(
            [
                "algorithm",
                "runs",
                "AUC (mean eval return)",
                "AUC IQM",
                "final eval return",
                "final rmse [mrad]",
                f"env steps to {fmt(threshold, 1.0, 4)} (median)",
            ],
            rows,
        )
        conditions = [
            compare(
                f"CMPO learns faster than {LABELS[a]} (larger area under the eval-return curve)",
                auc["cmpo"],
                auc[a],
                "higher",
                ("CMPO", LABELS[a]),
            )
            for a in ("sac", "mbpo", "ampo")
        ]
        conditions.append(
            compare(
                "CMPO's asymptote is at least SAC's (read as the last evaluation return; the "
                "curves have not converged at this budget)",
                final["cmpo"],
                final["sac"],
                "higher",
                ("CMPO", "SAC"),
            )
        )
        return ClaimResult(
            "C4",
            "CMPO learns faster than SAC, MBPO and AMPO (5 seeds); asymptote slightly above SAC",
            "Fig. 7A",
            conditions,
            table,
            [path.name],
            f"AUC: trapezoid area under the eval-return curve divided by its env-step range. "
            f"Threshold: {THRESHOLD_SHARE:.0%} of the tuned PID's return "
            f"({fmt(pid_return, 1.0, 4)}) on the runs' own evaluation. The final rmse here is "
            "the runs' last periodic evaluation (disturbance seed "
            f"{ctx.budget.config().task.eval_seed}); C7 evaluates the same final agents on "
            "seeds 1000 + seed, so its numbers differ.",
        )

    # ----------------------------------------------------------------- C5, C6
    def _c5_c6(self, ctx: Context, runs: list[RunSpec]) -> list[ClaimResult]:
        xi_curves = ctx.curves(runs, "xi", "curiosity.csv")
        eta_curves = ctx.curves(runs, "eta", "curiosity.csv")
        intrinsic = ctx.curves(runs, "intrinsic", "curiosity.csv")
        fixed = ctx.curves(runs, "intrinsic_fixed", "curiosity.csv")
        slopes = np.array([slope(x, y) * PER_STEPS for x, y in xi_curves if len(np.unique(x)) > 1])
        early, late, nonpositive = [], [], 0
        for spec in runs:  # both columns of the same run, row by row
            ci = ctx.curve(spec, "intrinsic", "curiosity.csv")
            cf = ctx.curve(spec, "intrinsic_fixed", "curiosity.csv")
            if ci is None or cf is None or len(ci[1]) == 0:
                continue
            if not np.array_equal(ci[0], cf[0]):
                raise ValueError(
                    f"{ctx.layout.run_folder(spec) / 'curiosity.csv'}: intrinsic and "
                    "intrinsic_fixed are not logged at the same env steps"
                )
            ei, li = _thirds(ci[1])
            ef, lf = _thirds(cf[1])
            early.append(float(ei.mean() - ef.mean()))
            if lf.mean() > 0:
                late.append(float(li.mean() / lf.mean()))
            else:  # the signed r^o's late mean is not positive: no ratio to take
                nonpositive += 1
        path_cd = ctx.folder / "fig7cd_curiosity.png"
        returns = ctx.curves(runs, "return")
        xi_series = band_series("ξ (real-data share)", xi_curves)
        ret_series = band_series("eval return", returns)
        curves_figure(
            [
                Panel(
                    "real-data share ξ (Eq. 26) and the evaluation return",
                    "ξ",
                    [xi_series] if xi_series is not None else [],
                    right=[ret_series] if ret_series is not None else [],
                    right_ylabel="eval return",
                    letter="C",
                ),
                Panel(
                    "intrinsic reward, adaptive η vs fixed η₀ on the same batches; η dashed",
                    "mean intrinsic reward",
                    [
                        s
                        for s in (
                            band_series("adaptive η (Eqs. 21-25)", intrinsic),
                            band_series("fixed η₀", fixed),
                        )
                        if s is not None
                    ],
                    right=[eta] if (eta := band_series("η", eta_curves)) is not None else [],
                    right_ylabel="curiosity ratio η",
                    letter="D",
                ),
            ],
            path_cd,
            f"Fig. 7C, D: CMPO's schedules on basic ({ctx.seeds} seeds)",
        )
        xi_rows = [
            [f"seed {r.seed}", fmt(float(y[0])), fmt(float(y[-1])), fmt(slope(x, y) * PER_STEPS)]
            for r in runs
            if (c := ctx.curve(r, "xi", "curiosity.csv")) is not None
            for x, y in [c]
            if len(np.unique(x)) > 1
        ]
        c5 = ClaimResult(
            "C5",
            "the real-data share ξ trends upward during training",
            "Fig. 7C",
            [
                sign(
                    f"the least-squares slope of ξ against env steps is positive (per "
                    f"{PER_STEPS:,} steps)",
                    slopes,
                    True,
                    "slope",
                )
            ],
            markdown_table(["run", "first ξ", "last ξ", f"slope per {PER_STEPS:,} steps"], xi_rows),
            [path_cd.name],
            "ξ as logged at every world-model retrain (curiosity.csv)."
            + _xi_clip_note(ctx, [y for _, y in xi_curves]),
        )
        c6_conditions: list[Condition] = [
            sign(
                "early (first third of the curiosity updates) the adaptive intrinsic reward is "
                "below the fixed ratio's",
                np.array(early),
                False,
                "adaptive − fixed",
            ),
            at_least(
                f"late (last third) the adaptive intrinsic reward is at least "
                f"{EFFECTIVE_SHARE:.0%} of the fixed ratio's",
                np.array(late),
                EFFECTIVE_SHARE,
                "adaptive / fixed",
            ),
        ]
        c6 = ClaimResult(
            "C6",
            "adaptive η gives smaller intrinsic reward than a fixed ratio early and stays "
            "effective late",
            "Fig. 7D",
            c6_conditions,
            "",
            [path_cd.name],
            "Both columns come from the same CMPO runs: `intrinsic` is η·r^o, `intrinsic_fixed` "
            "is η₀·r^o on the same fresh batches (curiosity.csv), so their ratio is η/η₀: "
            "these conditions test η's trajectory (below η₀ early, not vanishing late), not an "
            "independent effect of the adaptation."
            + (
                f" {nonpositive} run(s) left out of the late ratio: their fixed-ratio mean of "
                "the last third is not positive (r^o is signed)."
                if nonpositive
                else ""
            ),
        )
        return [c5, c6]

    # ----------------------------------------------------------------- C7
    def _c7(self, ctx: Context) -> ClaimResult:
        ev = _agent_evals(ctx.budget, ctx.seeds)
        figures = []
        made = median_tracking(
            ctx,
            ev["cmpo"],
            {LABELS[a]: ev[a] for a in ALGOS},
            "fig8_tracking.png",
            lambda i: (
                f"Fig. 8: trained agents on basic (seed {i}, the median-rmse CMPO; "
                f"disturbance seed {ev['cmpo'][i].seed})"
            ),
        )
        if made is not None:
            figures.append(made)
        rmse = {a: ctx.eval_values(ev[a], "rmse") for a in ALGOS}
        return ClaimResult(
            "C7",
            "trained CMPO tracks better than trained SAC, MBPO and AMPO",
            "Fig. 8",
            [
                compare(
                    f"CMPO's rmse on basic is below {LABELS[a]}'s",
                    rmse["cmpo"],
                    rmse[a],
                    "lower",
                    ("CMPO", LABELS[a]),
                    MRAD,
                    " mrad",
                )
                for a in ("sac", "mbpo", "ampo")
            ],
            tracking_table(ctx, {LABELS[a]: ev[a] for a in ALGOS}),
            figures,
            f"{ctx.budget.config().task.eval_duration:g} s evaluations of the final agents on "
            "disturbance seeds 1000 + seed.",
        )


def _xi_clip_note(ctx: Context, curves: list[NDArray[np.float64]]) -> str:
    """Say how often ξ (each run's logged values) sat on a clip bound of Eq. 26."""
    cmpo = ctx.budget.config().cmpo
    if not curves:
        return ""
    values = np.concatenate(curves)
    at_max = int(np.sum(np.isclose(values, cmpo.xi_max)))
    at_min = int(np.sum(np.isclose(values, cmpo.xi_min)))
    if at_max + at_min == 0:
        return ""
    return (
        f" Of {values.size} logged values, {at_max} sit at ξ_max = {cmpo.xi_max:g} and "
        f"{at_min} at ξ_min = {cmpo.xi_min:g}: where Eq. 26's clip holds ξ on a bound, a "
        'trend cannot appear (BENCHMARKS.md, "ξ never leaves ξ_max").'
    )


EXPERIMENT = Training()
