"""Table of training variants on the arm: eval-rmse curves of run folders against their options.

Each run folder's options are read from its ``config.json`` and shown as their differences from
the quick preset, so the table cannot mislabel a run. The runs themselves are plain
``cmpo train … --out runs/sweep/NAME`` folders (resumable), e.g.
``cmpo train --algo sac --env basic --seed 0 --preset quick --task.action-hold 10 --out …``.

``.venv/bin/python benchmarks/sac_variants.py runs/sweep/* [--out benchmarks/results/x.md]``
"""

from __future__ import annotations

import argparse
import csv
import json
import re
from pathlib import Path

from cmpo.engine.config import preset_config, to_dict
from cmpo.engine.run import read_config
from cmpo.experiments.runner import config_differences


def run_label(folder: Path) -> tuple[str, str, str]:
    """``(algo, options, seed)`` of a run folder, its options as differences from its preset."""
    config = to_dict(read_config(folder))  # missing (newer) fields get their defaults
    base = to_dict(preset_config(config["preset"]))
    base["algo"] = config["algo"]  # compare the sections this algorithm reads
    options = [
        f"{key}={value}"
        for key, value, _ in config_differences(config, base)
        if key not in ("seed", "algo")
    ]
    return config["algo"], ", ".join(options) or "defaults", str(config["seed"])


#: What ``--group`` accepts: group runs by algorithm, or by algorithm and options.
GROUPS = ("algo", "variant")


def group_name(algo: str, options: str, by: str) -> str:
    """The name a summary groups a run under (``--group``): its algorithm, or with its options.

    >>> group_name("cmpo", "cmpo.eta_init=0.0", "variant")
    'cmpo (cmpo.eta_init=0.0)'
    """
    if by not in GROUPS:
        raise ValueError(f"group by {by!r}: expected one of {', '.join(GROUPS)}")
    return algo if by == "algo" else f"{algo} ({options})"


def eval_rows(folder: Path) -> list[dict[str, str]]:
    """The rows of a run folder's ``eval.csv`` (none without one)."""
    path = folder / "eval.csv"
    if not path.is_file():
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def joint_rmse_mrad(evaluation: dict[str, str]) -> float:
    """An ``eval.csv`` row's rmse, the mean over the two joints, in mrad."""
    return 1e3 * (float(evaluation["rmse_1"]) + float(evaluation["rmse_2"])) / 2


def natural_key(path: Path) -> list[object]:
    """Sort key that orders numbers inside a path by value: ``sac-s2`` before ``sac-s10``.

    Tables list runs in this order, and summaries resample them in seed order, so neither
    depends on how the folders are spelled.

    >>> [p.name for p in sorted([Path("r/sac-s10"), Path("r/sac-s2")], key=natural_key)]
    ['sac-s2', 'sac-s10']
    """
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", str(path))]


def run_folders_parser(doc: str | None) -> argparse.ArgumentParser:
    """A parser of run folders and ``--out`` for a table script (``doc``: its docstring)."""
    parser = argparse.ArgumentParser(description=(doc or "").splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--out", type=Path)
    parser.add_argument(
        "--group",
        choices=GROUPS,
        default="algo",
        help="summaries per algorithm, or per algorithm and options (variant)",
    )
    return parser


def emit(text: str, out: Path | None) -> None:
    """Print a table and, with ``--out``, write it."""
    print(text)
    if out is not None:
        out.write_text(text)


def row(folder: Path) -> tuple[str, str, str, str, str, str] | None:
    """(options, seed, curve, final, wall, folder) of a run folder; None without eval.csv."""
    if not (folder / "eval.csv").is_file():
        return None
    algo, options, seed = run_label(folder)
    label = f"{algo}: {options}"
    curve = [joint_rmse_mrad(r) for r in eval_rows(folder)]
    summary = folder / "summary.json"
    done = summary.is_file()
    wall = f"{json.loads(summary.read_text())['wall_time_s']:.0f} s" if done else "unfinished"
    final = f"{curve[-1]:.1f}" if done else f"({curve[-1]:.1f})"
    curve_text = ", ".join(f"{c:.0f}" for c in curve)
    return label, seed, curve_text, final, wall, f"`{folder.name}`"


def main() -> None:
    """Print (and optionally write) the table."""
    args = run_folders_parser(__doc__).parse_args()
    lines = [
        "| options (differences from the preset) | seed | eval rmse at each evaluation [mrad] "
        "| final [mrad] | wall | folder |",
        "|---|---:|---|---:|---:|---|",
    ]
    rows = [r for r in (row(f) for f in args.folders if f.is_dir()) if r is not None]
    for r in sorted(rows, key=lambda r: (r[0], int(r[1]), r[5])):
        lines.append("| " + " | ".join(r) + " |")
    emit("\n".join(lines) + "\n", args.out)


if __name__ == "__main__":
    main()
