"""The ``ray`` backend: each job a Ray Tune trial (Ray is imported here and only here).

``ray.init(address="local", num_cpus=jobs)`` starts a private local Ray; with ``RAY_ADDRESS``
set, the runner joins that cluster instead. Jobs run in waves of ready jobs (a fine-tuning
run's wave comes after its source's); each wave is one ``Tuner.fit`` with a grid over its
jobs, one CPU per trial, at most ``jobs`` at once. A trial is the same
:func:`~cmpo.experiments.runner.execute_job` as the local backend: a subprocess of the
``cmpo`` command line that writes into the experiment folder by absolute path (Tune changes
each trial's working directory), so the folder on disk stays the single source of truth. A
failed trial raises; Tune retries it ``retries`` times (``FailureConfig.max_failures``), and a
retried training resumes from its checkpoint. A trial that still fails is reported as failed
with the end of its log; it is never dropped. On a cluster, ``--out`` must be a path that every
node sees (a shared file system) and ``cmpo`` must be installed on every node.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cmpo.experiments.runner import (
    Echo,
    Job,
    Outcome,
    RunnerError,
    blocked_by_failure,
    execute_job,
)

__all__ = ["ray_trial", "run_ray"]


def ray_trial(config: dict[str, Any]) -> dict[str, Any]:
    """Tune's function trainable: execute one job, raise if it fails (so Tune retries it)."""
    job = Job.from_dict(config["job"])
    command = config.get("command") or None  # None: this worker's own interpreter
    outcome = execute_job(job, command)
    if not outcome.ok:
        raise RuntimeError(f"{job.key} failed: {outcome.message}")
    return {"job_status": outcome.status, "job_seconds": outcome.seconds, "job_key": job.key}


def _trial_dirname(trial: Any) -> str:
    return f"trial_{trial.trial_id}"


def _init_ray(workers: int, echo: Echo) -> bool:
    """Start or join Ray; True if this call started it (and so should shut it down)."""
    import ray

    if ray.is_initialized():
        return False
    address = os.environ.get("RAY_ADDRESS")
    if address:
        echo(f"ray: joining the cluster at RAY_ADDRESS={address}")
        ray.init(address=address, log_to_driver=False)
    else:
        echo(f"ray: starting a local instance with {workers} CPUs")
        ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False)
    return True


def _run_wave(
    wave: Sequence[Job],
    workers: int,
    retries: int,
    command: Sequence[str] | None,
    storage: Path,
    name: str,
) -> dict[str, Outcome]:
    from ray import tune

    trainable = tune.with_resources(ray_trial, {"cpu": 1})
    tuner = tune.Tuner(
        trainable,
        param_space={
            "job": tune.grid_search([job.to_dict() for job in wave]),
            "command": list(command) if command is not None else None,
        },
        tune_config=tune.TuneConfig(
            max_concurrent_trials=workers,
            reuse_actors=False,
            trial_dirname_creator=_trial_dirname,
        ),
        run_config=tune.RunConfig(
            name=name,
            storage_path=str(storage),
            verbose=0,
            failure_config=tune.FailureConfig(max_failures=retries),
        ),
    )
    grid = tuner.fit()
    outcomes: dict[str, Outcome] = {}
    for index in range(len(grid)):
        result = grid[index]
        key = result.config["job"]["key"] if result.config else None
        if key is None:
            continue
        if result.error is not None:
            outcomes[key] = Outcome(
                key, "failed", attempts=retries + 1, message=str(result.error)[-1500:]
            )
        else:
            metrics = result.metrics or {}
            outcomes[key] = Outcome(
                key,
                metrics.get("job_status", "started"),
                float(metrics.get("job_seconds", 0.0)),
                1,
            )
    for job in wave:  # a trial Tune lost is a failure, not a silence
        outcomes.setdefault(
            job.key, Outcome(job.key, "failed", message="Ray Tune returned no result for it")
        )
    return outcomes


def run_ray(
    jobs: Sequence[Job],
    workers: int,
    retries: int = 1,
    command: Sequence[str] | None = None,
    echo: Echo | None = None,
    storage: Path | None = None,
) -> dict[str, Outcome]:
    """Run ``jobs`` as Ray Tune trials, wave by wave in dependency order.

    Args:
        jobs: Jobs not done yet, in dependency order.
        workers: CPUs of the local Ray instance and the most trials at once.
        retries: Retries of a failed trial (Tune's ``max_failures``).
        command: The ``cmpo`` command line (default: each worker's ``python -m cmpo.cli``).
        echo: Progress messages.
        storage: Absolute folder of Tune's own experiment state (default: a temp folder).
    """
    try:
        import ray
    except ImportError as err:
        raise RunnerError(
            "the ray backend needs Ray Tune: pip install 'cmpo[ray]' "
            f"(or pip install 'ray[tune]'); import failed: {err}"
        ) from None
    say = echo or (lambda _: None)
    storage = Path(storage).resolve() if storage is not None else Path("/tmp/cmpo-ray").resolve()
    storage.mkdir(parents=True, exist_ok=True)
    started = _init_ray(workers, say)
    outcomes: dict[str, Outcome] = {}
    try:
        pending = list(jobs)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        wave_no = 0
        while pending:
            waiting = {job.key for job in pending}
            wave, rest = [], []
            for job in pending:
                blocked = blocked_by_failure(job, outcomes)
                if blocked is not None:
                    outcomes[job.key] = blocked
                    say(f"blocked {job.name}: {blocked.message}")
                elif any(dep in waiting for dep in job.depends):
                    rest.append(job)
                else:
                    wave.append(job)
            if wave:
                wave_no += 1
                say(f"ray: wave {wave_no}, {len(wave)} trial(s)")
                result = _run_wave(wave, workers, retries, command, storage, f"{stamp}-w{wave_no}")
                for key, outcome in result.items():
                    say(
                        f"{outcome.status} {key}"
                        + (f": {outcome.message[-500:]}" if not outcome.ok else "")
                    )
                outcomes.update(result)
            pending = rest
    finally:
        if started:
            ray.shutdown()
    return outcomes
