"""What keeping the best evaluation's policy (``train.keep_best``) picks, from ``eval.csv`` alone.

For each run folder: the last periodic evaluation (what the final agent scores on the
evaluation seed), the evaluation with the highest return that did not diverge (what ``best/``
keeps: the first one on a tie), and the lowest rmse of any evaluation (what selecting on the
target metric itself would give). rmse is the mean of the two joints' eval rmse, in mrad; it is
measured on the periodic evaluation's own seed, so it is not a held-out figure (``heldout.py
--best`` is).

``.venv/bin/python benchmarks/best_eval.py runs/int/*-s? [--out F.md]``
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sac_variants import emit, eval_rows, joint_rmse_mrad, natural_key, run_folders_parser

Picks = tuple[int, float, float, int | None, float, float, float]


def picks(folder: Path) -> Picks | None:
    """``(last step, last rmse, last return, best step, best rmse, best return, min rmse)``.

    The best step is None (and its rmse and return NaN) while every evaluation diverged.
    """
    rows = eval_rows(folder)
    if not rows:
        return None
    step = np.array([int(r["env_steps"]) for r in rows])
    ret = np.array([float(r["return"]) for r in rows])
    rmse = np.array([joint_rmse_mrad(r) for r in rows])
    diverged = np.array([float(r.get("diverged") or 0) > 0 for r in rows])
    candidates = np.where(~diverged & np.isfinite(ret), ret, -np.inf)
    last = (int(step[-1]), float(rmse[-1]), float(ret[-1]))
    if not np.isfinite(candidates).any():
        return (*last, None, float("nan"), float("nan"), float(rmse.min()))
    b = int(np.argmax(candidates))  # the first maximum, as keep_if_best keeps on a tie
    return (*last, int(step[b]), float(rmse[b]), float(ret[b]), float(rmse.min()))


def main() -> None:
    """Print (and optionally write) one row per run."""
    args = run_folders_parser(__doc__).parse_args()
    lines = [
        "Eval-seed rmse [mrad] (joint mean) of the last evaluation, of the best-return "
        "evaluation that did not diverge (what `best/` keeps) and the lowest of any evaluation.",
        "",
        "| run | last: step, rmse, return | best return: step, rmse, return | lowest rmse |",
        "|---|---|---|---:|",
    ]
    for folder in sorted(args.folders, key=natural_key):
        found = picks(folder)
        if found is None:
            continue
        ls, lr, lret, bs, br, bret, low = found
        best = "— (every evaluation diverged)" if bs is None else f"{bs}, {br:.2f}, {bret:.1f}"
        lines.append(f"| `{folder.name}` | {ls}, {lr:.2f}, {lret:.1f} | {best} | {low:.2f} |")
    emit("\n".join(lines) + "\n", args.out)


if __name__ == "__main__":
    main()
