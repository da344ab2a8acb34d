"""The ``cmpo`` command line: ``train``, ``evaluate``, ``tune-pid``, ``experiment`` (SPEC §9)."""

from __future__ import annotations

import argparse
import dataclasses
import errno
import json
import math
import re
import shlex
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import tyro
import tyro._errors

from cmpo.control.gains import GainRanges
from cmpo.engine.config import ArmSettings, Preset, RunConfig, preset_config
from cmpo.envs.config import EVALUATION_DURATION, TrackingConfig
from cmpo.envs.dynamics import ArmParams
from cmpo.envs.presets import VARIANTS
from cmpo.envs.reward import SPEC_SIGMA, SPEC_VARSIGMA
from cmpo.envs.trajectory import SinusoidTrajectory

Variant = Literal["basic", "small-change", "large-change"]
assert set(Variant.__args__) == set(VARIANTS)  # type: ignore[attr-defined]


@dataclass(frozen=True)
class Evaluate:
    """Evaluate a controller: writes OUT/metrics.json, OUT/trajectory.csv, OUT/tracking.png."""

    out: Path
    """Output folder: a new one, or an earlier evaluation's (its files are replaced)."""
    controller: Literal["pid", "smc", "agent"] = "pid"
    """Tuned fixed-gain PID, sliding mode with model error, or a trained agent (needs --run)."""
    env: Variant = "basic"
    """Arm variant of the plant."""
    run: Path | None = None
    """Run folder of a trained agent (for --controller agent)."""
    gains: Annotated[
        Path | None,
        tyro.conf.arg(help_behavior_hint="(default: the shipped gains, tuned on basic)"),
    ] = None
    """gains.json for --controller pid."""
    model_error: float = 0.0
    """Relative error ε of the sliding-mode controller's model (masses and inertias × (1+ε))."""
    disturbance_prob: float = 0.75
    """Probability p_d that a joint is disturbed at a step."""
    duration: float = EVALUATION_DURATION
    """Seconds to simulate."""
    seed: int = 0
    """Disturbance seed."""
    torque_limit: float = 60.0
    """Actuator limit of Eq. 12 [N·m] of the plant."""
    arm: ArmSettings = field(default_factory=ArmSettings)
    """Your own arm: physical parameters replacing --env's (unset ones keep it)."""
    gain_ranges: GainRanges = field(default_factory=GainRanges)
    """The gain box (SPEC §2). Left at SPEC's box (the default, also when typed out), an agent
    acts in its run's box and a PID in the box its gains.json was tuned in. Another box must
    equal an agent's run's, and a PID's gains must lie inside it."""
    reward_sigma: float = SPEC_SIGMA
    """σ of the reward that metrics.json's return sums (Eq. 27, SPEC §3); give a run's
    --task.reward-* to compare with its periodic evaluations (eval.csv). Tracking metrics do
    not depend on it."""
    reward_varsigma: float = SPEC_VARSIGMA
    """ς of that reward (its steepness)."""
    reward_tail: float = 0.0
    """Weight of the gentle tail of that reward (docs/spec-notes.md §70; 0: SPEC's)."""
    trajectory: SinusoidTrajectory = field(default_factory=SinusoidTrajectory)
    """The reference the arm tracks (SPEC's `q_d = (sin t, cos t)` by default); give a run's
    --task.trajectory.* to evaluate its agent on the task it trained on."""


@dataclass(frozen=True)
class TunePid:
    """Tune the fixed-gain PID (SPEC §5) and write OUT/gains.json."""

    out: Path
    """Output folder."""
    env: Variant = "basic"
    """Arm variant to tune on."""
    duration: float = EVALUATION_DURATION
    """Seconds per tuning run."""
    population: int = 48
    """Candidates per iteration of the cross-entropy method (at least 2: it refits to its best
    sixth, and to at least two)."""
    iterations: int = 10
    """Iterations per start."""
    starts: int = 3
    """Independent starts."""
    seed: int = 0
    """Seed of the optimiser."""
    torque_limit: float = 60.0
    """Actuator limit of Eq. 12 [N·m] of the plant."""
    arm: ArmSettings = field(default_factory=ArmSettings)
    """Your own arm: physical parameters replacing --env's (unset ones keep it)."""
    gain_ranges: GainRanges = field(default_factory=GainRanges)
    """The gain box (SPEC §2) the search stays in."""
    trajectory: SinusoidTrajectory = field(default_factory=SinusoidTrajectory)
    """The reference to tune on (SPEC's `q_d = (sin t, cos t)` by default)."""


