"""Run configuration: one frozen dataclass per component, composed into :class:`RunConfig`.

The CLI (``cmpo train``) is generated from these dataclasses and their field docstrings; the
resolved config is written to ``RUN_DIR/config.json``. Presets are plain values
(:data:`PRESETS`).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from cmpo.agents.sac import SACConfig
from cmpo.algorithms import algorithm_names, get_algorithm
from cmpo.control.gains import GainRanges
from cmpo.curiosity.config import CMPOSettings, CuriosityConfig
from cmpo.envs.dynamics import ArmParams
from cmpo.envs.presets import arm_params
from cmpo.envs.reward import SPEC_SIGMA, SPEC_VARSIGMA
from cmpo.envs.trajectory import SinusoidTrajectory
from cmpo.models.adaptation import AdaptationConfig
from cmpo.models.ensemble import EnsembleConfig
from cmpo.models.trainer import TrainerConfig
from cmpo.validation import is_real, is_seed

if TYPE_CHECKING:
    Algo = str
else:  # --algo's choices: the built-in four and any installed package's (cmpo.algorithms)
    Algo = Literal[algorithm_names()]
Preset = Literal["quick", "paper", "pid-start"]


def unread_sections(algo: str) -> frozenset[str]:
    """Config sections ``algo``'s loop never reads.

    Two runs that differ only there compute the same thing (the experiment runner compares
    folders without them; ``cmpo train`` notes such options).

    >>> sorted(unread_sections("mbpo"))
    ['ampo', 'cmpo', 'curiosity']
    """
    return get_algorithm(algo).unread


@dataclass(frozen=True)
class ArmSettings:
    """Your own arm: physical parameters that replace the variant's (SPEC §1's ``ArmParams``).

    Every field left at None keeps the ``--env`` variant's value, so ``--task.arm.payload 0.5``
    is ``basic`` with a 0.5 kg tip mass. ``config.json`` records the fields set (None for the
    others); ``metrics.json`` of an evaluation and ``gains.json`` record the resolved arm.
    """

    m1: float | None = None
    """Mass of link 1 [kg] (None: the variant's; basic 2.6)."""
    m2: float | None = None
    """Mass of link 2 [kg] (None: the variant's; basic 1.74)."""
    l1: float | None = None
    """Length of link 1 [m] (None: the variant's; basic 1.0)."""
    l2: float | None = None
    """Length of link 2 [m] (None: the variant's; basic 1.0)."""
    lc1: float | None = None
    """Joint 1 to link 1's centre of mass [m] (None: the variant's; basic 0.5)."""
    lc2: float | None = None
    """Joint 2 to link 2's centre of mass [m] (None: the variant's; basic 0.5)."""
    I1: float | None = None
    """Inertia of link 1 about its centre of mass [kg m²] (None: the variant's; basic 0.51)."""
    I2: float | None = None
    """Inertia of link 2 about its centre of mass [kg m²] (None: the variant's; basic 0.325)."""
    g: float | None = None
    """Gravitational acceleration [m/s²] (None: the variant's, 9.8)."""
    payload: float | None = None
    """Point mass at the tip of link 2 [kg] (None: the variant's, 0)."""

    def changes(self) -> dict[str, float]:
        """The fields set, by name."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if getattr(self, f.name) is not None
        }

    def params(self, variant: str) -> ArmParams | None:
        """``variant``'s parameters with these changes (validated), or None if there are none."""
        changes = self.changes()
        if not changes:
            return None
        return dataclasses.replace(arm_params(variant), **changes)


@dataclass(frozen=True)
class TaskSettings:
    """How the arm task is posed for training and for the periodic evaluation."""

    disturbance_prob: float = 0.75
    """Probability p_d that a joint is disturbed at a step (SPEC §1)."""
    train_duration: float = 50.0
    """Seconds of one training episode (5000 steps, Section 7.1)."""
    eval_duration: float = 30.0
    """Seconds of the evaluation "checkpoint simulation" (3000 steps, Section 7.1)."""
    eval_seed: int = 10_000
    """Disturbance seed of every evaluation, the same each time so that the curve compares."""
    eval_episodes: int = 5
    """Evaluation episodes on a generic Gymnasium env (the arm: `--task.arm-eval-runs`)."""
    arm_eval_runs: int = 1
    """Runs of the arm's periodic evaluation, on the disturbance seeds `--task.eval-seed`
    and the next ones; their metrics are averaged and `diverged` says whether any run
    diverged. 1 is the paper's one checkpoint simulation; more make the curve and the
    `best/` selection less dependent on one draw of the disturbance (spec-notes §75)."""
    reward_sigma: float = SPEC_SIGMA
    """σ of the arm's reward (Eq. 27, SPEC §3): the error at which a joint's reward is 0."""
    reward_varsigma: float = SPEC_VARSIGMA
    """ς of the arm's reward (Eq. 27, SPEC §3): its steepness; slope at zero error ≈
    (ς/2)·sech²(ςσ/2) per rad."""
    reward_tail: float = 0.0
    """Weight in [0, 1] of a gentle second position term of the arm's reward, with SPEC's
    σ = 0.35 and ς = 2 (0: SPEC's reward). A steep reward (large ς) is flat beyond a few σ;
    the tail keeps a slope there, so that recovering from a large error pays
    (docs/spec-notes.md §70)."""
    action_hold: int = 1
    """Plant steps (10 ms each) that one chosen gain set is held for on the arm: 1 is the
    paper's gains at every control step; k > 1 makes one agent step k plant steps (mean
    reward), in training and evaluation alike. Env steps count agent steps."""

    torque_limit: float = 60.0
    """Actuator limit of Eq. 12 [N·m]: every joint's torque is clipped to ±`--task.torque-limit`."""
    arm: ArmSettings = field(default_factory=ArmSettings)
    """Physical parameters replacing the variant's (your own arm); unset ones keep it."""
    gain_ranges: GainRanges = field(default_factory=GainRanges)
    """The gain box of the action (SPEC §2): per gain, joint 1's then joint 2's (low, high)."""
    trajectory: SinusoidTrajectory = field(default_factory=SinusoidTrajectory)
    """The reference the arm tracks in training and evaluation: per joint
    `offset + amplitude · sin(frequency · t + phase)` (SPEC's `q_d = (sin t, cos t)` by
    default; your own task)."""

    agent_inputs: Literal["observation", "errors"] = "observation"
    """What the agent's networks (and a world model) see on the arm: SPEC's observation
    `(q, q_d, q̇, q̇_d)`, or that with the tracking errors `e, ė` appended on a symmetric
    log scale (a function of the observation; the task is unchanged)."""
    pid_integral: Literal["trapezoid", "bumpless"] = "trapezoid"
    """The PID's integral term on the arm: SPEC §2's `Ki·I` with `I = ∫e` (`trapezoid`),
    or `bumpless`, the integral of `Ki·e`, so that a scheduled `Ki` changes how fast the
    integral torque moves but never makes it jump (the same torque for constant gains;
    docs/spec-notes.md §69)."""
    train_start: Literal["spec", "trajectory"] = "spec"
    """Where the arm's training episodes start: SPEC §1's `q(0) = (−0.5, −0.5)`, `q̇(0) = 0`
    (`spec`), or on the desired trajectory, `q(0) = q_d(0)`, `q̇(0) = q̇_d(0)`
    (`trajectory`: no start-up transient, so the return counts steady tracking only).
    Evaluations always start at SPEC's state (docs/spec-notes.md §77)."""
    observe_integral: bool = False
    """Append the PID's integral `(I1, I2)` to the arm's observation (off: SPEC §2's 8
    entries; with `--task.pid-integral bumpless` the integral torque `∫Ki·e` over 60 N·m). It is
    plant state that the observation leaves out, so with it on the agent sees what its `Ki`
    multiplies (docs/spec-notes.md §68); with `--task.agent-inputs errors` the agent gets it on a
    symmetric log scale."""

    def __post_init__(self) -> None:
        _check(self, "eval_seed", is_seed(self.eval_seed), "an integer in [0, 2**32)")
        _check(self, "disturbance_prob", 0.0 <= self.disturbance_prob <= 1.0, "in [0, 1]")
        _check(self, "train_duration", self.train_duration > 0, "> 0 seconds")
        _check(self, "eval_duration", self.eval_duration > 5.0, "> 5 s (metrics skip 5 s)")
        _check(self, "eval_episodes", self.eval_episodes >= 1, ">= 1")
        _check(self, "arm_eval_runs", self.arm_eval_runs >= 1, "an integer >= 1")
        _check(self, "reward_sigma", self.reward_sigma > 0, "> 0 rad")
        _check(self, "reward_varsigma", self.reward_varsigma > 0, "> 0 per rad")
        _check(self, "reward_tail", 0.0 <= self.reward_tail <= 1.0, "in [0, 1]")
        _check(self, "action_hold", self.action_hold >= 1, "an integer >= 1")
        _check(
            self, "torque_limit", math.isfinite(self.torque_limit) and self.torque_limit > 0,
            "a finite number > 0 N·m",
        )  # fmt: skip
        _check(
            self, "agent_inputs", self.agent_inputs in ("observation", "errors"),
            "'observation' or 'errors'",
        )  # fmt: skip
        _check(
            self, "train_start", self.train_start in ("spec", "trajectory"),
            "'spec' or 'trajectory'",
        )  # fmt: skip
        _check(self, "observe_integral", isinstance(self.observe_integral, bool), "true or false")
        _check(
            self, "pid_integral", self.pid_integral in ("trapezoid", "bumpless"),
            "'trapezoid' or 'bumpless'",
        )  # fmt: skip


@dataclass(frozen=True)
class TrainSettings:
    """The training schedule shared by every algorithm."""

    learning_starts: int = 1000
    """Env steps of warm-up actions (see `--train.warmup`) before the first gradient step."""
    warmup: Literal["uniform", "policy"] = "uniform"
    """Where the warm-up's actions come from: uniformly random in the box (SAC's and MBPO's
    reference), or samples of the untrained stochastic actor, which with `--train.init-policy pid`
    gathers its data around the tuned PID's gains (spec-notes §74)."""
    updates_per_step: int = 1
    """Agent gradient steps per env step (the update-to-data ratio) of SAC; the model-based
    loops (MBPO, AMPO, CMPO) read `--mbpo.updates-per-step` instead."""
    eval_every: int = 2500
    """Env steps between periodic evaluations (one more runs at the end)."""
    buffer_size: int = 1_000_000
    """Capacity of the real-data replay buffer."""
    checkpoint_every: int = 1
    """Episodes between checkpoints at episode ends (and see `--train.checkpoint-every-steps`)."""
    checkpoint_every_steps: int = 0
    """Also checkpoint every this many env steps (0: only at episode ends), inside an episode
    with the arm's state, so that a run killed mid-episode, or one shorter than an episode,
    resumes where it was. Arm variants only (a Gymnasium env's state cannot be saved)."""
    keep_checkpoints: int = 2
    """Checkpoints kept on disk (the newest ones)."""
    init_policy: Literal["random", "pid"] = "random"
    """Where the actor starts on the arm: its random init, or the shipped tuned PID's gains
    (every action component clipped to ±`--train.init-policy-bound`, spec-notes §72) in every
    state."""
    init_policy_bound: float = 0.95
    """How far inside the box `--train.init-policy pid` puts the PID's action, in (0, 1): tanh
    reaches the box's corner, where four of the PID's gains sit, only at infinity. Constant
    gains track at 2.09 mrad at 0.95, 1.80 at 0.999 (the corner 1.79; spec-notes §72). The
    temperature pulls the actor off the corner by `2 α tanh(u)`: to keep it there, make α
    small (`--sac.init-alpha` 1e-5 and a target entropy of about −60 on the arm)."""
    keep_best: bool = True
    """Keep the policy of the periodic evaluation with the highest return in `RUN_DIR/best/`,
    a folder `cmpo evaluate --controller agent --run RUN_DIR/best` reads (Stable-Baselines3's
    `EvalCallback` best model). It only writes files: training is the same either way."""
    progress: bool = True
    """Show a progress bar on a terminal (never off a TTY)."""
    divergence: Literal["absorbing", "terminal"] = "absorbing"
    """How a diverged arm step is learned from: absorbing stores the reward's lower bound as if
    it lasted forever, r_min/(1-γ), so that diverging never beats tracking badly; terminal stores
    the env's reward (the lower bound once, no bootstrap)."""

    def __post_init__(self) -> None:
        _check(self, "learning_starts", self.learning_starts >= 0, ">= 0")
        _check(self, "updates_per_step", self.updates_per_step >= 0, ">= 0")
        _check(self, "eval_every", self.eval_every >= 1, ">= 1")
        _check(
            self, "init_policy_bound",
            is_real(self.init_policy_bound) and 0.0 < self.init_policy_bound < 1.0,
            "a number in (0, 1)",
        )  # fmt: skip
        _check(self, "buffer_size", self.buffer_size >= 1, ">= 1")
        _check(self, "checkpoint_every", self.checkpoint_every >= 1, ">= 1")
        _check(
            self, "checkpoint_every_steps", self.checkpoint_every_steps >= 0,
            ">= 0 (0: only at episode ends)",
        )  # fmt: skip
        _check(self, "keep_checkpoints", self.keep_checkpoints >= 1, ">= 1")
        _check(self, "keep_best", isinstance(self.keep_best, bool), "true or false")
        _check(self, "init_policy", self.init_policy in ("random", "pid"), "'random' or 'pid'")
        _check(self, "warmup", self.warmup in ("uniform", "policy"), "'uniform' or 'policy'")
        _check(
            self,
            "divergence",
            self.divergence in ("absorbing", "terminal"),
            "'absorbing' or 'terminal'",
        )


@dataclass(frozen=True)
class MBPOSettings:
    """MBPO's model schedule (Janner et al. 2019; SPEC §6 where it gives a value)."""

    model_train_freq: int = 250
    """Env steps between world-model retrains (warm started)."""
    rollout_batch_size: int = 1000
    """Real start states of each round of branched rollouts."""
    rollout_schedule: tuple[int, int, int, int] = (5_000, 15_000, 1, 5)
    """Rollout length k: (start step, end step, k at start, k at end), linear in between."""
    retain_rollouts: int = 20
    """Rounds of rollouts the model buffer keeps (the last ones, whatever their length k),
    across retrains (SPEC §6: retain-epochs)."""
    real_ratio: float = 0.05
    """Share of real transitions in every agent batch of MBPO and AMPO; CMPO's share is ξ
    (`--cmpo.xi-init`, then Eq. 26)."""
    updates_per_step: int = 5
    """Agent gradient steps per env step once model data exist (MBPO uses 20), for MBPO,
    AMPO and CMPO (SAC reads `--train.updates-per-step`)."""
    propagation: Literal["ts1", "member", "mean"] = "ts1"
    """How rollouts pick members: a random elite per sample per step (TS1), one member, or the
    elite mean."""
    model_noise: bool = True
    """Sample the model's Gaussian (True) or roll out its mean."""

    def __post_init__(self) -> None:
        _check(self, "model_train_freq", self.model_train_freq >= 1, ">= 1")
        _check(self, "rollout_batch_size", self.rollout_batch_size >= 1, ">= 1")
        start, end, low, high = self.rollout_schedule
        _check(
            self,
            "rollout_schedule",
            0 <= start <= end and 1 <= low and 1 <= high,
            "(start <= end, k_min >= 1, k_max >= 1)",
        )
        _check(self, "retain_rollouts", self.retain_rollouts >= 1, ">= 1")
        _check(self, "real_ratio", 0.0 <= self.real_ratio <= 1.0, "in [0, 1]")
        _check(self, "updates_per_step", self.updates_per_step >= 0, ">= 0")

    @property
    def model_buffer_size(self) -> int:
        """Capacity that holds ``retain_rollouts`` rounds of the longest rollouts.

        The model buffer keeps exactly the last ``retain_rollouts`` rounds (SPEC §6): while
        rollouts are shorter, fewer rows than this (``WorldModel.rounds``).
        """
        return self.rollout_batch_size * max(self.rollout_schedule[2:]) * self.retain_rollouts


@dataclass(frozen=True)
class RunConfig:
    """Everything that defines a training run."""

    algo: Algo = "sac"
    """Algorithm: sac, mbpo, ampo, cmpo, or one an installed package registers (entry-point
    group cmpo.algorithms)."""
    env: str = "basic"
    """Arm variant (basic, small-change, large-change) or a Gymnasium id with a Box action
    space (e.g. Pendulum-v1)."""
    seed: int | None = 0
    """Seeds the env, numpy, torch and every sampler (`--seed None`: draw one, in config.json)."""
    preset: Preset = "quick"
    """The preset this config was built from, recorded in config.json: quick (fits a 2-core
    laptop), paper, or pid-start (quick's budget, started at the tuned PID). A label: the
    fields are what a run uses; `--preset` (or `preset_config(name)` in Python) sets both,
    and `RunConfig()` itself is quick's config."""
    total_steps: int = 20_000
    """Env steps of training."""
    init_from: str | None = None
    """Run folder whose trained networks start this run (fine-tuning, Fig. 6 and 7B)."""
    task: TaskSettings = field(default_factory=TaskSettings)
    train: TrainSettings = field(default_factory=TrainSettings)
    sac: SACConfig = field(default_factory=SACConfig)
    mbpo: MBPOSettings = field(default_factory=lambda: QUICK_MBPO)
    model: EnsembleConfig = field(default_factory=lambda: QUICK_MODEL)
    model_trainer: TrainerConfig = field(default_factory=lambda: QUICK_MODEL_TRAINER)
    curiosity: CuriosityConfig = field(default_factory=CuriosityConfig)
    cmpo: CMPOSettings = field(default_factory=CMPOSettings)
    ampo: AdaptationConfig = field(default_factory=AdaptationConfig)

    def __post_init__(self) -> None:
        names = algorithm_names()
        _check(self, "algo", self.algo in names, f"one of {', '.join(names)}")
        _check(self, "preset", self.preset in PRESETS, f"one of {', '.join(PRESETS)}")
        _check(
            self, "seed", self.seed is None or is_seed(self.seed),
            "an integer in [0, 2**32) (or None: draw one)",
        )  # fmt: skip
        _check(
            self, "total_steps", 1 <= self.total_steps <= MAX_TOTAL_STEPS,
            f"an integer from 1 to {MAX_TOTAL_STEPS:_} (checkpoint folders are named by the "
            "env step in nine digits)",
        )  # fmt: skip
        if self.train.init_policy == "pid":
            clash = [
                f"{name}={value!r}"
                for name, value in (
                    ("env", None if self.is_arm else self.env),
                    ("init_from", self.init_from),
                    ("sac.init_action", self.sac.init_action),
                )
                if value is not None
            ]
            if clash:
                source = " (set by --preset pid-start)" if self.preset == "pid-start" else ""
                raise ValueError(
                    f"train.init_policy='pid'{source} starts the actor at the arm's tuned PID; "
                    f"it cannot go with {', '.join(clash)}: it needs an arm variant (basic, "
                    "small-change, large-change), no init_from and no sac.init_action; or add "
                    "--train.init-policy random"
                )
        # The periodic evaluation uses the seeds eval_seed … eval_seed + n − 1.
        runs = "arm_eval_runs" if self.is_arm else "eval_episodes"
        last = self.task.eval_seed + getattr(self.task, runs) - 1
        if not is_seed(last):
            raise ValueError(
                f"task.eval_seed={self.task.eval_seed} with task.{runs}="
                f"{getattr(self.task, runs)}: the evaluations would use the seeds up to {last}; "
                "expected every seed in [0, 2**32)"
            )
        if self.train.checkpoint_every_steps and not self.is_arm:
            raise ValueError(
                f"train.checkpoint_every_steps={self.train.checkpoint_every_steps}: checkpoints"
                f" inside an episode save the arm's state, and env={self.env!r} is a Gymnasium"
                " id; expected 0 (checkpoints at episode ends) for it"
            )
        if self.is_arm:
            self.task.arm.params(self.env)  # raises on a bad value, before any run folder
        else:
            arm_options = [
                f"task.{name}={value!r}"
                for name, value, default in (
                    ("arm", self.task.arm.changes(), {}),
                    ("torque_limit", self.task.torque_limit, TaskSettings().torque_limit),
                    ("gain_ranges", self.task.gain_ranges, GainRanges()),
                    ("trajectory", self.task.trajectory, SinusoidTrajectory()),
                )
                if value != default
            ]
            if arm_options:
                raise ValueError(
                    f"{', '.join(arm_options)}: options of the arm task, but env={self.env!r} "
                    "is a Gymnasium id; they apply only to the arm variants"
                )

    @property
    def is_arm(self) -> bool:
        """Whether ``env`` names an arm variant (else a Gymnasium id)."""
        from cmpo.envs.presets import VARIANTS

        return self.env in VARIANTS


#: The most env steps of a run: ``ckpt-<env_steps:09d>`` names sort by step up to it.
MAX_TOTAL_STEPS = 10**9 - 1


def _check(obj: object, name: str, ok: bool, accepted: str) -> None:
    value = getattr(obj, name)
    if isinstance(value, float) and not math.isfinite(value):
        ok = False
    if not ok:
        raise ValueError(f"{type(obj).__name__}.{name}={value!r}: expected {accepted}")


#: The quick preset's world-model schedule (docs/spec-notes.md §23): RunConfig's defaults for
#: its world-model sections, whose classes default to SPEC §6's reference (paper_preset), so
#: that RunConfig() is the quick preset.
QUICK_MBPO: MBPOSettings = MBPOSettings(model_train_freq=500, updates_per_step=3)
QUICK_MODEL: EnsembleConfig = EnsembleConfig(hidden_sizes=(128, 128, 128))
QUICK_MODEL_TRAINER: TrainerConfig = TrainerConfig(max_epochs=10)


def quick_preset() -> RunConfig:
    """Fits this 2-core machine: 20k env steps (4 training episodes of 50 s).

    The model-based algorithms get a lighter world-model schedule than MBPO's reference
    (SPEC.md section 6 keeps that for ``paper``) so that a run takes well under 30 minutes on
    one core: 3 x 128 members, at most 10 warm-started epochs per retrain every 500 env steps,
    and 3 agent updates per env step. Measured in BENCHMARKS.md; docs/spec-notes.md records it.
    """
    return RunConfig(preset="quick")  # RunConfig's defaults are quick's


def paper_preset() -> RunConfig:
    """The paper's durations (50 s episodes, 30 s evaluations) and a long budget.

    The paper's Appendix B with its budgets is not available; 100 training episodes
    (500k env steps) is our choice, recorded in docs/spec-notes.md.
    """
    return RunConfig(
        preset="paper",
        total_steps=500_000,
        train=TrainSettings(eval_every=5000),
        mbpo=MBPOSettings(),  # SPEC §6's reference world model and schedule
        model=EnsembleConfig(),
        model_trainer=TrainerConfig(),
    )


def pid_start_preset() -> RunConfig:
    """Quick's budget from the arm's tuned PID, with the options under which learners beat it.

    None of them is the paper's (BENCHMARKS.md, sessions 15-19). On top of
    :func:`quick_preset`: the actor starts at the PID's gains, each action component at most
    0.999 of the box (``train.init_policy``, spec-notes §72), and warms up on its own samples;
    a fixed temperature of 1e-5; the agent observes the tracking errors and their integral;
    the steep reward with a gentle tail (sigma 0.02, varsigma 100, tail 0.1); CMPO's real
    share capped at 0.95; one agent update per env step for the model-based algorithms, as
    for SAC. Gains change every control step with SPEC's integral (the defaults). For the arm
    variants only (the PID start needs the arm).
    """
    quick = quick_preset()
    replace = dataclasses.replace
    return replace(
        quick,
        preset="pid-start",
        task=replace(
            quick.task,
            agent_inputs="errors",
            observe_integral=True,
            reward_sigma=0.02,
            reward_varsigma=100.0,
            reward_tail=0.1,
        ),
        train=replace(quick.train, init_policy="pid", init_policy_bound=0.999, warmup="policy"),
        sac=replace(quick.sac, learn_alpha=False, init_alpha=1e-5),
        mbpo=replace(quick.mbpo, updates_per_step=1),
        cmpo=replace(quick.cmpo, xi_max=0.95),
    )


PRESETS = {"quick": quick_preset, "paper": paper_preset, "pid-start": pid_start_preset}


def preset_config(name: str) -> RunConfig:
    """The :class:`RunConfig` of a named preset."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}: expected one of {', '.join(PRESETS)}")
    return PRESETS[name]()


def to_dict(config: Any) -> dict[str, Any]:
    """A dataclass as JSON-ready plain data."""
    return dataclasses.asdict(config)


def dict_differences(
    a: Any, b: Any, skip: Callable[[str], bool] = lambda key: False
) -> list[tuple[str, Any, Any]]:
    """``(dotted key, a's value, b's value)`` wherever two :func:`to_dict` dicts differ.

    Lists and tuples compare by their items, at any depth (a config read back from JSON
    holds lists);
    ``skip(key)`` leaves a key, and everything under it, out.

    >>> dict_differences({"sac": {"gamma": 0.99, "hidden_sizes": (8,)}},
    ...                  {"sac": {"gamma": 0.9, "hidden_sizes": [8]}})
    [('sac.gamma', 0.99, 0.9)]
    """

    def walk(x: Any, y: Any, prefix: str) -> list[tuple[str, Any, Any]]:
        if isinstance(x, dict) and isinstance(y, dict):
            out: list[tuple[str, Any, Any]] = []
            for key in sorted(set(x) | set(y), key=str):
                name = f"{prefix}{key}"
                if not skip(name):
                    out += walk(x.get(key), y.get(key), f"{name}.")
            return out
        return [] if _as_lists(x) == _as_lists(y) else [(prefix.rstrip("."), x, y)]

    return walk(a, b, "")


def _as_lists(value: Any) -> Any:
    """Tuples as lists, at any depth (what a JSON round trip makes of them)."""
    if isinstance(value, list | tuple):
        return [_as_lists(v) for v in value]
    return value


def from_dict(cls: type[Any], data: Any, where: str = "config") -> Any:
    """Rebuild a (nested) frozen dataclass from :func:`to_dict`'s output, validating it."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected an object, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {unknown}; expected {sorted(names)}")
    kwargs = {}
    for name, value in data.items():
        kwargs[name] = coerce(hints[name], value, f"{where}.{name}")
    return cls(**kwargs)


def coerce(hint: Any, value: Any, where: str) -> Any:
    """``value`` as the type ``hint`` of the field named by ``where``, or a clear ValueError.

    The one coercer of config values, for a saved ``config.json`` (:func:`from_dict`) and for
    overrides (``cmpo.experiments.spec``): nested dataclasses from objects, ints for floats,
    lists for tuples (nested pairs also given flat, as on the command line: ``(10, 3000, 5,
    1500)`` for ``((10, 3000), (5, 1500))``), Literal choices checked, and no bool taken for a
    number or a number for a bool.

    >>> coerce(tuple[tuple[float, float], tuple[float, float]], [10, 3000, 5, 1500], "kp")
    ((10.0, 3000.0), (5.0, 1500.0))
    """
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return from_dict(hint, value, where)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in typing.get_args(hint):
            return None
        inner = [a for a in typing.get_args(hint) if a is not type(None)]
        return coerce(inner[0], value, where)
    if hint is Algo:  # the names now: also one registered in this process since import
        if value not in algorithm_names():
            raise ValueError(
                f"{where}={value!r}: expected one of {list(algorithm_names())} (an algorithm "
                "of another package is known only while that package is installed: its "
                "entry point in the group cmpo.algorithms)"
            )
        return value
    if origin is Literal:
        choices = typing.get_args(hint)
        if value not in choices:
            raise ValueError(f"{where}={value!r}: expected one of {list(choices)}")
        return value
    if origin is tuple:
        return _coerce_tuple(hint, value, where)
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}={value!r}: expected True or False")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}={value!r}: expected an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{where}={value!r}: expected a number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}={value!r}: expected a string")
        return value
    return value


