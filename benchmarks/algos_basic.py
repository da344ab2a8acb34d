"""SAC, MBPO, AMPO and CMPO on `basic` (quick preset, same seeds): curves, η/ξ and a table.

Reads finished or partial run folders (it trains nothing; `benchmarks/train_or_resume.sh` does):
``{root}/{algo}-s{seed}`` for the model-based algorithms and the SAC runs of
``benchmarks/sac_arm.py``. Writes ``benchmarks/results/algos_basic.{md,png}`` and
``benchmarks/results/cmpo_eta_xi.png``. Example:
``.venv/bin/python benchmarks/algos_basic.py --root runs/q-basic
--sac runs/bench-sac-arm/sac-absorbing``
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import steps_to_pid

from cmpo.engine.run import read_config, worst_eval_return
from cmpo.experiments.figures import ALGO_COLOURS
from cmpo.experiments.stats import area_under_curve, score_diverged, summarize

COLORS = ALGO_COLOURS  # the experiments' colours: one per algorithm everywhere


def read(path: Path) -> list[dict[str, str]]:
    """Rows of a CSV (empty if it does not exist)."""
    if not path.exists():
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def eval_curve(folder: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Env steps, joint-mean eval RMSE and eval return of a run.

    A diverged evaluation's return is scored as the worst the evaluation allows, as the
    experiments do (docs/spec-notes.md §60).
    """
    rows = read(folder / "eval.csv")
    steps = np.array([int(r["env_steps"]) for r in rows])
    rmse = np.array([(float(r["rmse_1"]) + float(r["rmse_2"])) / 2 for r in rows])
    ret = np.array([float(r["return"]) for r in rows])
    diverged = np.array([float(r.get("diverged", 0.0)) for r in rows])
    ret = score_diverged(ret, diverged, worst_eval_return(read_config(folder)))
    return steps, rmse, ret


def first_reach(steps: np.ndarray, rmse: np.ndarray, level: float) -> int | None:
    """First env step whose eval RMSE is at most ``level`` (None if never)."""
    hits = np.nonzero(rmse <= level)[0]
    return int(steps[hits[0]]) if len(hits) else None


def pid_rmse(folders: list[Path]) -> float:
    """Joint-mean RMSE [rad] of the tuned PID on the runs' own periodic evaluation.

    Raises:
        SystemExit: If the runs do not share one evaluation task and seed.
    """
    if not folders:
        raise SystemExit("no run folder found: nothing to compare with the PID")
    levels = {round(steps_to_pid.pid_rmse(f), 9) for f in folders}
    if len(levels) != 1:
        raise SystemExit(f"the runs evaluate on different tasks (PID levels {sorted(levels)} mrad)")
    return levels.pop() / 1e3


