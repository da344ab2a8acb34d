"""Running a plan: what is missing is started, what is partial resumed, what is done skipped.

Every run and evaluation is a :class:`Job`, executed as a subprocess of the ``cmpo`` command
line (``python -m cmpo.cli train …`` / ``evaluate …``), so a job's state lives entirely in
its folder:

- a training folder with ``summary.json`` is **done**; one with ``config.json`` but no
  ``summary.json`` is **partial** and continues with ``cmpo train --resume``; anything else is
  **missing** and starts afresh;
- an evaluation writes into ``NAME.partial/`` and is renamed to ``NAME/`` when it succeeds, so
  an evaluation folder is either complete or absent.

A lock file per job (held by the runner and inherited by its subprocess) keeps two runners,
or a runner and the orphan of a killed one, from writing the same folder. A failed job is
retried ``retries`` times (a retried training resumes from its checkpoint); one that still
fails is reported, and the jobs that depend on it are reported as blocked, never dropped.
The ``local`` backend runs up to ``jobs`` subprocesses at once (:func:`run_local`); the
``ray`` backend (:mod:`cmpo.experiments.ray_backend`) runs the same jobs as Ray Tune trials.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import functools
import hashlib
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from cmpo.engine.config import dict_differences, to_dict, unread_sections
from cmpo.experiments.results import read_json
from cmpo.experiments.spec import (
    Layout,
    Plan,
    check_plant_overrides,
    override_args,
    plant_args,
)
from cmpo.io import atomic_write_json

__all__ = [
    "BACKENDS",
    "Job",
    "Outcome",
    "RunnerError",
    "agent_digest",
    "blocked_by_failure",
    "build_jobs",
    "check_existing",
    "check_startable",
    "default_command",
    "evaluation_done",
    "execute_job",
    "job_state",
    "plan_states",
    "run_jobs",
    "run_local",
]

BACKENDS = ("local", "ray")
JobState = Literal["done", "partial", "missing"]
Status = Literal["skipped", "started", "resumed", "failed", "blocked"]
#: How the progress line reads a finished job's status.
FINISHED = {"started": "done (new)", "resumed": "done (resumed)"}
Echo = Callable[[str], None]


class RunnerError(ValueError):
    """A plan cannot be run as declared (e.g. a folder holds a different run)."""


def default_command() -> tuple[str, ...]:
    """The ``cmpo`` command line of this interpreter: ``python -m cmpo.cli``."""
    return (sys.executable, "-m", "cmpo.cli")


@dataclass(frozen=True)
class Job:
    """One subprocess of the ``cmpo`` command line and the folder it fills."""

    key: str
    """Unique key, ``train:NAME`` or ``evaluate:NAME``."""
    kind: Literal["train", "evaluate"]
    """Which ``cmpo`` subcommand runs it."""
    folder: str
    """Absolute path of the run or evaluation folder."""
    args: tuple[str, ...]
    """Options of the subcommand that starts it, without ``--out``."""
    log: str
    """Absolute path of the log file that every attempt appends to."""
    depends: tuple[str, ...] = ()
    """Keys of the jobs that must have finished before this one starts."""

    @property
    def name(self) -> str:
        """The folder's name."""
        return Path(self.folder).name

    def to_dict(self) -> dict[str, Any]:
        """Plain data (for a Ray trial's config)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Job:
        """Inverse of :meth:`to_dict`."""
        return cls(
            key=data["key"],
            kind=data["kind"],
            folder=data["folder"],
            args=tuple(data["args"]),
            log=data["log"],
            depends=tuple(data["depends"]),
        )


@dataclass(frozen=True)
class Outcome:
    """What happened to a job in one invocation of the runner."""

    key: str
    """The job's key."""
    status: Status
    """skipped (already done), started, resumed, failed, or blocked (a dependency failed)."""
    seconds: float = 0.0
    """Wall-clock seconds of its subprocesses in this invocation."""
    attempts: int = 0
    """Subprocesses started (1 + retries used)."""
    message: str = ""
    """Why it failed or was blocked (the end of its log)."""

    @property
    def ok(self) -> bool:
        """Whether the job's folder is complete."""
        return self.status in ("skipped", "started", "resumed")