def _coerce_tuple(hint: Any, value: Any, where: str) -> tuple[Any, ...]:
    if not isinstance(value, tuple | list):
        value = (value,)
    args = typing.get_args(hint)
    if not args or (len(args) == 2 and args[1] is Ellipsis):
        item = args[0] if args else Any
        return tuple(coerce(item, v, where) for v in value)
    maybe = [_flat_size(a) for a in args]
    sizes = [n for n in maybe if n is not None]
    flat = sum(sizes) if len(sizes) == len(args) else None
    shape = f"{len(args)} values"
    if flat is not None and flat != len(args):
        shape = f"{len(args)} groups of values, or {flat} numbers"
    given = value
    if len(value) != len(args):  # nested pairs given flat, as on the command line
        if flat != len(value):
            raise ValueError(f"{where}={given!r}: expected {shape}")
        starts = [sum(sizes[:i]) for i in range(len(sizes))]
        value = [
            value[i] if n == 1 else tuple(value[i : i + n])
            for i, n in zip(starts, sizes, strict=True)
        ]
    try:
        return tuple(coerce(a, v, where) for a, v in zip(args, value, strict=True))
    except ValueError as err:
        raise ValueError(f"{where}={given!r}: expected {shape} ({err})") from None


def _flat_size(hint: Any) -> int | None:
    """Numbers in a fixed-length (nested) tuple type; 1 for a scalar; None if unbounded."""
    if typing.get_origin(hint) is not tuple:
        return 1
    args = typing.get_args(hint)
    if not args or (len(args) == 2 and args[1] is Ellipsis):
        return None
    sizes = [_flat_size(a) for a in args]
    known = [n for n in sizes if n is not None]
    return sum(known) if len(known) == len(sizes) else None