ExperimentName = Literal[
    "generalization",
    "finetune",
    "training",
    "advanced",
    "disturbance",
    "ablation",
    "sensitivity",
    "all",
]


@dataclass(frozen=True)
class RunExperiment:
    """Run one of SPEC §8's experiments, resumably, and write its figures and report.md.

    Trains and evaluates what is missing (a partial run resumes, a finished one is skipped),
    then writes OUT/NAME/report.md with its figures and OUT/REPORT.md. Re-running a finished
    experiment only re-plots. NAME: generalization (C1, C2), finetune (C3), training (C4-C7),
    advanced (C8), disturbance (C9), ablation (C10), sensitivity (C11) or all.
    """

    name: Annotated[ExperimentName, tyro.conf.Positional]
    """Experiment (claim group) to run."""
    out: Path
    """Output folder: runs/, evals/, logs/, one folder per experiment, REPORT.md."""
    seeds: Annotated[
        int | None,
        tyro.conf.arg(help_behavior_hint="(default: 5 for training and ablation, else 3)"),
    ] = None
    """Seeds 0 … K−1."""
    preset: Preset = "quick"
    """Preset of every `cmpo train` run."""
    backend: Literal["local", "ray"] = "local"
    """local (a pool of subprocesses) or ray (Ray Tune trials; RAY_ADDRESS joins a cluster)."""
    jobs: Annotated[
        int | None, tyro.conf.arg(help_behavior_hint="(default: the machine's CPU count)")
    ] = None
    """Runs at once (and CPUs of a local Ray)."""
    retries: int = 1
    """Retries of a failed run before it is reported as failed."""
    override: Annotated[tuple[str, ...], tyro.conf.arg(help_behavior_hint="(default: none)")] = ()
    """KEY=VALUE config overrides for every run, e.g. total_steps=2000 sac.hidden-sizes=64,64."""
    dry_run: bool = False
    """Only list the runs and evaluations with their states."""
    report_only: bool = False
    """Start nothing: write the reports from the runs that have finished (an interim report
    while the experiment runs elsewhere); a report recording more finished runs is kept, and
    with none finished it stops with an error."""


@dataclass(frozen=True)
class Train:
    """Train an agent into RUN_DIR; `cmpo train --resume RUN_DIR` continues a killed run.

    RUN_DIR gets config.json, eval.csv, tb/, best/ (the best evaluation's policy), from the
    first finished episode on metrics.csv and checkpoint/ (both written at episode ends;
    checkpoint/ also inside episodes with --train.checkpoint-every-steps), and, when finished,
    agent.pt and summary.json. --preset sets the defaults that the other options
    override.
    CMPO's ablations (Fig. 11): --no-expansion, --no-posneg, --no-scheduler.
    """

    config: Annotated[RunConfig, tyro.conf.arg(name="")] = field(default_factory=RunConfig)
    out: Path | None = None
    """Run folder to create (required unless --resume)."""
    resume: Path | None = None
    """Continue the run in this folder from its latest checkpoint."""
    overwrite: bool = False
    """Replace an existing run folder at --out (only a run's: a folder holding nothing but what
    a run writes, in its subfolders too; it is deleted only once the new run's options have
    been checked)."""


#: Options that a loop never reads although their section is read (beyond the unread sections):
#: ``(section, field) -> {algorithm: what it reads instead}``.
UNREAD_OPTIONS = {
    ("train", "updates_per_step"): {
        algo: "the model-based loops read --mbpo.updates-per-step"
        for algo in ("mbpo", "ampo", "cmpo")
    },
    ("mbpo", "real_ratio"): {
        "cmpo": "CMPO's real share is xi: --cmpo.xi-init, then Eq. 26",
    },
}


