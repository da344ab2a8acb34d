"""Hyper-parameter sensitivity (paper Section 7.2.4, Fig. 12): claim C11.

Runs: CMPO on ``basic`` with each learning rate scaled by 0.1, 1 and 10 around its default,
one at a time, per seed: the agent's (actor, critic and temperature together, the paper's
"agent_lr"), the world model's (``model.lr``) and the curiosity network's (``curiosity.lr``);
plus the world model at 0.01 × its default, the "too small" rate.

The sensitivity of a learning rate is the spread ``max − min`` of the mean area under the
eval-return curve over its three values, in return units (the default's own mean is no scale:
it can be near zero). C11 holds when the agent's sensitivity is below the model's and below the
curiosity's (bootstrap over the seeds of every configuration, the shared default runs resampled
once), and the too-small model rate "fails to converge": a lower late return (the mean of the
evaluations in the last quarter of training) than the default. A diverged evaluation scores the
worst return the evaluation allows (docs/spec-notes.md §60).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from cmpo.experiments.base import Context, Experiment, iqm_cell, summary_cell
from cmpo.experiments.figures import BarPanel, Panel, band_series, bars_figure, curves_figure
from cmpo.experiments.report import ClaimResult, compare, compare_statistic, fmt, markdown_table
from cmpo.experiments.spec import Budget, Plan, RunSpec, config_value
from cmpo.experiments.stats import area_under_curve

#: Learning rate → the config fields it sets.
PARAMETERS = {
    "agent_lr": ("sac.lr_actor", "sac.lr_critic", "sac.lr_alpha"),
    "model_lr": ("model.lr",),
    "curiosity_lr": ("curiosity.lr",),
}
#: Factors around each default; the middle one is the default itself.
FACTORS = (0.1, 1.0, 10.0)
#: The "too small" world-model rate, as a factor of its default.
TOO_SMALL = 0.01
#: The late return averages the evaluations from this fraction of the training budget on.
LATE_FROM = 0.75


def _rounded(value: float) -> float:
    return float(f"{value:.3g}")


def default_rate(budget: Budget, parameter: str) -> float:
    """The budget's default value of ``parameter`` (its first config field)."""
    return _rounded(float(config_value(budget.config(), PARAMETERS[parameter][0])))


def sweep_values(budget: Budget, parameter: str) -> list[float]:
    """The rates whose spread measures the sensitivity: the default × :data:`FACTORS`."""
    return [_rounded(default_rate(budget, parameter) * f) for f in FACTORS]


def too_small_rate(budget: Budget) -> float:
    """The world model's "too small" rate: its default × :data:`TOO_SMALL`."""
    return _rounded(default_rate(budget, "model_lr") * TOO_SMALL)


def parameter_values(budget: Budget, parameter: str) -> list[float]:
    """Every rate tried for ``parameter``: the sweep, and the too-small one for the model."""
    extra = [too_small_rate(budget)] if parameter == "model_lr" else []
    return extra + sweep_values(budget, parameter)


def sensitivity_runs(budget: Budget, seeds: int) -> dict[str, dict[float, list[RunSpec]]]:
    """Parameter → rate → runs. The default rate's runs are plain CMPO (shared)."""
    return {
        p: {
            v: [budget.run("cmpo", "basic", s, dict.fromkeys(keys, v)) for s in range(seeds)]
            for v in parameter_values(budget, p)
        }
        for p, keys in PARAMETERS.items()
    }


def factor_colour(factor: float) -> str:
    """One colour per factor of the default, the same in every panel of Fig. 12.

    >>> factor_colour(1.0), factor_colour(0.01), factor_colour(10.0)
    ('C2', 'C3', 'C1')
    """
    palette = {TOO_SMALL: "C3", FACTORS[0]: "C0", 1.0: "C2", FACTORS[-1]: "C1"}
    return min(palette.items(), key=lambda kv: abs(math.log(kv[0] / factor)))[1]


def rate_label(parameter: str, value: float, default: float) -> str:
    """A legend entry: ``"model_lr=0.001 (default)"``.

    >>> rate_label("model_lr", 1e-4, 1e-3), rate_label("model_lr", 1e-3, 1e-3)
    ('model_lr=0.0001', 'model_lr=0.001 (default)')
    """
    return f"{parameter}={value:g}" + (" (default)" if value == default else "")


def spread(groups: Sequence[NDArray[np.float64]]) -> float:
    """``max − min`` of the groups' means.

    >>> spread([np.array([1.0, 3.0]), np.array([4.0]), np.array([5.0])])
    3.0
    """
    means = [float(g.mean()) for g in groups]
    return max(means) - min(means)


def late_return(x: NDArray[np.float64], y: NDArray[np.float64], start: float) -> float:
    """Mean of the evaluations at ``x >= start`` (the last one if none is that late).

    >>> late_return(np.array([1.0, 2, 3, 4]), np.array([9.0, 0, 5, 4]), 2.5)
    4.5
    """
    late = y[x >= start]
    return float(late.mean()) if late.size else float(y[-1])