# ----------------------------------------------------------------------------- planning
def build_jobs(plan: Plan, layout: Layout) -> list[Job]:
    """The jobs of ``plan`` under ``layout``, in dependency order (runs, then evaluations)."""
    variants = [spec.env for spec in plan.runs] + [ev.env for ev in plan.evals]
    check_plant_overrides(layout.budget.overrides, variants)
    jobs: list[Job] = []
    for spec in plan.runs:
        folder = layout.run_folder(spec)
        args = ["--preset", layout.budget.preset, "--algo", spec.algo, "--env", spec.env]
        args += ["--seed", str(spec.seed)]
        args += override_args(layout.budget.overrides) + override_args(spec.overrides)
        depends: tuple[str, ...] = ()
        if spec.init_from is not None:
            args += ["--init-from", str(layout.run_folder(spec.init_from))]
            depends = (f"train:{spec.init_from.name}",)
        jobs.append(
            Job(
                key=f"train:{spec.name}",
                kind="train",
                folder=str(folder),
                args=tuple(args),
                log=str(layout.log_file("train", spec.name)),
                depends=depends,
            )
        )
    for ev in plan.evals:
        args = ev.args() + plant_args(layout.budget.overrides)
        depends = ()
        if ev.run is not None:
            args += ["--run", str(layout.run_folder(ev.run))]
            depends = (f"train:{ev.run.name}",)
        jobs.append(
            Job(
                key=f"evaluate:{ev.name}",
                kind="evaluate",
                folder=str(layout.eval_folder(ev)),
                args=tuple(args),
                log=str(layout.log_file("evaluate", ev.name)),
                depends=depends,
            )
        )
    return jobs


#: Written into an agent's evaluation folder: the run and the hash of the ``agent.pt`` it read.
SOURCE_FILE = "source.json"


def _source_run(job: Job) -> Path | None:
    """The run folder an evaluation job reads its agent from (``--run``), if any."""
    args = list(job.args)
    return Path(args[args.index("--run") + 1]) if "--run" in args else None


def agent_digest(run: Path) -> str | None:
    """SHA-256 of a finished run's ``agent.pt``, or None if the run has not finished."""
    path = run / "agent.pt"
    if not (run / "summary.json").is_file() or not path.is_file():
        return None
    stat = path.stat()
    return _file_digest(str(path), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=4096)
def _file_digest(path: str, mtime_ns: int, size: int) -> str:
    # Keyed on the file's modification time and size too: a rewritten agent.pt is read again.
    # (A report asks for the same agent's digest once per metric it reads.)
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def evaluation_done(folder: Path, run: Path | None) -> bool:
    """Whether an evaluation folder holds a finished, current ``cmpo evaluate``.

    Its ``metrics.json`` and ``trajectory.csv`` are written; for an agent's evaluation
    (``run``, the run folder it read), that run is finished and its ``agent.pt`` is the one
    evaluated (:data:`SOURCE_FILE`; an evaluation written before that file existed counts
    while its run is finished). An evaluation of a run deleted to be trained again, or
    trained since, is not done: the runner evaluates it again and the reports leave it out.
    """
    if not ((folder / "metrics.json").is_file() and (folder / "trajectory.csv").is_file()):
        return False
    if run is None:
        return True
    digest = agent_digest(run)
    if digest is None:
        return False
    recorded = read_json(folder / SOURCE_FILE)
    return recorded is None or recorded.get("agent_sha256") == digest


