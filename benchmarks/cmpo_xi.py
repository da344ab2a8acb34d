"""CMPO's real-data share ξ (Eq. 26, Fig. 7C) under different κ: trajectories, trend and a table.

Reads CMPO run folders (it trains nothing): groups given as ``LABEL=GLOB``, e.g.
``.venv/bin/python benchmarks/cmpo_xi.py "κ = 1=runs/q-basic/cmpo-s*"
"κ = 100=runs/kappa/cmpo-k100-s*"``. For every run: ξ at each retrain (``curiosity.csv``), the
trend of C5 (mean ξ over the last third of the retrains minus the first third) and the final
eval RMSE. Runs that log Eq. 26's distance (``novelty_distance``, since 2026-12-13) also give
the ξ that other κ would have produced from the same distances (open loop: ξ feeds back into
the training, so a run with that κ would see other distances). Writes
``benchmarks/results/cmpo_xi.{md,png}``.
"""

from __future__ import annotations

import argparse
import glob
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
from algos_basic import eval_curve, read

from cmpo.curiosity.equations import novelty_ratio
from cmpo.engine.run import read_config

KAPPAS = (1.0, 100.0, 1000.0, 3000.0, 10000.0)


def thirds_trend(values: np.ndarray) -> float:
    """Mean of the last third minus mean of the first third (C5's "trends upward" > 0)."""
    k = max(1, len(values) // 3)
    return float(values[-k:].mean() - values[:k].mean())


def xi_of(distance: np.ndarray, kappa: float, lo: float, hi: float) -> np.ndarray:
    """Eq. 26 of each logged distance, through the library's own ``novelty_ratio``.

    A distance ``d`` is the ratio's input pair ``(|r^o| = |d|, 0)``: the same ``d²``.
    """
    zero = torch.zeros(1)
    return np.array(
        [novelty_ratio(torch.tensor([d]), zero, kappa, lo, hi) for d in distance.tolist()]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("groups", nargs="+", help="LABEL=GLOB of CMPO run folders")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/cmpo_xi"))
    args = parser.parse_args()

    lines = [
        "# CMPO's real-data share ξ (Eq. 26) against κ",
        "",
        "Command: `.venv/bin/python benchmarks/cmpo_xi.py "
        + " ".join(f'"{g}"' for g in args.groups)
        + "`",
        "",
        "| group | run | κ | retrains | ξ first / min / max / last | ξ trend (last third − "
        "first third) | retrains at ξ_min / at ξ_max | final eval RMSE [mrad] |",
        "|---|---|---:|---:|---|---:|---|---:|",
    ]
    counterfactual: list[str] = []
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
    for g, group in enumerate(args.groups):
        label, sep, pattern = group.rpartition("=")
        if not sep:
            raise SystemExit(f"group {group!r}: expected LABEL=GLOB")
        folders = sorted(Path(p) for p in glob.glob(pattern))
        if not folders:
            raise SystemExit(f"group {label!r}: no folder matches {pattern!r}")
        for i, folder in enumerate(folders):
            rows = read(folder / "curiosity.csv")
            if not rows:
                continue
            c = read_config(folder).cmpo
            steps = np.array([int(r["env_steps"]) for r in rows])
            xi = np.array([float(r["xi"]) for r in rows])
            _, rmse, _ = eval_curve(folder)
            final = f"{1000 * rmse[-1]:.1f}" if len(rmse) else "—"
            at_min = int(np.isclose(xi, c.xi_min).sum())
            at_max = int(np.isclose(xi, c.xi_max).sum())
            lines.append(
                f"| {label} | `{folder}` | {c.kappa:g} | {len(xi)} | {xi[0]:.2f} / {xi.min():.2f}"
                f" / {xi.max():.2f} / {xi[-1]:.2f} | {thirds_trend(xi):+.3f} | {at_min} / "
                f"{at_max} | {final} |"
            )
            axes[0].plot(steps, xi, color=f"C{g}", alpha=0.8, label=label if i == 0 else None)
            if "novelty_distance" in rows[0]:
                d = np.array([float(r["novelty_distance"] or math.nan) for r in rows])
                axes[1].plot(steps, np.abs(d), color=f"C{g}", alpha=0.8, label=f"{folder.name}")
                cells = []
                for k, kappa in enumerate(KAPPAS):
                    x = xi_of(d, kappa, c.xi_min, c.xi_max)
                    if c.kappa == 1.0:  # from runs with SPEC's κ, whose ξ the distance did not move
                        axes[2].plot(steps, x, color=f"C{k}", label=f"κ = {kappa:g}, {folder.name}")
                    cells.append(f"{x[0]:.2f} → {x[-1]:.2f} ({thirds_trend(x):+.2f})")
                counterfactual.append(
                    f"| `{folder}` | {np.abs(d).min():.3f} … {np.abs(d).max():.3f} | "
                    + " | ".join(cells)
                    + " |"
                )
    if counterfactual:
        lines += [
            "",
            "ξ that other κ would give from the same logged distances (first → last retrain, "
            "trend in brackets; open loop):",
            "",
            "| run | abs(distance) range | " + " | ".join(f"κ = {k:g}" for k in KAPPAS) + " |",
            "|---|---|" + "---|" * len(KAPPAS),
            *counterfactual,
        ]
    axes[0].set(xlabel="env steps", ylabel="ξ (real share of each agent batch)", ylim=(0, 0.55))
    axes[0].set_title("ξ at each world-model retrain")
    axes[0].legend()
    axes[1].set(xlabel="env steps", ylabel="|mean_env |r^o| − mean_model r^o|")
    axes[1].set_title("Eq. 26's distance (runs that log it)")
    axes[2].set(xlabel="env steps", ylabel="ξ", ylim=(0, 0.55))
    axes[2].set_title("ξ other κ would give (κ = 1 run's distances, open loop)")
    if counterfactual:
        axes[1].legend(fontsize=7)
        axes[2].legend(fontsize=7)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out.with_suffix(".png"), dpi=110)
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
