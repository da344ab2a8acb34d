"""Slow learning checks (``pytest -m slow``): outside the default suite, minutes each."""

import json

import pytest

from cmpo.cli import main


@pytest.mark.slow
@pytest.mark.timeout(1800)  # MBPO takes ~10 min on one shared core
@pytest.mark.parametrize("algo", ["sac", "mbpo"])
def test_learns_pendulum(tmp_path, algo):
    """SAC and MBPO swing Pendulum-v1 up within 6k steps (BENCHMARKS.md: −97 and −191)."""
    main(
        [
            "train",
            "--algo",
            algo,
            "--env",
            "Pendulum-v1",
            "--seed",
            "0",
            "--total-steps",
            "6000",
            "--train.learning-starts",
            "500",
            "--train.eval-every",
            "2000",
            "--sac.lr-actor",
            "1e-3",
            "--sac.lr-critic",
            "1e-3",
            "--sac.lr-alpha",
            "1e-3",
            "--mbpo.rollout-schedule",
            "1000",
            "4000",
            "1",
            "5",
            "--train.no-progress",
            "--out",
            str(tmp_path / algo),
        ]
    )
    final = json.loads((tmp_path / algo / "summary.json").read_text())["final_eval"]["return"]
    assert final > -400, final