def job_state(job: Job) -> JobState:
    """``done``, ``partial`` (a training to resume) or ``missing``, from the folders alone.

    An evaluation is done as :func:`evaluation_done` says.
    """
    folder = Path(job.folder)
    if job.kind == "train":
        if (folder / "summary.json").is_file():
            return "done"
        return "partial" if (folder / "config.json").is_file() else "missing"
    return "done" if evaluation_done(folder, _source_run(job)) else "missing"


#: Config fields that change what a run shows or keeps, not what it computes: ignored when a
#: folder's config is compared with the declared one (a run trained with
#: ``--train.no-progress`` or ``--train.no-keep-best`` counts).
DISPLAY_ONLY = frozenset({"train.progress", "train.keep_best"})


def config_differences(
    found: dict[str, Any], expected: dict[str, Any]
) -> list[tuple[str, Any, Any]]:
    """``(dotted key, found value, expected value)`` for every field two run configs differ in.

    Both are :func:`~cmpo.engine.config.to_dict` dicts. The sections that ``expected``'s
    algorithm never reads (:func:`~cmpo.engine.config.unread_sections`) and the
    :data:`DISPLAY_ONLY` fields are left out; lists and tuples compare by their items.
    """
    unread = unread_sections(str(expected.get("algo")))
    return dict_differences(found, expected, lambda key: key in DISPLAY_ONLY or key in unread)


def check_existing(plan: Plan, layout: Layout) -> None:
    """Fail if a training folder that exists holds a different config than declared.

    Sections its algorithm never reads (``unread_sections``) and display-only fields are not
    compared.

    Guards against mixing runs of another code version or budget into a report; the fix is to
    delete that folder (or to use another ``--out``).
    """
    from cmpo.engine.run import RunError, read_config

    for spec in plan.runs:
        folder = layout.run_folder(spec)
        if not (folder / "config.json").is_file():
            continue
        source = layout.run_folder(spec.init_from) if spec.init_from is not None else None
        expected = to_dict(spec.config(layout.budget, source))
        try:
            found = to_dict(read_config(folder))
        except RunError as err:
            raise RunnerError(f"{err}; delete {folder} to start it again") from None
        diff = [
            f"{key}: {a!r} (folder) vs {b!r} (declared)"
            for key, a, b in config_differences(found, expected)
        ]
        if diff:
            raise RunnerError(
                f"run folder {folder} holds a different config than declared "
                f"({'; '.join(diff[:5])}{' …' if len(diff) > 5 else ''}); delete the folder "
                "to train it again, or use another --out"
            )


def check_startable(plan: Plan, layout: Layout) -> None:
    """Fail now if a run that is still to start would fail at its start.

    Each distinct run config (algorithm, variant and overrides) of a run without a
    ``config.json`` is checked as ``cmpo train`` checks it before its first env step
    (:func:`~cmpo.engine.run.check_start`: env and agent; the source run of a fine-tuning is
    left out, it may not exist yet), so that a bad ``--override`` (e.g. ``sac.init_action``
    of the wrong length) is reported once, before any job starts, instead of by every run.
    """
    from cmpo.engine.run import check_start

    checked: set[tuple[str, str, Any]] = set()
    for spec in plan.runs:
        key = (spec.algo, spec.env, spec.overrides)
        if key in checked or (layout.run_folder(spec) / "config.json").is_file():
            continue
        checked.add(key)
        source = layout.run_folder(spec.init_from) if spec.init_from is not None else None
        config = dataclasses.replace(spec.config(layout.budget, source), init_from=None)
        try:
            check_start(config)
        except ValueError as err:
            given = " ".join(f"{k}={_override_text(v)}" for k, v in layout.budget.overrides)
            raise RunnerError(
                f"run {spec.name} cannot start: {err}"
                + (f" (with --override {given})" if given else "")
                + "; nothing was started"
            ) from None


def _override_text(value: Any) -> str:
    """An override's value as ``--override KEY=VALUE`` takes it (tuples comma-separated)."""
    return ",".join(map(str, value)) if isinstance(value, tuple) else str(value)


