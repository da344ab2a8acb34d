"""``cmpo evaluate``: one controller, one task, three files (SPEC §9)."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from cmpo.control.fixed_pid import FixedGainPID
from cmpo.control.gains import ACTION_LABELS, GainRanges, gains_dict, load_gains
from cmpo.control.sliding_mode import SlidingModeConfig, SlidingModeController
from cmpo.envs.config import EVALUATION_DURATION, TrackingConfig
from cmpo.envs.dynamics import ArmParams, arm_coefficients
from cmpo.envs.presets import BASIC, arm_params
from cmpo.envs.reward import SPEC_REWARD
from cmpo.envs.trajectory import SinusoidTrajectory
from cmpo.evaluation.metrics import record_metrics, to_jsonable
from cmpo.evaluation.plots import plot_tracking
from cmpo.evaluation.rollout import Controller, EpisodeRecord, loop_options, rollout
from cmpo.io import atomic_write_json, atomic_write_text, check_output_folder, written_by
from cmpo.validation import is_seed

CONTROLLERS = ("pid", "smc", "agent")


def check_seed(seed: int, option: str = "--seed") -> None:
    """Refuse a seed outside ``[0, 2**32)`` (or not an integer), naming ``option``."""
    if not is_seed(seed):
        raise ValueError(f"{option} {seed!r}: expected an integer in [0, 2**32)")


def check_evaluation_folder(out: Path) -> None:
    """Refuse to write an evaluation into a folder that is not one (see :func:`evaluate`).

    A file, a training run's folder (it has ``config.json``) or any folder holding other
    files: ``metrics.json``, ``trajectory.csv`` and ``tracking.png`` would land among them.
    An earlier evaluation's folder is fine: its files are replaced.
    """
    check_output_folder(out)
    if (out / "config.json").is_file():
        raise ValueError(
            f"output folder {str(out)!r} is a training run's folder (it has config.json): an "
            "evaluation writes metrics.json, trajectory.csv and tracking.png, so give it a "
            "folder of its own (a new one, or an earlier evaluation's)"
        )
    foreign = sorted(
        p.name
        for p in (out.iterdir() if out.is_dir() else ())
        if not written_by(p.name, EVALUATION_FILES)
    )
    if "source.json" in foreign:
        raise ValueError(
            f"output folder {str(out)!r} is an evaluation of `cmpo experiment` (its "
            "source.json names the agent the experiment's reports read): run the experiment "
            "again to redo it, or give this evaluation a folder of its own"
        )
    if foreign:
        more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
        raise ValueError(
            f"output folder {str(out)!r} holds {', '.join(foreign[:3])}{more}, which an "
            "evaluation does not write: give it a folder of its own (a new one, or an earlier "
            "evaluation's, whose files are replaced)"
        )


#: What :func:`evaluate` writes into its folder.
EVALUATION_FILES = ("metrics.json", "trajectory.csv", "tracking.png")


def build_controller(
    kind: str,
    config: TrackingConfig,
    run: Path | None = None,
    gains: Path | None = None,
    model_error: float = 0.0,
) -> Controller:
    """The controller named ``kind`` (``pid``, ``smc`` or ``agent``) for ``config``'s task."""
    if kind not in CONTROLLERS:
        raise ValueError(f"unknown controller {kind!r}: expected one of {', '.join(CONTROLLERS)}")
    if model_error != 0.0 and kind != "smc":
        raise ValueError(
            f"--model-error {model_error!r} applies only to the model-based controller 'smc'"
        )
    if gains is not None and kind != "pid":
        raise ValueError(f"--gains applies only to the controller 'pid', not {kind!r}")
    if run is not None and kind != "agent":
        raise ValueError(f"--run applies only to the controller 'agent', not {kind!r}")
    if kind == "pid":
        if gains is not None and Path(gains).is_dir():
            inside = Path(gains) / "gains.json"
            hint = f" (did you mean {str(inside)!r}?)" if inside.is_file() else ""
            raise ValueError(
                f"--gains {str(gains)!r} is a folder: expected a gains.json file, as written "
                f"by `cmpo tune-pid --out FOLDER` into FOLDER/gains.json{hint}"
            )
        return FixedGainPID(None if gains is None else load_gains(gains), config.gains)
    if kind == "smc":
        return SlidingModeController(
            SlidingModeConfig(model_error=model_error), config.trajectory, nominal=smc_model(config)
        )
    if run is None:
        raise ValueError("--controller agent needs --run RUN_DIR, a folder written by `cmpo train`")
    from cmpo.evaluation.agent import load_agent_controller  # the trained-agent plug-in

    return load_agent_controller(Path(run), config.gains)


SPEC_TASK = TrackingConfig()
"""SPEC's task: what :func:`plant_label` names changes against."""