def unread_option_notes(config: RunConfig, argv: list[str]) -> list[str]:
    """One note per option of ``argv`` that ``config``'s algorithm never reads.

    Options of a section the algorithm never reads (``Algorithm.unread``: ``--cmpo.kappa`` with
    ``--algo sac``) and those of :data:`UNREAD_OPTIONS`; also a budget under which no
    gradient step is taken. They are notes, not errors: experiments pass whole configs.
    """
    from cmpo.algorithms import BUILTIN, get_algorithm

    algorithm = get_algorithm(config.algo)
    unread = algorithm.unread
    notes: list[str] = []
    seen: set[str] = set()
    for arg in argv:
        option = arg.split("=")[0]
        if not option.startswith("--") or "." not in option or option in seen:
            continue
        seen.add(option)
        section, _, name = option[2:].replace("-", "_").partition(".")
        name = name.removeprefix("no_")  # a flag's negative form, e.g. --cmpo.no-expansion
        instead = UNREAD_OPTIONS.get((section, name), {}).get(config.algo)
        if section in unread:
            notes.append(f"{option} is not read by --algo {config.algo}")
        elif instead is not None:
            notes.append(f"{option} is not read by --algo {config.algo} ({instead})")
    if config.total_steps < config.train.learning_starts:
        notes.append(
            f"--total-steps {config.total_steps} is below --train.learning-starts "
            f"{config.train.learning_starts}: no gradient step will be taken"
        )
    model_based = algorithm.model_based
    # What the notes below say of the world model's schedule holds for the built-in loops.
    builtin_model_based = model_based and algorithm in BUILTIN
    utd_option = "--mbpo.updates-per-step" if model_based else "--train.updates-per-step"
    utd = config.mbpo.updates_per_step if model_based else config.train.updates_per_step
    if utd == 0:
        notes.append(f"{utd_option} 0: no gradient step will be taken")
    # The first retrain: the first multiple of the frequency once learning has started.
    freq = config.mbpo.model_train_freq
    first_retrain = max(freq, math.ceil(config.train.learning_starts / freq) * freq)
    if builtin_model_based and config.total_steps < first_retrain:
        notes.append(
            f"--total-steps {config.total_steps} ends before the world model's first retrain "
            f"(at {first_retrain} env steps: --mbpo.model-train-freq {freq}, "
            f"--train.learning-starts {config.train.learning_starts}); the agent trains only "
            "from that retrain on"
        )
    if config.is_arm:
        steps = round(config.task.train_duration / TrackingConfig.dt)
        if config.task.action_hold > steps:
            notes.append(
                f"--task.action-hold {config.task.action_hold} plant steps is longer than a "
                f"training episode ({steps} steps): every agent step is a whole episode"
            )
    xi = config.cmpo
    if config.algo == "cmpo" and xi.scheduler and not xi.xi_min <= xi.xi_init <= xi.xi_max:
        notes.append(
            f"--cmpo.xi-init {xi.xi_init:g} lies outside [xi-min, xi-max] = [{xi.xi_min:g}, "
            f"{xi.xi_max:g}]: it holds until the first retrain, then Eq. 26 clips ξ into the range"
        )
    return notes


def run_train(args: Train, argv: list[str]) -> None:
    """Run ``cmpo train``."""
    import shutil

    from cmpo.algos import training_loop
    from cmpo.engine.run import Run

    if args.resume is not None:
        # Only an option's name is split at "=": a run folder's own name may hold one. The
        # folder is compared as a path: DIR/, ./DIR and DIR name the same folder.
        extra = [
            a
            for a in argv
            if not (
                (a.startswith("--") and a.split("=")[0] == "--resume")
                or (not a.startswith("--") and Path(a) == args.resume)
            )
        ]
        if extra:
            raise ValueError(
                f"--resume takes the run's own config.json; drop the other options {extra}"
            )
        run = Run.resume(args.resume)
        fresh = False
    else:
        if args.out is None:
            raise ValueError("cmpo train needs --out RUN_DIR (or --resume RUN_DIR)")
        training_loop(args.config.algo)  # an unavailable algorithm fails before any folder
        fresh = not args.out.exists()
        run = Run.start(args.out, args.config, overwrite=args.overwrite)
        if run.config.init_from is not None:
            _note_unfinished(Path(run.config.init_from), "--init-from")
        for note in unread_option_notes(run.config, argv):
            print(f"cmpo: note: {note}", file=sys.stderr)
    resumed_at = run.env_steps  # 0 for a new run
    try:
        training_loop(run.config.algo)(run)
    except Exception:
        if fresh and run.env_steps == 0:  # failed in its set-up: no folder to block a retry
            run.logger.close()
            shutil.rmtree(run.folder, ignore_errors=True)
            print(
                f"cmpo: note: removed {run.folder}/, which this command created: the run "
                "failed before its first env step",
                file=sys.stderr,
            )
        raise
    plant = run.config.env
    if run.config.is_arm:  # your own arm, torque limit or gain box: say so, as evaluate does
        from cmpo.engine.run import arm_task
        from cmpo.evaluation.evaluate import plant_label

        plant = plant_label(arm_task(run.config, evaluation=True))
    print(
        f"{run.config.algo} on {plant}: {run.env_steps} env steps"
        + (f" (resumed at {resumed_at})" if resumed_at else "")
        + f" in {run.wall_time():.0f} s; final eval {_eval_text(run.last_eval)}; "
        f"wrote {run.folder}/"
    )


