"""The summary tables of benchmarks/steps_to_pid.py and benchmarks/heldout.py on known inputs."""

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

heldout = importlib.import_module("heldout")
steps_to_pid = importlib.import_module("steps_to_pid")


def _row(lines: list[str], start: str) -> list[str]:
    (line,) = [x for x in lines if x.startswith(start)]
    return [cell.strip() for cell in line.strip("|").split("|")]


def test_margin_summary_counts_never_as_later_and_pairs_by_seed():
    reached = {
        ("cmpo", "0"): [5000],
        ("cmpo", "1"): [None],
        ("sac", "0"): [12500],
        ("sac", "1"): [None],
        ("sac", "2"): [2500],
        ("mbpo", "0"): [5000],
    }
    lines = steps_to_pid.margin_summary(reached, 2.0)
    assert _row(lines, "| cmpo |") == ["cmpo", "2", "1", "5 000", "0, 1"]
    assert _row(lines, "| sac |") == ["sac", "3", "2", "7 500", "0, 1, 2"]
    # seed 0: 5 000 before 12 500; seed 1: both never (same); seed 2 is SAC's alone
    assert _row(lines, "| cmpo against sac") == ["cmpo against sac", "2", "1", "1", "0"]
    assert _row(lines, "| cmpo against mbpo") == ["cmpo against mbpo", "1", "0", "1", "0"]
    assert _row(lines, "| mbpo against sac") == ["mbpo against sac", "1", "1", "0", "0"]
    assert steps_to_pid._later(None, 20000) and not steps_to_pid._later(None, None)


def test_margin_summary_leaves_pairs_out_with_two_runs_on_a_seed():
    lines = steps_to_pid.margin_summary({("sac", "0"): [2500, None], ("cmpo", "0"): [5000]}, 2.0)
    assert _row(lines, "| sac |")[:3] == ["sac", "2", "1"]
    assert lines[-1].startswith("Pairwise counts left out")


def test_heldout_summary_means_counts_and_paired_difference():
    runs = [
        ("cmpo", "0", np.array([-0.02, -0.04])),
        ("cmpo", "1", np.array([0.01, -0.01])),
        ("sac", "0", np.array([0.0, 0.02])),
        ("sac", "1", np.array([-0.01, -0.01])),
    ]
    lines = heldout.summary_lines(runs, pid_rmse=2.0)
    cmpo = _row(lines, "| cmpo |")
    # run means -0.03 and 0.0: mean -0.015 mrad, -0.75 % of 2 mrad; 1 below on average
    # (0.0 is not below) and 1 below on both held-out seeds
    assert cmpo[:4] == ["cmpo", "2", "0, 1", "-0.0150"]
    assert cmpo[5].startswith("-0.75 %") and cmpo[6:] == ["1 / 2", "1 / 2"]
    low, high = (float(x) for x in cmpo[4].strip("[]").split(","))
    assert low == pytest.approx(-0.03) and high == pytest.approx(0.0)  # all-seed-0, all-seed-1
    sac = _row(lines, "| sac |")
    assert sac[3] == "+0.0000" and sac[6:] == ["1 / 2", "1 / 2"]
    # paired by seed: -0.03 - 0.01 and 0.0 - (-0.01): mean -0.015, CMPO lower on seed 0 only
    pair = _row(lines, "| cmpo minus sac")
    assert pair[:3] == ["cmpo minus sac", "2", "-0.0150"] and pair[4] == "1 / 2"


def test_group_name_is_the_algorithm_or_the_algorithm_with_its_options():
    sac_variants = importlib.import_module("sac_variants")
    assert sac_variants.group_name("cmpo", "cmpo.real_only_until=5000", "algo") == "cmpo"
    assert (
        sac_variants.group_name("cmpo", "cmpo.real_only_until=5000", "variant")
        == "cmpo (cmpo.real_only_until=5000)"
    )
    with pytest.raises(ValueError, match="'options'"):
        sac_variants.group_name("cmpo", "defaults", "options")
    parser = sac_variants.run_folders_parser("doc")
    assert parser.parse_args(["r"]).group == "algo"
    with pytest.raises(SystemExit):
        parser.parse_args(["r", "--group", "seed"])


def test_heldout_summary_does_not_depend_on_the_order_of_the_runs():
    rng = np.random.default_rng(3)
    runs = [("cmpo", str(seed), rng.normal(size=2)) for seed in range(12)]
    runs += [("sac", str(seed), rng.normal(size=2)) for seed in range(12)]
    lines = heldout.summary_lines(runs, pid_rmse=2.0)
    # folder names "s10" and "s11" sort before "s2" as text: the runs' order of such a glob
    by_text = sorted(runs, key=lambda run: (run[0], run[1]))
    assert [seed for _, seed, _ in by_text[:4]] == ["0", "1", "10", "11"]
    assert heldout.summary_lines(by_text, pid_rmse=2.0) == lines
    assert heldout.summary_lines(runs[::-1], pid_rmse=2.0) == lines


def test_natural_key_orders_run_folders_by_their_numbers():
    sac_variants = importlib.import_module("sac_variants")
    folders = [Path("runs/b/sac-s10"), Path("runs/a/sac-s2"), Path("runs/a/sac-s10")]
    assert sorted(folders, key=sac_variants.natural_key) == [
        Path("runs/a/sac-s2"),
        Path("runs/a/sac-s10"),
        Path("runs/b/sac-s10"),
    ]