def arm_differences(a: ArmParams, b: ArmParams) -> dict[str, tuple[float, float]]:
    """``{name: (a's value, b's value)}`` of the physical parameters in which two arms differ."""
    return {
        f.name: (getattr(a, f.name), getattr(b, f.name))
        for f in dataclasses.fields(a)
        if getattr(a, f.name) != getattr(b, f.name)
    }


def arm_changes(config: TrackingConfig) -> dict[str, float]:
    """The physical parameters in which ``config``'s plant differs from its variant's."""
    differ = arm_differences(arm_params(config.variant), config.arm)
    return {name: new for name, (_, new) in differ.items()}


def smc_model(config: TrackingConfig) -> ArmParams:
    """The sliding-mode controller's nominal model for ``config``'s plant (SPEC §5).

    The ``basic`` arm, whatever the variant (the variants are what the model gets wrong),
    with the changes that make the plant your own arm: those the model knows.
    """
    return dataclasses.replace(BASIC, **arm_changes(config))


#: Task fields metrics.json records on their own (or that every evaluation sets itself).
_RECORDED_APART = frozenset(
    {"variant", "params", "duration", "tau_min", "tau_max", "disturbance_prob", "gains",
     "sigma", "varsigma", "reward_tail", "observe_integral", "integral"}
)  # fmt: skip


def task_changes(config: TrackingConfig) -> dict[str, Any]:
    """The task's fields that differ from SPEC's and metrics.json has no key of its own for.

    E.g. another reference (``trajectory``), start state, step, disturbance bound or velocity
    weight: recorded under ``task`` so that two evaluations on different tasks never read the
    same. The PID's integral form is the controller's (``loop``).

    >>> task_changes(dataclasses.replace(SPEC_TASK, q0=(0.0, 0.0), duration=6.0))
    {'q0': [0.0, 0.0]}
    """
    changed = {}
    for f in dataclasses.fields(TrackingConfig):
        value = getattr(config, f.name)
        if f.name not in _RECORDED_APART and value != getattr(SPEC_TASK, f.name):
            is_record = dataclasses.is_dataclass(value) and not isinstance(value, type)
            plain = dataclasses.asdict(value) if is_record else value
            changed[f.name] = json.loads(json.dumps(plain))  # tuples as lists, as written
    return changed


def plant_label(config: TrackingConfig, gain_box: bool = True) -> str:
    """``basic``, or e.g. ``basic (payload 0.5, torque limit 80 N·m)`` for your own arm.

    ``gain_box``: whether the controller acts in the gain box (a torque controller, the
    sliding mode, does not: its label never says "own gain box").
    """
    changes = [f"{name} {value:g}" for name, value in arm_changes(config).items()]
    if config.tau_min != -config.tau_max:
        changes.append(f"torque limits [{config.tau_min:g}, {config.tau_max:g}] N·m")
    elif config.tau_max != SPEC_TASK.tau_max:
        changes.append(f"torque limit {config.tau_max:g} N·m")
    if gain_box and config.gains != SPEC_TASK.gains:
        changes.append("own gain box")
    if config.trajectory != SPEC_TASK.trajectory:
        changes.append("own reference")
    return config.variant + (f" ({', '.join(changes)})" if changes else "")


def trajectory_csv(record: EpisodeRecord, with_gains: bool) -> str:
    """``trajectory.csv``: t, q, q_d, e, τ per joint, then commanded τ, d, and gains."""
    header = ["t", "q_1", "q_2", "q_d_1", "q_d_2", "e_1", "e_2", "tau_1", "tau_2"]
    header += ["tau_cmd_1", "tau_cmd_2", "d_1", "d_2"]
    columns = [
        record.t[:, None],
        record.q,
        record.q_des,
        record.error,
        record.torque,
        record.torque_unclipped,
        record.disturbance,
    ]
    if with_gains:
        header += list(ACTION_LABELS)
        columns.append(record.gains)
    table = np.concatenate(columns, axis=1)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows([f"{v:.10g}" for v in row] for row in table)
    return buf.getvalue()