def _eval_text(metrics: dict[str, float]) -> str:
    """A periodic evaluation's result as ``cmpo evaluate`` prints it: rmse in mrad, or return.

    >>> _eval_text({"rmse_1": 0.0019, "rmse_2": 0.0016, "return": 960.0})
    'rmse (t>=5 s) = [1.900, 1.600] mrad'
    >>> _eval_text({"return": -150.25})
    'return -150.2'
    """
    rmse = [metrics[k] for k in sorted(metrics) if k.startswith("rmse_")]
    if rmse:
        return "rmse (t>=5 s) = [" + ", ".join(f"{1e3 * v:.3f}" for v in rmse) + "] mrad"
    if "return" in metrics:
        return f"return {metrics['return']:.1f}"
    return str(metrics)


def run_evaluate(args: Evaluate) -> None:
    """Run ``cmpo evaluate``."""
    from cmpo.evaluation.evaluate import (
        build_controller,
        check_seed,
        evaluate,
        evaluation_config,
        plant_label,
    )

    check_seed(args.seed)
    for option, value, ok, accepted in (
        ("--reward-sigma", args.reward_sigma, args.reward_sigma > 0, "> 0 rad"),
        ("--reward-varsigma", args.reward_varsigma, args.reward_varsigma > 0, "> 0 per rad"),
        ("--reward-tail", args.reward_tail, 0 <= args.reward_tail <= 1, "in [0, 1]"),
    ):
        if not (ok and math.isfinite(value)):
            raise ValueError(f"{option} {value!r}: expected a finite number {accepted}")
    ranges = args.gain_ranges
    if args.controller == "agent" and args.run is not None:
        ranges = _agent_gain_ranges(args.run, ranges)
    if args.controller == "pid" and args.gains is not None and ranges == GainRanges():
        ranges = _tuned_gain_ranges(args.gains)
    config = evaluation_config(
        args.env,
        args.duration,
        args.disturbance_prob,
        args.arm.params(args.env),
        args.torque_limit,
        ranges,
        (args.reward_sigma, args.reward_varsigma, args.reward_tail),
        args.trajectory,
    )
    controller = build_controller(args.controller, config, args.run, args.gains, args.model_error)
    if args.run is not None:
        _note_unfinished(args.run, "--run")
        _note_other_task(args.run, config)
    if args.controller == "pid" and args.gains is not None:
        _note_other_tuning_arm(args.gains, config)
    if controller.mode != "gains" and args.gain_ranges != GainRanges():
        print(
            f"cmpo: note: --gain-ranges.* has no effect on --controller {args.controller}: it "
            "sets torques, not gains (the box is only recorded in metrics.json)",
            file=sys.stderr,
        )
    metrics = evaluate(controller, config, args.seed, args.out)
    rmse = ", ".join(f"{1e3 * v:.3f}" for v in metrics["rmse"])
    plant = plant_label(config, gain_box=controller.mode == "gains")
    diverged = (
        "; DIVERGED: the arm left its bounds and the episode ended early, the metrics cover "
        "it up to then"
        if metrics["diverged"]
        else ""
    )
    print(
        f"{args.controller} on {plant}: rmse (t>=5 s) = [{rmse}] mrad{diverged}; wrote {args.out}/"
    )


def _agent_gain_ranges(run: Path, given: GainRanges) -> GainRanges:
    """The gain box an agent acts in: its run's where ``given`` is the default.

    Else ``given``, which the agent's loader refuses unless it is the run's.
    """
    from cmpo.engine.run import read_config

    return read_config(run).task.gain_ranges if given == GainRanges() else given