# ----------------------------------------------------------------------------- execution
@contextlib.contextmanager
def _job_lock(job: Job, echo: Echo | None) -> Iterator[int]:
    """An exclusive lock on the job, waited for if another runner holds it."""
    path = Path(job.log).with_suffix(".lock")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if echo is not None:
                echo(f"waiting for {job.name}: another process is running it")
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield fd
    finally:
        os.close(fd)


def _tail(path: Path, start: int, lines: int = 15) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(start)
            text = f.read().decode(errors="replace")
    except OSError:
        return ""
    return "\n".join(text.strip().splitlines()[-lines:])


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    # One thread per worker: the CLI sets torch's; BLAS pools would oversubscribe the cores.
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[name] = "1"
    env["PYTHONUNBUFFERED"] = "1"
    return env


def execute_job(
    job: Job, command: Sequence[str] | None = None, echo: Echo | None = None
) -> Outcome:
    """Run one attempt of ``job`` (started, resumed, or skipped if already done).

    The subprocess's output is appended to ``job.log``. Returns a failed :class:`Outcome`
    (never raises) when the subprocess fails or leaves its folder incomplete.
    """
    command = tuple(command) if command is not None else default_command()
    folder = Path(job.folder)
    log = Path(job.log)
    with _job_lock(job, echo) as lock_fd:
        state = job_state(job)
        if state == "done":
            return Outcome(job.key, "skipped")
        status: Status = "started"
        target = folder
        if job.kind == "train":
            if state == "partial":
                argv = ["train", "--resume", str(folder)]
                status = "resumed"
            else:
                argv = ["train", *job.args, "--out", str(folder)]
                if folder.exists() and any(folder.iterdir()):
                    argv.append("--overwrite")  # debris without config.json: nothing to keep
        else:
            target = folder.with_name(folder.name + ".partial")
            shutil.rmtree(target, ignore_errors=True)
            argv = ["evaluate", *job.args, "--out", str(target)]
            run = _source_run(job)
            evaluated = agent_digest(run) if run is not None else None  # the agent it reads
        log.parent.mkdir(parents=True, exist_ok=True)
        start = log.stat().st_size if log.exists() else 0
        begin = time.perf_counter()
        with open(log, "ab") as out:
            header = f"\n=== {time.strftime('%Y-%m-%dT%H:%M:%S')} {status}: {' '.join(argv)}\n"
            out.write(header.encode())
            out.flush()
            proc = subprocess.run(
                [*command, *argv],
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=_child_env(),
                pass_fds=(lock_fd,),  # the lock stays held while the child lives
                check=False,
            )
        seconds = time.perf_counter() - begin
        if proc.returncode != 0:
            tail = _tail(log, start)
            return Outcome(job.key, "failed", seconds, 1, f"exit code {proc.returncode}: {tail}")
        if job.kind == "evaluate":
            run = _source_run(job)
            if run is not None:
                if agent_digest(run) != evaluated:  # retrained meanwhile (another runner)
                    shutil.rmtree(target, ignore_errors=True)
                    return Outcome(
                        job.key, "failed", seconds, 1, f"{run}'s agent.pt changed during it"
                    )
                source = {"run": str(run), "agent_sha256": evaluated}
                atomic_write_json(target / SOURCE_FILE, source)
            shutil.rmtree(folder, ignore_errors=True)
            os.replace(target, folder)
        if job_state(job) != "done":
            return Outcome(job.key, "failed", seconds, 1, f"exited 0 but {folder} is incomplete")
        return Outcome(job.key, status, seconds, 1)


def _merge(first: Outcome, later: Outcome) -> Outcome:
    """The outcome of several attempts: the last status, summed time and attempts."""
    return Outcome(
        later.key,
        later.status,
        first.seconds + later.seconds,
        first.attempts + later.attempts,
        later.message,
    )