class Sensitivity(Experiment):
    """C11 (Fig. 12): CMPO's sensitivity to the agent's, model's and curiosity's rates."""

    name = "sensitivity"
    claims = ("C11",)
    default_seeds = 3
    summary = "C11: CMPO with agent, model and curiosity learning rates x0.1, x1, x10 (Fig. 12)"

    def declare(self, seeds: int, budget: Budget) -> Plan:
        """CMPO per rate and seed (the default's runs shared)."""
        runs = sensitivity_runs(budget, seeds)
        return Plan(tuple(r for by_value in runs.values() for rs in by_value.values() for r in rs))

    def analyse(self, ctx: Context) -> list[ClaimResult]:
        """C11 with Fig. 12 (curves per rate, and a box summary)."""
        runs = sensitivity_runs(ctx.budget, ctx.seeds)
        curves = {p: {v: ctx.curves(rs) for v, rs in by_v.items()} for p, by_v in runs.items()}
        defaults = {p: default_rate(ctx.budget, p) for p in PARAMETERS}
        auc = {
            p: {v: np.array([area_under_curve(x, y) for x, y in c]) for v, c in by_v.items()}
            for p, by_v in curves.items()
        }
        late = LATE_FROM * ctx.budget.config().total_steps
        final = {
            p: {v: np.array([late_return(x, y, late) for x, y in c]) for v, c in by_v.items()}
            for p, by_v in curves.items()
        }
        path = ctx.folder / "fig12_sensitivity_curves.png"
        curves_figure(
            [
                Panel(
                    f"{p}: evaluation return per rate",
                    "eval return",
                    [
                        dataclasses.replace(s, colour=factor_colour(v / defaults[p]))
                        for v, c in by_v.items()
                        if (s := band_series(rate_label(p, v, defaults[p]), c)) is not None
                    ],
                )
                for p, by_v in curves.items()
            ],
            path,
            f"Fig. 12: sensitivity of CMPO to its learning rates ({ctx.seeds} seeds)",
            ncols=3,
            sharey=True,
        )
        box = ctx.folder / "fig12_sensitivity_summary.png"
        bars_figure(
            [
                BarPanel(
                    f"{p}: area under the eval-return curve",
                    "AUC (mean eval return)",
                    {f"{v:g}": a for v, a in by_v.items()},
                    "box",
                )
                for p, by_v in auc.items()
            ],
            box,
            "Fig. 12: sensitivity summary (every dot a seed)",
        )
        sweeps = {p: sweep_values(ctx.budget, p) for p in PARAMETERS}

        def groups(p: str) -> list[NDArray[np.float64]]:
            return [auc[p][v] for v in sweeps[p]]

        def others(p: str) -> list[NDArray[np.float64]]:
            """The non-default groups of ``p`` (its default runs are plain CMPO, shared)."""
            return [auc[p][v] for v in sweeps[p] if v != defaults[p]]

        # Bootstrapped groups: [default, agent's others..., the other rate's others...].
        n_agent = len(others("agent_lr"))

        def spread_difference(g: Sequence[NDArray[np.float64]]) -> float:
            default, rest = g[0], g[1:]
            return spread([default, *rest[:n_agent]]) - spread([default, *rest[n_agent:]])

        conditions = [
            compare_statistic(
                f"learning is less sensitive to the agent's rate than to the {name}'s",
                spread_difference,
                [auc["agent_lr"][defaults["agent_lr"]], *others("agent_lr"), *others(other)],
                False,
                f"sensitivity(agent_lr) − sensitivity({other}), in AUC units",
            )
            for other, name in (("model_lr", "world model"), ("curiosity_lr", "curiosity"))
        ]
        small = too_small_rate(ctx.budget)
        conditions.append(
            compare(
                f"a too-small model rate ({small:g}) does not converge: lower late return (mean "
                f"of the last quarter's evaluations) than the default ({defaults['model_lr']:g})",
                final["model_lr"][small],
                final["model_lr"][defaults["model_lr"]],
                "lower",
                (f"model_lr={small:g}", "default"),
            )
        )
        rows = []
        for p, by_v in runs.items():
            for v in by_v:
                rows.append(
                    [
                        p,
                        rate_label(p, v, defaults[p]).removeprefix(f"{p}="),
                        f"{len(curves[p][v])}/{len(by_v[v])}",
                        summary_cell(auc[p][v], 1.0, 4),
                        iqm_cell(auc[p][v]),
                        summary_cell(final[p][v], 1.0, 4),
                    ]
                )
        sens_rows = [
            [
                p,
                fmt(spread(groups(p))) if all(g.size for g in groups(p)) else "n/a",
            ]
            for p in PARAMETERS
        ]
        table = (
            markdown_table(
                ["rate", "value", "runs", "AUC (mean eval return)", "AUC IQM", "late eval return"],
                rows,
            )
            + "\n\n"
            + markdown_table(["rate", "sensitivity: max − min of the mean AUC"], sens_rows)
        )
        return [
            ClaimResult(
                "C11",
                "learning is insensitive to the agent's learning rate, sensitive to the model's "
                "and curiosity's; a too-small model rate fails",
                "Fig. 12",
                conditions,
                table,
                [path.name, box.name],
                f"Rates: default × {', '.join(f'{f:g}' for f in FACTORS)} each, and the world "
                f"model's also × {TOO_SMALL:g}; agent_lr sets the actor's, critics' and "
                "temperature's rates together.",
            )
        ]


EXPERIMENT = Sensitivity()