def _tuned_gain_ranges(path: Path) -> GainRanges:
    """The box a ``gains.json`` of ``cmpo tune-pid`` was tuned in (SPEC's if it names none)."""
    import json

    from cmpo.engine.config import from_dict

    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return GainRanges()  # load_gains reports the file's problem
    box = data.get("gain_ranges") if isinstance(data, dict) else None
    return GainRanges() if box is None else from_dict(GainRanges, box, f"{path}: gain_ranges")


def _note_unfinished(run: Path, option: str) -> None:
    """Say so on stderr when ``option``'s run has not finished and a checkpoint stands in.

    Without ``agent.pt`` the run's latest checkpoint is its agent
    (:func:`~cmpo.engine.run.trained_agent_state`).
    """
    from cmpo.engine.checkpoint import latest_checkpoint

    checkpoint = latest_checkpoint(run / "checkpoint")
    if not (run / "agent.pt").exists() and checkpoint is not None:
        steps = json.loads((checkpoint / "state.json").read_text())["env_steps"]
        print(
            f"cmpo: note: {option} {run} has not finished (no agent.pt): its latest checkpoint "
            f"stands in, the agent after {steps} env steps",
            file=sys.stderr,
        )


def _note_other_task(run: Path, config: TrackingConfig) -> None:
    """Say so on stderr when an agent meets another arm, reference or reward than it trained on.

    The return of metrics.json sums the evaluation's reward; the run's eval.csv sums its own.
    """
    from cmpo.engine.run import arm_task, read_config

    trained = arm_task(read_config(run), evaluation=True)
    _note_other_arm(f"evaluating {run} on another arm than it was trained on", trained.arm,
                    trained.tau_max, config, "the run's")  # fmt: skip
    reward = [
        f"{flag} {theirs:g} -> {ours:g}"
        for flag, theirs, ours in (
            ("--reward-sigma", trained.sigma, config.sigma),
            ("--reward-varsigma", trained.varsigma, config.varsigma),
            ("--reward-tail", trained.reward_tail, config.reward_tail),
        )
        if theirs != ours
    ]
    if trained.trajectory != config.trajectory:
        print(
            f"cmpo: note: evaluating {run} on another reference than it was trained on "
            f"({', '.join(trained.trajectory.differences(config.trajectory))}); give evaluate "
            "the run's --task.trajectory.* as --trajectory.* to evaluate it on its own task",
            file=sys.stderr,
        )
    if reward:
        print(
            f"cmpo: note: the return of this evaluation sums another reward than {run} trained "
            f"and evaluated on ({', '.join(reward)}); give evaluate the run's values to "
            "compare it with the run's eval.csv (tracking metrics do not depend on it)",
            file=sys.stderr,
        )


def _note_other_tuning_arm(gains: Path, config: TrackingConfig) -> None:
    """Say so on stderr when a gains.json was tuned on another arm or reference than evaluated.

    ``cmpo tune-pid`` records its arm and torque limit, and a reference other than SPEC's;
    older files (and the shipped gains, meant for every variant) record none, and get no note.
    """
    try:
        tuned = json.loads(gains.read_text())
        arm, limit = ArmParams(**tuned["arm"]), float(tuned["torque_limit"])
        reference = SinusoidTrajectory(**tuned.get("trajectory", {}))
    except (OSError, ValueError, KeyError, TypeError):
        return  # no record of its arm (or load_gains has said what is wrong with the file)
    _note_other_arm(f"{gains} was tuned on another arm than this evaluation's", arm, limit,
                    config, "the")  # fmt: skip
    if reference != config.trajectory:
        print(
            f"cmpo: note: {gains} was tuned on another reference than this evaluation's "
            f"({', '.join(reference.differences(config.trajectory))}); give evaluate its "
            "--trajectory.* to evaluate it on its own task",
            file=sys.stderr,
        )


