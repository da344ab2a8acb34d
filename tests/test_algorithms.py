"""cmpo.algorithms: the registry of training algorithms (built-in, registered, entry points)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_engine import TINY

import cmpo.algorithms as algorithms
from cmpo.algorithms import Algorithm, algorithm_names, get_algorithm, register_algorithm
from cmpo.engine.config import RunConfig, preset_config, unread_sections

SRC = Path(__file__).resolve().parents[1] / "src"
CALLS: list[int] = []


def counting_sac(run):
    """A new algorithm for the tests: SAC's loop, counting its runs."""
    from cmpo.algos.sac import train

    CALLS.append(run.config.total_steps)
    train(run)


def test_the_builtin_algorithms_and_what_they_read():
    assert algorithm_names()[:4] == ("sac", "mbpo", "ampo", "cmpo")
    assert unread_sections("sac") == {"mbpo", "model", "model_trainer", "curiosity", "cmpo", "ampo"}
    assert unread_sections("ampo") == {"curiosity", "cmpo"}
    assert unread_sections("cmpo") == {"ampo"}
    assert [get_algorithm(n).model_based for n in ("sac", "mbpo", "ampo", "cmpo")] == [
        False, True, True, True
    ]  # fmt: skip
    with pytest.raises(ValueError, match="unknown algorithm 'ppo': expected one of sac, mbpo"):
        get_algorithm("ppo")


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"name": "My SAC"}, "Algorithm.name='My SAC': expected lower-case letters"),
        ({"loop": "mypkg.train"}, "Algorithm.loop='mypkg.train': expected 'module:function'"),
        ({"reads": {"mbpo", "colour"}}, r"Algorithm.reads=\['colour', 'mbpo'\]: expected sections"),
    ],
)
def test_an_algorithm_is_checked_when_declared(fields, message):
    with pytest.raises(ValueError, match=message):
        Algorithm(**{"name": "mine", "loop": "mypkg:train", **fields})


def test_a_registered_algorithm_trains_records_and_resumes(tmp_path, monkeypatch):
    from cmpo.algos import training_loop
    from cmpo.engine.run import Run

    monkeypatch.setattr(algorithms, "_REGISTERED", {})
    with pytest.raises(ValueError, match="algorithm 'sac' exists already"):
        register_algorithm("sac", "test_algorithms:counting_sac")
    with pytest.raises(ValueError, match=r"RunConfig\.algo='counting': expected one of sac, mbpo"):
        RunConfig(algo="counting")
    algo = register_algorithm("counting", "test_algorithms:counting_sac")
    assert algo.unread == unread_sections("sac") and "counting" in algorithm_names()
    quick = preset_config("quick")
    config = RunConfig(
        algo="counting",
        total_steps=300,
        task=quick.task.__class__(train_duration=2.0, eval_duration=5.5),
        train=quick.train.__class__(eval_every=300, learning_starts=100, progress=False),
    )
    run = Run.start(tmp_path / "run", config)
    CALLS.clear()
    training_loop("counting")(run)
    assert CALLS == [300]
    assert json.loads((tmp_path / "run" / "config.json").read_text())["algo"] == "counting"
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["algo"] == "counting"
    # Its config.json reads back, and a killed run resumes with the registered loop.
    from cmpo.engine.run import read_config

    assert read_config(tmp_path / "run").algo == "counting"
    (tmp_path / "run" / "summary.json").unlink()
    (tmp_path / "run" / "agent.pt").unlink()
    training_loop("counting")(Run.resume(tmp_path / "run"))
    assert CALLS == [300, 300] and (tmp_path / "run" / "summary.json").is_file()
    with pytest.raises(ValueError, match="cannot import 'no_such_module'"):
        register_algorithm("broken", "no_such_module:train").train_function()


def _plugin(site: Path, value: str) -> dict[str, str]:
    """An installed package `myplug` whose entry point `my-sac` is ``value``."""
    (site / "myplug.py").write_text(
        "from cmpo.algorithms import Algorithm\n"
        "ALGORITHM = Algorithm('my-sac', 'myplug:train')\n"
        "def train(run):\n"
        "    from cmpo.algos.sac import train as sac\n"
        "    print('myplug: training', flush=True)\n"
        "    sac(run)\n"
    )
    info = site / "myplug-0.1.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: myplug\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        f"[cmpo.algorithms]\nmy-sac = {value}\nsac = myplug:ALGORITHM\n"
    )
    return {**os.environ, "PYTHONPATH": f"{site}{os.pathsep}{SRC}"}


def test_an_installed_package_adds_an_algorithm_to_cmpo_train(tmp_path):
    # The way to compare an own algorithm with the baselines on the command line and in the
    # experiments (each run is its own `cmpo train` process): an entry point.
    env = _plugin(tmp_path, "myplug:ALGORITHM")
    cli = [sys.executable, "-m", "cmpo.cli", "train"]
    helped = subprocess.run([*cli, "--help"], env=env, capture_output=True, text=True)
    assert "--algo {sac,mbpo,ampo,cmpo,my-sac}" in helped.stdout
    # One named like a built-in is left out, and said so: the built-in one runs.
    assert "entry point 'sac' = 'myplug:ALGORITHM' of group 'cmpo.algorithms' is ignored" in (
        helped.stderr
    )
    out = tmp_path / "run"
    done = subprocess.run(
        [*cli, *TINY, "--algo", "my-sac", "--total-steps", "300", "--cmpo.kappa", "2",
         "--train.no-progress", "--out", str(out)],
        env=env, capture_output=True, text=True,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "myplug: training" in done.stdout and "my-sac on basic: 300 env steps" in done.stdout
    assert "cmpo: note: --cmpo.kappa is not read by --algo my-sac" in done.stderr
    assert json.loads((out / "config.json").read_text())["algo"] == "my-sac"
    # Without the package, its run's config names an algorithm this Python does not know.
    (out / "summary.json").unlink()
    bare = {**os.environ, "PYTHONPATH": str(SRC)}
    lost = subprocess.run([*cli, "--resume", str(out)], env=bare, capture_output=True, text=True)
    assert lost.returncode != 0 and "config.algo='my-sac': expected one of" in lost.stderr
    assert "known only while that package is installed" in lost.stderr
    # A package whose entry point does not load is named, before any run folder.
    env = _plugin(tmp_path, "myplug_gone:ALGORITHM")
    failed = subprocess.run(
        [*cli, *TINY, "--algo", "my-sac", "--out", str(tmp_path / "none")],
        env=env, capture_output=True, text=True,
    )  # fmt: skip
    assert failed.returncode != 0 and not (tmp_path / "none").exists()
    assert "entry point 'my-sac' = 'myplug_gone:ALGORITHM'" in failed.stderr
    assert "cannot be loaded (ModuleNotFoundError" in failed.stderr