def blocked_by_failure(job: Job, outcomes: dict[str, Outcome]) -> Outcome | None:
    """A ``blocked`` outcome if a job that ``job`` depends on has failed (or was blocked)."""
    for dep in job.depends:
        if dep in outcomes and not outcomes[dep].ok:
            return Outcome(job.key, "blocked", message=f"needs {dep}, which {outcomes[dep].status}")
    return None


def run_local(
    jobs: Sequence[Job],
    workers: int,
    retries: int = 1,
    command: Sequence[str] | None = None,
    echo: Echo | None = None,
) -> dict[str, Outcome]:
    """Run ``jobs`` with up to ``workers`` subprocesses at once, each job when its deps are done.

    Dependencies on keys outside ``jobs`` count as satisfied (those jobs were done already).
    """
    pending = {job.key: job for job in jobs}
    outcomes: dict[str, Outcome] = {}
    total = len(pending)
    say = echo or (lambda _: None)
    with ThreadPoolExecutor(max_workers=workers) as pool:
        running: dict[Future[Outcome], tuple[Job, int, Outcome | None]] = {}

        def submit(job: Job, attempt: int, before: Outcome | None) -> None:
            running[pool.submit(execute_job, job, command, echo)] = (job, attempt, before)

        while pending or running:
            for key, job in list(pending.items()):
                blocked = blocked_by_failure(job, outcomes)
                if blocked is not None:
                    outcomes[key] = blocked
                    del pending[key]
                    say(f"[{len(outcomes)}/{total}] blocked {job.name}: {blocked.message}")
                    continue
                if len(running) >= workers:
                    continue
                active = {r[0].key for r in running.values()}
                if all(d not in pending and d not in active for d in job.depends):
                    del pending[key]
                    say(f"running {job.kind} {job.name}")
                    submit(job, 1, None)
            if not running:
                continue
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                job, attempt, before = running.pop(future)
                outcome = future.result()
                if before is not None:
                    outcome = _merge(before, outcome)
                if not outcome.ok and attempt <= retries:
                    say(f"retrying {job.name} (attempt {attempt + 1}): {outcome.message[-300:]}")
                    submit(job, attempt + 1, outcome)
                    continue
                outcomes[job.key] = outcome
                say(
                    f"[{len(outcomes)}/{total}] {FINISHED.get(outcome.status, outcome.status)} "
                    f"{job.name} ({outcome.seconds:.0f} s)"
                    + (f": {outcome.message[-500:]}" if not outcome.ok else "")
                )
    return outcomes


def run_jobs(
    jobs: Sequence[Job],
    backend: str = "local",
    workers: int | None = None,
    retries: int = 1,
    command: Sequence[str] | None = None,
    echo: Echo | None = None,
    storage: Path | None = None,
) -> dict[str, Outcome]:
    """Run the jobs that are not done with ``backend``; done ones are reported as skipped."""
    if backend not in BACKENDS:
        raise RunnerError(f"unknown backend {backend!r}: expected one of {', '.join(BACKENDS)}")
    workers = workers if workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise RunnerError(f"jobs={workers!r}: expected an integer >= 1")
    if retries < 0:
        raise RunnerError(f"retries={retries!r}: expected an integer >= 0")
    outcomes = {j.key: Outcome(j.key, "skipped") for j in jobs if job_state(j) == "done"}
    todo = [j for j in jobs if j.key not in outcomes]
    if not todo:
        return outcomes
    if backend == "local":
        outcomes.update(run_local(todo, workers, retries, command, echo))
    else:
        from cmpo.experiments.ray_backend import run_ray

        outcomes.update(run_ray(todo, workers, retries, command, echo, storage))
    return outcomes


def plan_states(jobs: Sequence[Job]) -> dict[str, JobState]:
    """The state of every job (for ``--dry-run`` and the progress line)."""
    return {job.key: job_state(job) for job in jobs}