def main() -> None:
    """Aggregate the runs into the table and figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path("runs/q-basic"))
    parser.add_argument("--sac", type=Path, default=Path("runs/bench-sac-arm/sac-absorbing"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--results", type=Path, default=Path("benchmarks/results"))
    parser.add_argument(
        "--run", action="append", default=[], metavar="ALGO=TEMPLATE",
        help="run folders of one algorithm, '{seed}' standing for the seed (e.g. "
        "cmpo=runs/int/cmpo-xi95-s{seed}); given, these replace --root and --sac",
    )  # fmt: skip
    parser.add_argument(
        "--name", default="algos_basic",
        help="stem of the table and the curves' figure (and of the η/ξ figure's suffix)",
    )  # fmt: skip
    parser.add_argument("--title", default="basic, quick preset: one line per seed")
    args = parser.parse_args()

    templates = {
        "sac": str(args.sac / "seed{seed}"),
        "mbpo": str(args.root / "mbpo-s{seed}"),
        "ampo": str(args.root / "ampo-s{seed}"),
        "cmpo": str(args.root / "cmpo-s{seed}"),
    }
    if args.run:
        templates = dict(item.split("=", 1) for item in args.run)
        unknown = sorted(set(templates) - set(COLORS))
        if unknown or any("{seed}" not in t for t in templates.values()):
            parser.error(f"--run {args.run}: expected ALGO=TEMPLATE, ALGO one of "
                         f"{', '.join(COLORS)}, TEMPLATE containing {{seed}}")  # fmt: skip
    folders: dict[str, dict[int, Path]] = {
        algo: {s: Path(t.format(seed=s)) for s in args.seeds} for algo, t in templates.items()
    }
    folders.setdefault("sac", {})
    folders.setdefault("cmpo", {})
    folders.setdefault("ampo", {})
    suffix = "" if args.name == "algos_basic" else f"_{args.name}"
    pid = pid_rmse([f for runs in folders.values() for f in runs.values() if f.is_dir()])
    sac_curves = [eval_curve(f)[1] for f in folders["sac"].values() if (f / "eval.csv").exists()]
    # SAC degrades on this task, so its best level is the meaningful bar besides its final one
    if not sac_curves:
        raise SystemExit("no SAC run with an eval.csv among the folders: SAC's level is the bar")
    sac_level = float(np.exp(np.mean(np.log([c[-1] for c in sac_curves]))))
    sac_best = float(np.exp(np.mean(np.log([c.min() for c in sac_curves]))))

    fig, (ax_rmse, ax_ret) = plt.subplots(1, 2, figsize=(12, 4.2))
    lines = [
        "| algo | seed | env steps | final eval RMSE [mrad] | best [mrad] (step) | "
        f"steps to SAC's final level ({1e3 * sac_level:.0f} mrad) | steps to SAC's best level "
        f"({1e3 * sac_best:.0f} mrad) | steps to PID ({1e3 * pid:.2f} mrad) | final eval return "
        "| wall-clock [s] | finished |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for algo, runs in folders.items():
        for seed, folder in runs.items():
            if not (folder / "eval.csv").exists():
                lines.append(f"| {algo} | {seed} | — | not run | | | | | | | no |")
                continue
            steps, rmse, ret = eval_curve(folder)
            summary_path = folder / "summary.json"
            summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
            wall = summary.get("wall_time_s")
            best = int(np.argmin(rmse))
            reach = first_reach(steps, rmse, sac_level)
            reach_best = first_reach(steps, rmse, sac_best)
            reach_pid = first_reach(steps, rmse, pid)
            lines.append(
                f"| {algo} | {seed} | {steps[-1]} | {1e3 * rmse[-1]:.1f} | "
                f"{1e3 * rmse[best]:.1f} ({steps[best]}) | {reach if reach else 'never'} | "
                f"{reach_best if reach_best else 'never'} | "
                f"{reach_pid if reach_pid else 'never'} | {ret[-1]:.0f} | "
                f"{f'{wall:.0f}' if wall else '—'} | {'yes' if summary else 'no'} |"
            )
            label = f"{algo}" if seed == args.seeds[0] else None
            ax_rmse.plot(steps, rmse, color=COLORS[algo], lw=1, alpha=0.7, label=label)
            ax_ret.plot(steps, ret, color=COLORS[algo], lw=1, alpha=0.7, label=label)
    for ax in (ax_rmse, ax_ret):
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    ax_rmse.axhline(pid, color=COLORS["pid"], ls="--", label=f"tuned PID ({1e3 * pid:.2f} mrad)")
    ax_rmse.set_yscale("log")
    ax_rmse.set_ylabel("eval RMSE after 5 s, mean of joints [rad]")
    ax_ret.set_ylabel("eval return (30 s, Eq. 27)")
    ax_rmse.legend(fontsize=8)
    ax_ret.legend(fontsize=8)
    fig.suptitle(args.title, fontsize=10)
    fig.tight_layout()
    args.results.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.results / f"{args.name}.png", dpi=110)

    fig, (ax_eta, ax_xi, ax_fwd, ax_ri) = plt.subplots(1, 4, figsize=(16, 3.8))
    for seed, folder in folders["cmpo"].items():
        rows = read(folder / "curiosity.csv")
        if not rows:
            continue
        steps = np.array([int(r["env_steps"]) for r in rows])
        color = f"C{seed}"
        ax_eta.plot(steps, [float(r["eta"]) for r in rows], color=color, label=f"seed {seed}")
        ax_xi.plot(steps, [float(r["xi"]) for r in rows], color=color, label=f"seed {seed}")
        ax_fwd.plot(steps, [float(r["forward_loss"]) for r in rows], color=color, label="forward")
        ax_fwd.plot(
            steps, [float(r["inverse_loss"]) for r in rows], color=color, ls=":", label="inverse"
        )
        ax_ri.plot(steps, [float(r["intrinsic"]) for r in rows], color=color, label="adaptive η")
        ax_ri.plot(
            steps, [float(r["intrinsic_fixed"]) for r in rows], color=color, ls="--",
            label="fixed η = η₀",
        )  # fmt: skip
    ax_eta.set_title("η (Eq. 24)")
    ax_xi.set_title("ξ, real share of agent batches (Eq. 26)")
    ax_fwd.set_title("curiosity losses (Eqs. 16, 17)")
    ax_ri.set_title("mean intrinsic reward η·r^o (Fig. 7D)")
    for ax in (ax_eta, ax_xi, ax_fwd, ax_ri):
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    ax_fwd.set_yscale("log")
    fig.tight_layout()
    fig.savefig(args.results / f"cmpo_eta_xi{suffix}.png", dpi=110)

    lines += [
        "",
        "Over seeds (finished runs only): mean [95 % bootstrap CI], IQM in brackets after.",
        "",
        "| algo | seeds | final eval RMSE [mrad] | final eval return | area under the return "
        "curve (mean height) | wall-clock [min] |",
        "|---|---|---|---|---|---|",
    ]
    for algo, runs in folders.items():
        done = [f for f in runs.values() if (f / "summary.json").exists()]
        if not done:
            continue
        rmse, ret, auc, wall = [], [], [], []
        for folder in done:
            steps, r, g = eval_curve(folder)
            rmse.append(1e3 * r[-1])
            ret.append(g[-1])
            auc.append(area_under_curve(steps, g))
            wall.append(json.loads((folder / "summary.json").read_text())["wall_time_s"] / 60)
        cells = []
        for values, digits in ((rmse, 2 if max(rmse) < 20 else 0), (ret, 0), (auc, 0), (wall, 1)):
            x = summarize(values)
            cells.append(
                f"{x.mean:.{digits}f} [{x.ci_low:.{digits}f}, {x.ci_high:.{digits}f}] "
                f"({x.iqm:.{digits}f})"
            )
        lines.append(f"| {algo} | {len(done)} | " + " | ".join(cells) + " |")
    ampo_runs = any(read(f / "adapt.csv") for f in folders["ampo"].values())
    lines += (
        []
        if not ampo_runs
        else [
            "",
            "AMPO's adaptation phases (adapt.csv): critic estimates of W1 between real and model "
            "features, hold-out MSE of the elites around each phase, time spent adapting.",
            "",
            "| seed | phases | mean distance before | mean distance after | phases with after < "
            "before | mean hold-out MSE change | adaptation time [s] (share of the run) |",
            "|---|---|---|---|---|---|---|",
        ]
    )
    for seed, folder in folders["ampo"].items():
        rows = read(folder / "adapt.csv")
        if not rows:
            continue
        before = np.array([float(r["distance_before"]) for r in rows])
        after = np.array([float(r["distance_after"]) for r in rows])
        mse_b = np.array([float(r["holdout_mse_before"]) for r in rows])
        mse_a = np.array([float(r["holdout_mse_after"]) for r in rows])
        spent = sum(float(r["adapt_time_s"]) for r in rows)
        summary_path = folder / "summary.json"
        wall = json.loads(summary_path.read_text())["wall_time_s"] if summary_path.exists() else 0
        share = f" ({100 * spent / wall:.1f} %)" if wall else ""
        lines.append(
            f"| {seed} | {len(rows)} | {before.mean():.4f} | {after.mean():.4f} | "
            f"{int((after < before).sum())}/{len(rows)} | "
            f"{100 * np.mean((mse_a - mse_b) / mse_b):+.2f} % | {spent:.0f}{share} |"
        )
    fig, (ax_w, ax_m) = plt.subplots(1, 2, figsize=(11, 3.8))
    for seed, folder in folders["ampo"].items():
        rows = read(folder / "adapt.csv")
        if not rows:
            continue
        steps = np.array([int(r["env_steps"]) for r in rows])
        color = f"C{seed}"
        for key, ls, label in (("before", "-", "before"), ("after", "--", "after")):
            ax_w.plot(
                steps, [float(r[f"distance_{key}"]) for r in rows], color=color, ls=ls,
                label=f"seed {seed} {label}",
            )  # fmt: skip
            ax_m.plot(
                steps, [float(r[f"holdout_mse_{key}"]) for r in rows], color=color, ls=ls,
                label=f"seed {seed} {label}",
            )  # fmt: skip
    ax_w.set_title("AMPO: critic estimate of W1(real, model features) per phase")
    ax_m.set_title("elites' hold-out MSE before / after each phase")
    ax_m.set_yscale("log")
    for ax in (ax_w, ax_m):
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    if ampo_runs:
        fig.savefig(args.results / f"ampo_adapt{suffix}.png", dpi=110)

    text = "\n".join(lines)
    (args.results / f"{args.name}.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
