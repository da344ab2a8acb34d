"""How often a trained policy fails: held-out rmse over many disturbance seeds.

A deterministic policy can track at 2–3 mrad on a few seeds and diverge on others. Each run
folder's final agent (``--best``: its ``best/`` policy; ``--both``: each) and the shipped tuned
PID run the 30 s evaluation of ``cmpo evaluate`` on ``basic`` with 40 held-out seeds by default
(20 000…20 039). One row per policy: the number of seeds on which the arm diverged (SPEC §1's
flag, |q̇| > 50 rad/s) and on which it failed (diverged, or a joint-mean rmse above
``--fail-above``, 20 mrad by default, ~11× the PID: a position error can grow to radians
without the velocity flag), the median, 90th percentile and largest rmse, and the mean over
the seeds that did not fail.

``.venv/bin/python benchmarks/reliability.py runs/s14/cmpo-ent24-ev3-s? [--both] [--out F.md]``
"""

from __future__ import annotations

import time

import numpy as np
from heldout import heldout_parser, label, scores
from sac_variants import emit, natural_key

from cmpo.cli import configure_torch
from cmpo.evaluation.evaluate import build_controller, evaluation_config

SEEDS = tuple(range(20_000, 20_040))


def row(name: str, controller: object, seeds: list[int], fail_above: float, digits: int = 2) -> str:
    """One markdown row for ``controller`` on ``seeds`` (mrad, ``digits`` decimals)."""
    rmse, _, _, diverged = scores(controller, seeds)
    mean = 1e3 * rmse.mean(axis=1)
    failed = diverged | ~(mean <= fail_above)
    rest = f"{mean[~failed].mean():.{digits}f}" if (~failed).any() else "—"
    return (
        f"| {name} | {int(diverged.sum())} | {int(failed.sum())} / {len(seeds)} "
        f"| {np.median(mean):.{digits}f} | {np.percentile(mean, 90):.{digits}f} "
        f"| {mean.max():.1f} | {rest} |"
    )


def main() -> None:
    """Evaluate every policy and print (optionally write) the table."""
    parser = heldout_parser(__doc__)
    parser.set_defaults(seeds=list(SEEDS))
    parser.add_argument("--both", action="store_true", help="the final agent and best/")
    parser.add_argument("--fail-above", type=float, default=20.0, help="failure rmse [mrad]")
    parser.add_argument("--digits", type=int, default=2, help="decimals of the rmse [mrad]")
    args = parser.parse_args()
    configure_torch()
    start = time.perf_counter()
    lines = [
        f"Held-out seeds {args.seeds[0]}…{args.seeds[-1]} ({len(args.seeds)}), `basic`, 30 s; "
        "rmse is the joint mean after 5 s.",
        "",
        f"| policy | diverged | failed (diverged or > {args.fail_above:g} mrad) | median rmse "
        "[mrad] | 90th percentile | largest | mean where not failed |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    config = evaluation_config("basic")
    pid = build_controller("pid", config)
    lines.append(row("tuned PID (shipped gains)", pid, args.seeds, args.fail_above, args.digits))
    sources = ("", "best") if args.both else ("best",) if args.best else ("",)
    for folder in sorted(args.folders, key=natural_key):
        for sub in sources:
            source = folder / sub if sub else folder
            if not (source / "agent.pt").is_file():
                print(f"{source}: no agent, skipped")
                continue
            name = f"{label(folder)} (`{folder.name}`{'/best' if sub else ''})"
            agent = build_controller("agent", config, run=source)
            lines.append(row(name, agent, args.seeds, args.fail_above, args.digits))
            print(lines[-1], flush=True)
    lines += ["", f"{time.perf_counter() - start:.0f} s for {len(lines) - 5} policies."]
    emit("\n".join(lines) + "\n", args.out)


if __name__ == "__main__":
    main()