def _note_other_arm(
    what: str, arm: ArmParams, tau_max: float, config: TrackingConfig, whose: str
) -> None:
    """The note of :func:`_note_other_task` and :func:`_note_other_tuning_arm`, if they differ."""
    from cmpo.evaluation.evaluate import arm_differences

    differ = [
        f"{name} {old:g} -> {new:g}"
        for name, (old, new) in arm_differences(arm, config.arm).items()
    ]
    if tau_max != config.tau_max:
        differ.append(f"torque limit {tau_max:g} -> {config.tau_max:g} N·m")
    if differ:
        print(
            f"cmpo: note: {what} ({', '.join(differ)}); give evaluate {whose} --env, --arm.* "
            "and --torque-limit to evaluate it on its own arm",
            file=sys.stderr,
        )


def run_tune_pid(args: TunePid) -> None:
    """Run ``cmpo tune-pid``."""
    from cmpo.control.tuning import TuneConfig, tune_pid
    from cmpo.evaluation.evaluate import check_seed, evaluation_config
    from cmpo.io import atomic_write_json, check_output_folder

    check_seed(args.seed)
    check_output_folder(args.out)  # before the tuning's minutes, not after
    if (args.out / "config.json").is_file():  # gains.json would block a later --overwrite
        raise ValueError(
            f"output folder {str(args.out)!r} is a training run's folder (it has config.json): "
            "tune-pid writes gains.json, so give it a folder of its own"
        )
    if isinstance(args.population, bool) or args.population < 2:
        raise ValueError(
            f"--population {args.population!r}: expected an integer >= 2 (the search refits its "
            "distribution to the best sixth of the candidates, and to at least two)"
        )
    tune = TuneConfig(
        population=args.population,
        elites=max(2, args.population // 6),
        iterations=args.iterations,
        starts=args.starts,
        seed=args.seed,
    )
    config = evaluation_config(
        args.env,
        args.duration,
        params=args.arm.params(args.env),
        torque_limit=args.torque_limit,
        gain_ranges=args.gain_ranges,
        trajectory=args.trajectory,
    )
    result = tune_pid(config, tune, progress=lambda msg: print(msg, file=sys.stderr))
    result = {
        **result,
        "env": args.env,
        "arm": dataclasses.asdict(config.arm),
        "torque_limit": args.torque_limit,
        "gain_ranges": dataclasses.asdict(config.gains),
        **(
            {"trajectory": dataclasses.asdict(config.trajectory)}
            if config.trajectory != SinusoidTrajectory()
            else {}
        ),
        "command": "cmpo " + " ".join(sys.argv[1:]),
    }
    path = atomic_write_json(args.out / "gains.json", result)
    print(
        f"Kp={result['Kp']} Ki={result['Ki']} Kd={result['Kd']} "
        f"objective={result['objective']:.6f}; wrote {path}"
    )


def run_experiment_command(args: RunExperiment) -> None:
    """Run ``cmpo experiment``."""
    from cmpo.experiments import run_experiment
    from cmpo.experiments.spec import parse_override

    result = run_experiment(
        args.name,
        args.out,
        seeds=args.seeds,
        preset=args.preset,
        backend=args.backend,
        jobs=args.jobs,
        retries=args.retries,
        overrides=[parse_override(o) for o in args.override],
        dry_run=args.dry_run,
        report_only=args.report_only,
    )
    if result.failed:
        for outcome in result.failed:
            print(f"cmpo: {outcome.status}: {outcome.key}", file=sys.stderr)
        print(
            f"cmpo: {len(result.failed)} of {len(result.outcomes)} jobs did not finish; their "
            f"logs are under {result.out / 'logs'}; run the same command again to retry them",
            file=sys.stderr,
        )
        raise SystemExit(1)


#: Short ablation flags of ``cmpo train --algo cmpo`` (Fig. 11) and the options they stand for.
ABLATION_FLAGS = {
    "--no-expansion": "--cmpo.no-expansion",
    "--no-posneg": "--cmpo.no-posneg",
    "--no-scheduler": "--cmpo.no-scheduler",
}


def configure_torch() -> None:
    """The process-wide torch settings of every ``cmpo`` command (and its workers).

    * One thread: two threads collapse ~7x on a 2-core machine when another process competes.
    * Subnormal floats flushed to zero: Adam's first moments of units whose gradient stays 0
      decay geometrically through the subnormal range, where x86 arithmetic is ~100x slower;
      in a CMPO run about half of the hidden layers' moments were subnormal and the fused Adam
      kernel took 2.7 ms per update instead of 0.3 ms. A flushed moment moves a weight by at
      most ~1e-34, so training is unchanged (a 3 500-step CMPO run was bit-identical with and
      without it: BENCHMARKS.md).
    """
    import torch

    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # False (and no effect) where the CPU cannot


def _config_error_as_ours(event: object) -> None:
    """Report a config section's own ValueError as ``cmpo: error: ...``, like every other.

    A section such as ``SACConfig`` checks its values in ``__post_init__``; tyro would box that
    message under an internal field name (``__tyro-dummy-inner__.config.sac``). Raising it again
    hands it to ``main``'s handler, which prints ``cmpo: error: SACConfig.gamma=2.0; accepted:
    a float in [0, 1]`` and exits with status 2. Failures tyro can tie to one argument (a
    malformed value such as ``--sac.gamma abc``) keep tyro's box with the argument's help.
    tyro's hook module is private, hence the pinned tyro range in pyproject.toml.
    """
    failure = tyro._errors.InstantiationFailure
    if isinstance(event, failure) and event.argument is None:
        raise ValueError(event.message)


def reflow_help_text(helptext: str) -> str:
    r"""A help text as paragraphs: its lines joined, blank lines kept as paragraph breaks.

    The options' texts are the config fields' docstrings, wrapped at 100 columns in the
    source; tyro's own reflow keeps the break before a line that starts with a backtick or a
    parenthesis, which then shows as a ragged, half-empty line.

    >>> reflow_help_text("a\n`b` c\n\n(d)\n")
    'a `b` c\n\n(d)'
    """
    return "\n\n".join(" ".join(p.split()) for p in helptext.split("\n\n")).rstrip()


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``cmpo`` command."""
    configure_torch()
    tyro._strings.remove_single_line_breaks = reflow_help_text  # tyro < 1.1, pinned
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["train"]:  # the paper's ablation names (Fig. 11) as short flags
        argv = [ABLATION_FLAGS.get(a, a) for a in argv]
    try:
        given = [a for a in argv if a.split("=")[0] == "--override"]
        if argv[:1] == ["experiment"] and len(given) > 1:  # the parser would keep the last only
            raise ValueError(
                f"--override is given {len(given)} times: give it once, followed by every "
                "KEY=VALUE (e.g. --override total_steps=2000 sac.batch-size=128)"
            )
        # Presets are plain values: the chosen one supplies the defaults of `cmpo train`.
        pre = argparse.ArgumentParser(add_help=False)
        pre.add_argument("--preset", default="quick")
        known, _ = pre.parse_known_args(argv[1:] if argv[:1] == ["train"] else [])
        train_default = Train(config=preset_config(known.preset))
        commands = (
            Annotated[Train, tyro.conf.subcommand("train", default=train_default)]
            | Annotated[Evaluate, tyro.conf.subcommand("evaluate")]
            | Annotated[TunePid, tyro.conf.subcommand("tune-pid")]
            | Annotated[RunExperiment, tyro.conf.subcommand("experiment")]
        )
        with tyro._errors.on_parse_error(_config_error_as_ours):
            command = tyro.cli(
                commands,
                args=argv,
                prog="cmpo",
                description="Curiosity Model Policy Optimization: learned PID gain scheduling.",
            )
        if isinstance(command, Train):
            run_train(command, argv[1:])
        elif isinstance(command, Evaluate):
            run_evaluate(command)
        elif isinstance(command, TunePid):
            run_tune_pid(command)
        elif isinstance(command, RunExperiment):
            run_experiment_command(command)
    except (ValueError, FloatingPointError) as err:
        # FloatingPointError: a non-finite loss (SAC.update); the last checkpoint stays.
        print(f"cmpo: error: {_with_option(str(err), argv[:1])}", file=sys.stderr)
        raise SystemExit(2) from None
    except KeyboardInterrupt:  # Ctrl-C: what was written stays; say how to go on
        print(f"cmpo: interrupted{_resume_hint(argv)}", file=sys.stderr)
        raise SystemExit(130) from None
    except MemoryError as err:  # numpy says how much it wanted; the machine lacks it
        detail = f": {err}" if str(err) else ""
        print(
            f"cmpo: error: out of memory{detail}; lower the sizes or durations asked for"
            f"{_resume_hint(argv)}",
            file=sys.stderr,
        )
        raise SystemExit(1) from None
    except OSError as err:
        if not _unwritable(err):
            raise
        # The machine's, not the command's: a folder it may not write, a full or read-only
        # disk. Atomic writes leave what was written before intact.
        where = f": {err.filename!r}" if err.filename else ""
        print(f"cmpo: error: {err.strerror}{where}{_resume_hint(argv)}", file=sys.stderr)
        raise SystemExit(1) from None


def _unwritable(err: OSError) -> bool:
    """Whether ``err`` says a file cannot be written there (permissions, a full or read-only disk).

    >>> _unwritable(PermissionError(13, "Permission denied", "/x")), _unwritable(OSError(5, "EIO"))
    (True, False)
    """
    return isinstance(err, PermissionError) or err.errno in (
        errno.EROFS,
        errno.ENOSPC,
        errno.EDQUOT,
    )


def _option_prefixes(cls: type, prefix: str) -> dict[str, str]:
    """Section class name -> its command-line prefix, for ``cls``'s nested dataclass fields.

    An arm's ``ArmParams`` is built from ``ArmSettings`` and takes its prefix.
    """
    prefixes: dict[str, str] = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind) and isinstance(kind, type):
            inner = f"{prefix}{f.name.replace('_', '-')}."
            prefixes[kind.__name__] = inner
            if kind is ArmSettings:
                prefixes["ArmParams"] = inner
            prefixes.update(_option_prefixes(kind, inner))
    return prefixes


def _with_option(message: str, command: list[str]) -> str:
    """``message`` led by the option it is about, where it names a config field.

    Config sections name their fields (``SACConfig.gamma=2.0; accepted: …``) so that the
    library's errors read the same everywhere; on the command line the option comes first.

    >>> _with_option("SACConfig.gamma=2.0; accepted: a float in [0, 1]", ["train"])
    '--sac.gamma: SACConfig.gamma=2.0; accepted: a float in [0, 1]'
    >>> _with_option("ArmParams.m1=-3.0: expected > 0", ["evaluate"])
    '--arm.m1: ArmParams.m1=-3.0: expected > 0'
    >>> _with_option("--resume takes the run's own config.json", ["train"])
    "--resume takes the run's own config.json"
    >>> _with_option("duration=0.0: expected a finite number > 0", ["evaluate"])
    '--duration: duration=0.0: expected a finite number > 0'
    """
    roots = {"train": (RunConfig, "--"), "evaluate": (Evaluate, "--"), "tune-pid": (TunePid, "--")}
    if not command or command[0] not in roots:
        return message
    cls, prefix = roots[command[0]]
    # A message of the env's or the tuner's own config names a field of the same name as one
    # of the command's options (``duration=0.0: …``).
    bare = re.match(r"(\w+)=", message)
    if bare is not None and bare.group(1) in {f.name for f in dataclasses.fields(cls)}:
        return f"{prefix}{bare.group(1).replace('_', '-')}: {message}"
    prefixes = {cls.__name__: prefix, **_option_prefixes(cls, prefix)}
    match = re.match(r"(\w+)\.(\w+)=", message)
    if match is None or match.group(1) not in prefixes:
        return message
    return f"{prefixes[match.group(1)]}{match.group(2).replace('_', '-')}: {message}"


def _resume_hint(argv: list[str]) -> str:
    """How to continue the command line ``argv`` after an interrupt ("" if nothing to resume).

    Only a started, unfinished run folder (``config.json``, no ``summary.json``) can resume.

    >>> _resume_hint(["evaluate", "--out", "x"])
    ''
    """

    def value(flag: str) -> str | None:
        for i, arg in enumerate(argv):
            if arg == flag and i + 1 < len(argv):
                return argv[i + 1]
            if arg.startswith(flag + "="):
                return arg.split("=", 1)[1]
        return None

    folder = Path(value("--resume") or value("--out") or "")
    if argv[:1] == ["train"] and folder != Path():
        if (folder / "config.json").is_file() and not (folder / "summary.json").is_file():
            return (
                f"; `cmpo train --resume {shlex.quote(str(folder))}` continues the run from its "
                "latest checkpoint"
            )
        return ""
    if argv[:1] == ["experiment"]:
        return (
            "; the same command continues the experiment (finished runs are kept, killed ones "
            "resume from their latest checkpoints)"
        )
    return ""


if __name__ == "__main__":
    main()