def evaluate(
    controller: Controller,
    config: TrackingConfig,
    seed: int,
    out: Path,
    label: str | None = None,
) -> dict[str, Any]:
    """Run ``controller`` once and write ``metrics.json``, ``trajectory.csv``, ``tracking.png``.

    Returns the metrics dictionary written to ``metrics.json``.

    Raises:
        ValueError: If ``out`` is a file, a training run's folder, an experiment's evaluation
            or a folder holding other files (:func:`check_evaluation_folder`).
    """
    out = Path(out)
    for attribute, accepted in (("name", "a str naming it"), ("mode", "'gains' or 'torque'")):
        value = getattr(controller, attribute, None)
        if not isinstance(value, str) or (attribute == "mode" and value not in ("gains", "torque")):
            raise ValueError(
                f"{type(controller).__name__}.{attribute}={value!r}: a controller needs "
                f"{attribute} = {accepted} (cmpo.evaluation.rollout.Controller)"
            )
    check_evaluation_folder(out)
    out.mkdir(parents=True, exist_ok=True)
    record = rollout(controller, config, seed)
    metrics = to_jsonable(record_metrics(record, config.dt))
    scheduled = controller.mode == "gains" and not isinstance(controller, FixedGainPID)
    run = getattr(controller, "run", None)
    metrics.update(
        controller=controller.name,
        env=config.variant,
        arm=dataclasses.asdict(config.arm),
        torque_limit=config.tau_max,
        gain_ranges=dataclasses.asdict(config.gains),
        seed=seed,
        duration=config.duration,
        disturbance_prob=config.disturbance_prob,
        diverged=record.diverged,
    )
    if config.tau_min != -config.tau_max:  # an asymmetric actuator: both limits
        metrics["torque_limits"] = [config.tau_min, config.tau_max]
    other = task_changes(config)
    if other:
        metrics["task"] = other
    if (config.sigma, config.varsigma, config.reward_tail) != SPEC_REWARD:
        metrics["reward"] = {
            "sigma": config.sigma,
            "varsigma": config.varsigma,
            "tail": config.reward_tail,
        }
    if isinstance(controller, FixedGainPID):
        metrics["gains"] = gains_dict(controller.gains)
    if isinstance(controller, SlidingModeController):
        metrics["model_error"] = controller.config.model_error
        metrics["model"] = dataclasses.asdict(controller.nominal)
    if run is not None:
        metrics["run"] = str(run)
    if loop_options(controller):
        metrics["loop"] = loop_options(controller)  # the controller's own integral form
    atomic_write_json(out / "metrics.json", metrics)
    atomic_write_text(out / "trajectory.csv", trajectory_csv(record, with_gains=scheduled))
    name = label or controller.name
    plot_tracking(
        {name: record},
        out / "tracking.png",
        title=f"{name} on {plant_label(config, controller.mode == 'gains')}, seed {seed}",
    )
    return metrics


def evaluation_config(
    env: str = "basic",
    duration: float = EVALUATION_DURATION,
    disturbance_prob: float = 0.75,
    params: ArmParams | None = None,
    torque_limit: float = 60.0,
    gain_ranges: GainRanges | None = None,
    reward: tuple[float, float, float] = SPEC_REWARD,
    trajectory: SinusoidTrajectory | None = None,
) -> TrackingConfig:
    """The evaluation task ("checkpoint simulation", 30 s by default) on variant ``env``.

    ``params`` replaces the variant's physical parameters (your own arm); ``torque_limit`` is
    Eq. 12's symmetric actuator limit [N·m]; ``gain_ranges`` the gain box (SPEC §2's default);
    ``reward`` the ``(σ, ς, tail)`` of the reward whose sum is the ``return`` metric (SPEC
    §3's by default; a run's ``task.reward_*`` to compare with its periodic evaluations);
    ``trajectory`` the reference (SPEC's by default).
    """
    sigma, varsigma, tail = reward
    if not (math.isfinite(torque_limit) and torque_limit > 0):
        raise ValueError(f"torque_limit={torque_limit!r}: expected a finite number > 0 N·m")
    config = TrackingConfig(
        variant=env,
        params=params,
        duration=duration,
        disturbance_prob=disturbance_prob,
        tau_min=-torque_limit,
        tau_max=torque_limit,
        gains=gain_ranges if gain_ranges is not None else GainRanges(),
        trajectory=trajectory if trajectory is not None else SinusoidTrajectory(),
        sigma=sigma,
        varsigma=varsigma,
        reward_tail=tail,
    )
    check_arm_dynamics(config)
    return config


def check_arm_dynamics(config: TrackingConfig) -> None:
    """Refuse an arm whose dynamics' coefficients (SPEC §1's ``p``) overflow a float.

    Each physical parameter is finite on its own, but e.g. ``l1 = 1e300`` squares to more
    than a float holds: the plant cannot be simulated.
    """
    try:
        finite = all(math.isfinite(v) for v in arm_coefficients(config.arm.p(), config.arm.g))
    except OverflowError:
        finite = False
    if not finite:
        variant = arm_differences(arm_params(config.variant), config.arm)
        given = ", ".join(f"{name} {new:g}" for name, (_, new) in variant.items())
        usual = ", ".join(f"{name} {old:g}" for name, (old, _) in variant.items())
        raise ValueError(
            f"the arm's parameters ({given or config.variant}) overflow its dynamics' "
            "coefficients (SPEC §1's p1..p5, products like m2·l1², must be finite floats): "
            f"expected physically sized values ({config.variant} has {usual or 'them'})"
        )
