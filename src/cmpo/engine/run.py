"""A run folder and the services every algorithm loop uses.

Envs, agent, evaluation, checkpoints, progress and the final summary.

Layout of ``RUN_DIR``: ``config.json`` (the resolved :class:`RunConfig`), ``metrics.csv``,
``eval.csv`` (and other namespaces' CSVs), ``tb/`` (TensorBoard events), ``checkpoint/``,
``best/`` (the policy of the best periodic evaluation, a run folder of its own that only
evaluates), and, once finished, ``agent.pt`` and ``summary.json``. Which names a run writes,
and when ``--overwrite`` may replace a folder: :mod:`cmpo.engine.run_folder`.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import platform
import secrets
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

from cmpo.agents.sac import SAC, policy_state
from cmpo.control.fixed_pid import default_gains
from cmpo.control.gains import gains_to_action
from cmpo.engine.checkpoint import (
    Checkpoint,
    CheckpointError,
    latest_checkpoint,
    load_checkpoint,
    load_tensors,
    remove_debris,
    save_checkpoint,
    save_tensors,
)
from cmpo.engine.config import RunConfig, TaskSettings, dict_differences, from_dict, to_dict
from cmpo.engine.logger import Logger
from cmpo.engine.run_folder import RunError, check_out_folder, written_by_a_run
from cmpo.envs.config import TrackingConfig
from cmpo.envs.errors import ErrorsController, TrackingErrors
from cmpo.envs.hold import ActionHold, HeldController
from cmpo.envs.tracking_env import ManipulatorTrackingEnv
from cmpo.evaluation.metrics import flat_metrics, mean_metrics, record_metrics
from cmpo.evaluation.rollout import LoopOptions, rollout
from cmpo.io import atomic_write, atomic_write_json, atomic_write_text
from cmpo.provenance import code_version
from cmpo.replay import ReplayBuffer

Policy = Callable[[np.ndarray], np.ndarray]


#: What every checkpoint's ``state.json`` of a run holds (see :meth:`Run.save`).
RUN_STATE_KEYS = ("env_steps", "episode", "next_eval", "wall_time", "rng", "rows")


def arm_task(config: RunConfig, evaluation: bool = False) -> TrackingConfig:
    """The arm task of ``config`` (its training or its evaluation episode)."""
    task = config.task
    arm = TrackingConfig(
        variant=config.env,
        params=task.arm.params(config.env),
        tau_min=-task.torque_limit,
        tau_max=task.torque_limit,
        gains=task.gain_ranges,
        trajectory=task.trajectory,
        duration=task.eval_duration if evaluation else task.train_duration,
        disturbance_prob=task.disturbance_prob,
        sigma=task.reward_sigma,
        varsigma=task.reward_varsigma,
        reward_tail=task.reward_tail,
        observe_integral=task.observe_integral,
        integral=task.pid_integral,
    )
    if task.train_start == "trajectory" and not evaluation:
        arm = arm.started_on_trajectory()
    return arm


def worst_eval_return(config: RunConfig) -> float | None:
    """The lowest return the periodic evaluation can score on the arm.

    Every step at the reward's lower bound; None for a Gymnasium env, whose bound is unknown.
    Analyses score a diverged evaluation with it (docs/spec-notes.md §60): its own return
    stops at the divergence and can exceed a poor but complete run's.
    """
    if not config.is_arm:
        return None
    task = arm_task(config, evaluation=True)
    return task.reward_lower_bound * task.episode_steps


def make_env(config: RunConfig, evaluation: bool = False) -> gym.Env[Any, Any]:
    """The training (or evaluation) env of ``config``: an arm variant or a Gymnasium id."""
    if config.is_arm:
        task = config.task
        arm = ManipulatorTrackingEnv(arm_task(config, evaluation))
        # The evaluation env stays a plain arm: evaluation wraps the policy instead
        # (`arm_controller`), so that `rollout` records every plant step.
        if evaluation:
            return arm
        env: gym.Env[Any, Any] = arm
        if task.agent_inputs == "errors":
            env = TrackingErrors(env)
        return env if task.action_hold == 1 else ActionHold(env, task.action_hold)
    try:
        env = gym.make(config.env)
    except gym.error.Error as err:
        raise RunError(
            f"env {config.env!r} is neither an arm variant (basic, small-change, large-change) "
            f"nor a Gymnasium id: {err}"
        ) from None
    if not isinstance(env.action_space, gym.spaces.Box):
        raise RunError(f"env {config.env!r} has action space {env.action_space}: expected a Box")
    return env


def arm_controller(controller: Any, config: RunConfig) -> Any:
    """An agent's evaluation controller on the plain arm, as the run trained it.

    Adds the PID's integral form and its observation (``task.pid_integral``,
    ``task.observe_integral``: :func:`rollout` then runs the loop with them), the
    tracking-error inputs (``task.agent_inputs``) and the gain hold (``task.action_hold``)
    that the training env had.
    """
    task = config.task
    spec = TaskSettings()
    if (task.pid_integral, task.observe_integral) != (spec.pid_integral, spec.observe_integral):
        controller = LoopOptions(
            controller, integral=task.pid_integral, observe_integral=task.observe_integral
        )
    if task.agent_inputs == "errors":
        controller = ErrorsController(controller)
    return controller if task.action_hold == 1 else HeldController(controller, task.action_hold)


def pid_start_action(config: RunConfig) -> tuple[float, ...]:
    """The shipped tuned PID's gains as an action of ``config``'s gain box.

    Each component is clipped to ``±train.init_policy_bound`` (tanh reaches ±1 only at
    infinity).
    """
    box = config.task.gain_ranges
    gains = np.clip(default_gains(), box.low, box.high)
    bound = config.train.init_policy_bound
    action = np.clip(gains_to_action(gains, box), -bound, bound)
    return tuple(float(a) for a in action)


def build_agent(config: RunConfig, env: gym.Env[Any, Any]) -> SAC:
    """A fresh SAC agent for ``env``, seeded by the run's seed (at the PID with init_policy)."""
    assert config.seed is not None
    sac = config.sac
    if config.train.init_policy == "pid":
        sac = dataclasses.replace(sac, init_action=pid_start_action(config))
    return SAC(env.observation_space, env.action_space, sac, seed=config.seed)


def read_config(folder: Path) -> RunConfig:
    """The :class:`RunConfig` of a run folder, with clear errors."""
    path = folder / "config.json"
    if folder.exists() and not folder.is_dir():
        raise RunError(f"run folder {str(folder)!r} is a file, not a folder")
    if not folder.is_dir():
        raise RunError(f"run folder {str(folder)!r} does not exist")
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        run = _run_of_checkpoint(folder)
        hint = (
            f"; it lies in the checkpoints of the run {str(run)!r}: give that folder (a run that "
            "has not finished is read from its latest checkpoint)"
            if run is not None
            else ""
        )
        raise RunError(
            f"{str(folder)!r} is not a run folder: it has no config.json{hint}"
        ) from None
    except json.JSONDecodeError as err:
        raise RunError(f"{path} is corrupted: {err}") from None
    try:
        config = from_dict(RunConfig, data)
    except (ValueError, TypeError) as err:
        raise RunError(f"{path} does not hold a valid run config: {err}") from None
    if config.seed is None:
        raise RunError(f"{path} has no resolved seed")
    return config


def _run_of_checkpoint(folder: Path) -> Path | None:
    """The run folder above ``folder`` if it is a run's ``checkpoint/`` or one of its ckpts."""
    for run, below in ((folder.parent, folder), (folder.parent.parent, folder.parent)):
        if below.name == "checkpoint" and (run / "config.json").is_file():
            return run
    return None


def trained_agent_state(folder: Path) -> dict[str, Any]:
    """The agent's state dict of a run: ``agent.pt`` if finished, else the latest checkpoint."""
    final = folder / "agent.pt"
    if final.exists():
        try:
            return load_tensors(final)
        except CheckpointError as err:
            raise RunError(str(err)) from None
    path = latest_checkpoint(folder / "checkpoint")
    if path is None:
        raise RunError(f"run {str(folder)!r} has no trained agent yet (no checkpoint)")
    tensors = load_checkpoint(path).tensors
    if "agent" not in tensors:
        raise RunError(f"checkpoint {path} holds no agent state: it is damaged")
    return tensors["agent"]


def export_policy(folder: str | Path, dest: str | Path, note: str = "") -> Path:
    """Copy a finished run's trained policy into ``dest``, a run folder that only evaluates.

    ``dest`` gets the run's ``config.json``, ``summary.json``, ``eval.csv`` (and
    ``curiosity.csv`` when there is one), an ``agent.pt`` without optimiser states
    (:func:`~cmpo.agents.sac.policy_state`) and ``SOURCE.md`` saying where it came from.
    ``load_agent(dest)``, ``cmpo evaluate --controller agent --run DEST`` and ``--init-from
    DEST`` work on it; ``--resume`` does not (it has no checkpoint).
    """
    folder, dest = Path(folder), Path(dest)
    read_config(folder)  # a clear error for a folder that is not a run
    if not (folder / "summary.json").is_file():
        raise RunError(f"run {str(folder)!r} has not finished (no summary.json): nothing to export")
    state = policy_state(trained_agent_state(folder))
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("config.json", "summary.json", "eval.csv", "curiosity.csv"):
        if (folder / name).is_file():
            atomic_write(dest / name, functools.partial(shutil.copyfile, folder / name))
        else:  # an earlier export's file would be taken for this run's
            (dest / name).unlink(missing_ok=True)
    _write_agent(dest, state)
    summary = json.loads((folder / "summary.json").read_text())
    text = (
        f"# Exported policy\n\nFrom run folder `{folder}` ({summary.get('algo')} on "
        f"{summary.get('env')}, seed {summary.get('seed')}, {summary.get('env_steps')} env steps, "
        f"finished {summary.get('finished_at')}); `config.json` is its full configuration.\n"
    )
    atomic_write_text(dest / "SOURCE.md", text + ("\n" + note.strip() + "\n" if note else ""))
    return dest


def _write_agent(folder: Path, state: dict[str, Any]) -> None:
    """``folder/agent.pt``, written atomically."""
    atomic_write(folder / "agent.pt", functools.partial(save_tensors, state))


def check_start(config: RunConfig, replacing: Path | None = None) -> None:
    """Raise now what would make a new run of ``config`` fail before its first env step.

    The source run of ``init_from`` (it must be a run folder, act in this run's gain box
    with the same PID loop, have an agent that loads and whose networks fit this env, and
    must not be ``replacing``, the folder ``--overwrite`` is about to delete, or lie inside
    it), CMPO's ``cmpo.learner`` (it must import), the env, and the agent itself (e.g. the
    length of ``sac.init_action``).
    :meth:`Run.start` calls it before it deletes or creates anything. It builds throwaway
    envs and agents only; the run's own generators are seeded later, so training is the same.
    """
    if config.init_from is not None:
        source = Path(config.init_from)
        if replacing is not None:
            inside = replacing.resolve()
            if source.resolve() == inside or inside in source.resolve().parents:
                raise RunError(
                    f"--init-from {config.init_from} lies in {str(replacing)!r}, the folder that "
                    "--overwrite would delete: a run cannot start from the run it replaces; "
                    "copy the source elsewhere (or export it) first"
                )
        theirs_config = read_config(source)
        if theirs_config.task.gain_ranges != config.task.gain_ranges:
            raise RunError(
                f"--init-from {config.init_from}: its agent acts in the gain box "
                f"{theirs_config.task.gain_ranges}, this run's is {config.task.gain_ranges}; an "
                "agent's actions mean gains only in its own box"
            )
        for name in ("pid_integral", "observe_integral"):
            theirs, ours = getattr(theirs_config.task, name), getattr(config.task, name)
            if theirs != ours:
                raise RunError(
                    f"--init-from {config.init_from}: its agent was trained with "
                    f"task.{name}={theirs!r}, this run has {ours!r}; its policy means the "
                    "same only in the loop it learned (docs/spec-notes.md §68, §69)"
                )
    if config.algo == "cmpo":  # a learner that does not import fails here, not in the loop
        from cmpo.curiosity.learner import import_learner

        try:
            import_learner(config.cmpo.learner)
        except ValueError as err:
            raise RunError(str(err)) from None
    env = make_env(config)  # a wrong --env fails here
    try:
        if config.seed is None:
            config = _replace(config, seed=0)
        agent = build_agent(config, env)
        if config.init_from is not None:
            start_from(agent, Path(config.init_from))
    finally:
        env.close()


def start_from(agent: SAC, source: Path) -> None:
    """Put the trained networks and temperature of run ``source`` into ``agent`` (fine-tuning).

    The optimiser moments stay ``agent``'s own (fresh).
    """
    try:
        _, trained = load_agent(source)
    except ValueError as err:  # RunError, CheckpointError: a missing or damaged agent
        raise RunError(f"--init-from {source}: {err}") from None
    theirs, ours = (trained.obs_dim, trained.action_dim), (agent.obs_dim, agent.action_dim)
    if theirs != ours:
        raise RunError(
            f"--init-from {source}: networks do not fit this env: its agent has observations "
            f"of size {theirs[0]} and actions of size {theirs[1]}, this run's env {ours[0]} and "
            f"{ours[1]} (the env, task.agent_inputs and task.observe_integral set them)"
        )
    state = trained.state_dict()
    fresh = agent.state_dict()
    for key in ("actor", "critic", "critic_target", "log_alpha"):
        fresh[key] = state[key]
    try:
        agent.load_state_dict(fresh)
    except RuntimeError as err:
        sizes = f"its sac.hidden_sizes are {list(trained.config.hidden_sizes)}, this run's are "
        raise RunError(
            f"--init-from {source}: its networks do not fit this run's: {sizes}"
            f"{list(agent.config.hidden_sizes)} ({str(err).splitlines()[0]})"
        ) from None


def load_agent(folder: str | Path) -> tuple[RunConfig, SAC]:
    """The config and trained agent of a run folder (for evaluation and fine-tuning)."""
    folder = Path(folder)
    config = read_config(folder)
    agent = build_agent(config, make_env(config))
    state = trained_agent_state(folder)  # its own clear errors: missing or damaged
    try:
        agent.load_state_dict(state)
    except (KeyError, RuntimeError, ValueError) as err:
        raise RunError(f"the agent of {str(folder)!r} does not match its config: {err}") from None
    return config, agent


class Run:
    """The services of one training run; an algorithm's loop owns the agent and buffers.

    Create with :meth:`start` (a new folder) or :meth:`resume` (continue a killed run).
    """

    def __init__(self, folder: Path, config: RunConfig, checkpoint: Checkpoint | None) -> None:
        self.folder = folder
        self.config = config
        self.checkpoint = checkpoint
        state = checkpoint.state if checkpoint is not None else {}
        missing = [key for key in RUN_STATE_KEYS if checkpoint is not None and key not in state]
        if missing:
            raise RunError(
                f"the checkpoint of {str(folder)!r} lacks {', '.join(missing)}: it is damaged; "
                "delete the run folder to train the run again"
            )
        if checkpoint is not None:
            _check_run_state(folder, state)
            _check_same_config(folder, state, config)
        _remove_write_debris(folder)
        # Read now, while the working tree is the code this process has loaded; a resumed run
        # keeps the versions of its earlier segments.
        self.code = code_version()
        self.code_history: list[dict[str, Any]] = list(state.get("code_history", []))
        if not self.code_history or self.code_history[-1] != self.code:
            self.code_history.append(self.code)
        self.env_steps: int = state.get("env_steps", 0)
        self.episode: int = state.get("episode", 0)
        self.next_eval: int = state.get("next_eval", config.train.eval_every)
        self.wall_time_before: float = state.get("wall_time", 0.0)
        self.rng = np.random.default_rng(config.seed)
        # Networks draw from their own seeded generators; the global one is seeded too, so
        # that any other torch sampling in an algorithm is reproducible as well.
        torch.manual_seed(config.seed if config.seed is not None else 0)
        if checkpoint is not None:
            try:
                self.rng.bit_generator.state = state["rng"]
            except (KeyError, TypeError, ValueError) as err:
                raise RunError(
                    f"the checkpoint of {str(folder)!r} holds no valid generator state "
                    f"({err}): it is damaged; delete the run folder to train the run again"
                ) from None
        self.logger = Logger(folder)
        self.logger.truncate(state.get("rows", {}))
        self.last_eval: dict[str, float] = state.get("last_eval", {})
        self.last_eval_step: int = state.get("last_eval_step", -1)
        self.best_eval: dict[str, float] = state.get("best_eval", {})
        self._best_state: dict[str, Any] | None = None
        # What a resume changes in the folder waits for the end of the loop's first reset_env,
        # when it has loaded every part of the checkpoint and the env's state: a resume refused
        # before (another curiosity learner, a part that does not load) leaves the folder as it
        # was, but for the debris of killed writes. The logger cuts its CSVs at its first write
        # for the same reason.
        self._resume_pending = checkpoint is not None
        # A checkpoint inside an episode: the env, observation and sums to continue from.
        self._mid_episode: dict[str, Any] | None = state.get("mid_episode")
        # What the first reset_env restores from it for the loop (EpisodeLog.resume).
        self.resumed_episode: dict[str, Any] | None = None
        self.resumed_extra: dict[str, Any] = {}
        self._started = time.perf_counter()
        self._bar: tqdm[Any] | None = None

    # ----------------------------------------------------------------- creation
    @classmethod
    def start(cls, folder: str | Path, config: RunConfig, overwrite: bool = False) -> Run:
        """Create a new run folder (an existing one only with ``overwrite``, if it is a run's).

        Everything that can be checked before the first env step is checked first
        (:func:`check_out_folder`, :func:`check_start`): a refused start deletes nothing and
        leaves no folder behind.
        """
        folder = Path(folder)
        replace = check_out_folder(folder, overwrite)
        if config.seed is None:  # resolve a random seed once; config.json records it
            config = _replace(config, seed=secrets.randbelow(2**31))
        check_start(config, replacing=folder if replace else None)
        if replace:
            shutil.rmtree(folder)
        created = not folder.exists()
        folder.mkdir(parents=True, exist_ok=True)
        try:
            atomic_write_json(folder / "config.json", to_dict(config))
            return cls(folder, config, None)
        except BaseException:
            if created:  # only what this call made: an existing (empty) folder stays
                shutil.rmtree(folder, ignore_errors=True)
            raise

    @classmethod
    def resume(cls, folder: str | Path) -> Run:
        """Continue a run from its latest checkpoint (or from scratch if it has none)."""
        folder = Path(folder)
        config = read_config(folder)
        if (folder / "best.json").exists():
            raise RunError(
                f"{str(folder)!r} holds the best evaluation's policy of the run above it: it "
                "only evaluates; resume that run, or fine-tune from this one with --init-from"
            )
        if (folder / "summary.json").exists():
            raise RunError(
                f"run {str(folder)!r} has finished (summary.json exists): nothing to resume; "
                "start a new run, or fine-tune from it with --init-from"
            )
        path = latest_checkpoint(folder / "checkpoint")
        try:
            checkpoint = load_checkpoint(path) if path is not None else None
        except CheckpointError as err:
            assert path is not None
            raise RunError(f"{err}{_older_checkpoint_hint(path)}") from None
        return cls(folder, config, checkpoint)

    # ----------------------------------------------------------------- env and agent
    def make_env(self, evaluation: bool = False) -> gym.Env[Any, Any]:
        """The run's training (or evaluation) env."""
        return make_env(self.config, evaluation)

    def make_agent(self, env: gym.Env[Any, Any]) -> SAC:
        """The agent: restored from the checkpoint, started from ``init_from``, or fresh."""
        agent = build_agent(self.config, env)
        if self.checkpoint is not None:
            try:
                agent.load_state_dict(self.checkpoint.tensors["agent"])
            except (KeyError, RuntimeError, ValueError) as err:
                raise RunError(
                    f"the checkpoint's agent of {str(self.folder)!r} does not fit its "
                    f"config.json (was config.json edited?): {str(err).splitlines()[0]}"
                ) from None
        elif self.config.init_from is not None:
            # Fine-tuning keeps the networks and temperature, not the optimiser moments.
            start_from(agent, Path(self.config.init_from))
        return agent

    def real_buffer(self, env: gym.Env[Any, Any]) -> ReplayBuffer:
        """The buffer of real transitions: restored from the checkpoint, or a new one."""
        if self.checkpoint is not None:
            return ReplayBuffer.load(self.checkpoint.buffers["real"])
        obs_shape, action_shape = env.observation_space.shape, env.action_space.shape
        assert obs_shape is not None and action_shape is not None
        capacity = min(self.config.train.buffer_size, self.config.total_steps)
        return ReplayBuffer(capacity, obs_shape, action_shape)

    def reset_env(self, env: gym.Env[Any, Any]) -> np.ndarray:
        """Reset for the next episode: seeded at the first, the checkpoint's generator after.

        Resumed from a checkpoint inside an episode, the first call continues that episode
        instead: the arm's saved state, and the observation it had reached.
        """
        mid, self._mid_episode = self._mid_episode, None
        if mid is not None:
            assert self.checkpoint is not None
            self.checkpoint.state.pop("env_rng", None)  # the env's state holds its generator
            env.unwrapped.set_state(mid["env"])  # type: ignore[attr-defined]
            self.resumed_episode, self.resumed_extra = mid["episode"], mid["extra"]
            obs = np.asarray(mid["obs"], dtype=env.observation_space.dtype)
        elif self.env_steps == 0 and self.episode == 0:
            obs = np.asarray(env.reset(seed=self.config.seed)[0])
            env.action_space.seed(self.config.seed)
        else:
            if self.checkpoint is not None and "env_rng" in self.checkpoint.state:
                env.unwrapped.np_random.bit_generator.state = self.checkpoint.state["env_rng"]
                self.checkpoint.state.pop("env_rng")
            obs = np.asarray(env.reset()[0])
        if self._resume_pending:  # the checkpoint's env state was accepted: now change best/
            assert self.checkpoint is not None
            self._resume_pending = False
            self._restore_best(self.checkpoint.tensors.get("best_agent"))
        return obs

    def learning_reward(
        self, env: gym.Env[Any, Any], reward: float, info: dict[str, Any], gamma: float
    ) -> float:
        """The reward stored for learning (``train.divergence``; docs/spec-notes.md §21).

        The env's episode ends at a divergence with the lower bound r_min once. With rewards
        below zero while tracking badly, that makes diverging *attractive* to a learner
        (−1 once instead of ≈ −1/(1−γ)); ``absorbing`` stores r_min/(1−γ) instead, the value
        of staying at the lower bound forever.
        """
        value = self.divergence_value(env, gamma)
        if value is not None and info.get("diverged", False):
            return value
        return reward

    def divergence_value(self, env: gym.Env[Any, Any], gamma: float) -> float | None:
        """The reward stored for a diverged step under ``absorbing``: r_min/(1−γ).

        None where the env's own reward is stored: ``train.divergence="terminal"``, a
        Gymnasium env (no divergence), or γ = 1. The world model's rollouts store it for
        the divergences they predict too (:class:`~cmpo.models.world.WorldModel`; where it is
        None, the arm's r_min, its reward at a real divergence), so that model data does not
        make diverging attractive either.
        """
        base = env.unwrapped
        if (
            self.config.train.divergence == "absorbing"
            and isinstance(base, ManipulatorTrackingEnv)
            and gamma < 1
        ):
            return base.config.reward_lower_bound / (1.0 - gamma)
        return None

    def random_action(self, env: gym.Env[Any, Any]) -> np.ndarray:
        """A uniformly random action from the run's generator (before learning starts)."""
        space = env.action_space
        assert isinstance(space, gym.spaces.Box)
        return self.rng.uniform(space.low, space.high).astype(space.dtype)

    # ----------------------------------------------------------------- evaluation
    def evaluate(self, agent: SAC, eval_env: gym.Env[Any, Any]) -> dict[str, float]:
        """The paper's "checkpoint simulation": the deterministic policy on the eval env.

        On the arm: one run of ``eval_duration`` seconds with the fixed evaluation seed, and
        SPEC §4's metrics (with ``task.arm_eval_runs = n``, their means over the seeds
        ``eval_seed … eval_seed + n − 1``). On a generic env: the mean return of
        ``eval_episodes`` episodes.
        With ``train.keep_best``, a policy whose return beats every earlier evaluation's is
        kept in ``best/`` (:meth:`keep_if_best`).
        """
        task = self.config.task

        def policy(obs: np.ndarray) -> np.ndarray:
            return agent.check_action(agent.act(obs, deterministic=True))

        if isinstance(eval_env, ManipulatorTrackingEnv):
            controller = arm_controller(_PolicyController(policy), self.config)
            runs = []
            for i in range(task.arm_eval_runs):  # rollout resets the controller each time
                record = rollout(controller, eval_env.config, task.eval_seed + i)
                flat = flat_metrics(record_metrics(record, eval_env.config.dt))
                runs.append({**flat, "diverged": float(record.diverged)})
            metrics = mean_metrics(runs)
        else:
            returns = []
            for i in range(task.eval_episodes):
                obs, _ = eval_env.reset(seed=task.eval_seed + i)
                total, done = 0.0, False
                while not done:
                    obs, reward, term, trunc, _ = eval_env.step(policy(np.asarray(obs)))
                    total += float(reward)
                    done = term or trunc
                returns.append(total)
            metrics = {"return": float(np.mean(returns)), "return_std": float(np.std(returns))}
        for key, value in metrics.items():
            self.logger.record(f"eval/{key}", value)
        self.logger.dump(self.env_steps)
        self.last_eval = metrics
        self.last_eval_step = self.env_steps
        self.next_eval = (self.env_steps // self.config.train.eval_every + 1) * (
            self.config.train.eval_every
        )
        self.keep_if_best(agent, metrics)
        return metrics

    def keep_if_best(self, agent: SAC, metrics: dict[str, float]) -> bool:
        """Keep ``agent``'s policy in ``best/`` if its evaluation has the highest return yet.

        ``best/`` holds ``agent.pt`` (:func:`~cmpo.agents.sac.policy_state`), the run's
        ``config.json`` and ``best.json`` (the evaluation's env step and metrics): ``load_agent``
        and ``cmpo evaluate --controller agent --run RUN_DIR/best`` read it like a run. The
        selection is by return, the quantity the agent learns; a tie keeps the earlier policy,
        and a diverged evaluation or a non-finite return is never kept (a diverged run's own
        return stops at the divergence and can exceed a complete one's, spec-notes §60).
        Checkpoints carry the kept weights; a resumed run rewrites ``best/`` from them
        (:meth:`_restore_best`). Returns whether the policy was kept.
        """
        value = metrics.get("return", float("nan"))
        if not self.config.train.keep_best or not np.isfinite(value) or metrics.get("diverged"):
            return False
        if self.best_eval and value <= self.best_eval["return"]:
            return False
        self.best_eval = {"env_steps": self.env_steps, **metrics}
        # a copy: the state dict's tensors are the live weights, which training moves on
        self._best_state = copy.deepcopy(policy_state(agent.state_dict()))
        self._write_best()
        return True

    def _write_best(self) -> None:
        """Write ``best/`` from the kept state; ``best.json`` last, naming what ``agent.pt`` is."""
        assert self._best_state is not None
        best = self.folder / "best"
        best.mkdir(exist_ok=True)
        atomic_write_json(best / "config.json", to_dict(self.config))
        _write_agent(best, self._best_state)
        atomic_write_json(best / "best.json", {"selected_by": "return", **self.best_eval})

    def _restore_best(self, state: dict[str, Any] | None) -> None:
        """On resume: make ``best/`` the checkpoint's, dropping any kept after it.

        A policy kept after the checkpoint belongs to the part of the run that is replayed;
        the replay keeps it again if it is still the best (it is, for a bit-exact resume).
        """
        best = self.folder / "best"
        if state is not None and self.best_eval:
            self._best_state = state
            self._write_best()
        elif not self.best_eval and best.is_dir():
            shutil.rmtree(best)
        # else: a checkpoint from before the kept weights were checkpointed (736d548):
        # best/ stays as the killed run left it

    def eval_due(self) -> bool:
        """Whether a periodic evaluation is due at the current env step."""
        return self.env_steps >= self.next_eval

    # ----------------------------------------------------------------- checkpoints
    def save(
        self,
        tensors: dict[str, Any],
        buffers: dict[str, Any],
        env: gym.Env[Any, Any],
        mid_episode: dict[str, Any] | None = None,
    ) -> None:
        """Checkpoint at an episode boundary (before the next reset), or inside an episode.

        ``mid_episode`` holds what :func:`cmpo.engine.episodes.checkpoint_if_due` saves.
        """
        state = {
            "env_steps": self.env_steps,
            "episode": self.episode,
            "next_eval": self.next_eval,
            "wall_time": self.wall_time(),
            "rng": self.rng.bit_generator.state,
            "env_rng": env.unwrapped.np_random.bit_generator.state,
            "rows": self.logger.rows(),
            "last_eval": self.last_eval,
            "last_eval_step": self.last_eval_step,
            "best_eval": self.best_eval,
            "code_history": self.code_history,
            "config": to_dict(self.config),
        }
        if mid_episode is not None:
            state["mid_episode"] = mid_episode
        if self._best_state is not None:
            tensors = {**tensors, "best_agent": self._best_state}
        save_checkpoint(
            self.folder / "checkpoint",
            f"ckpt-{self.env_steps:09d}",
            tensors,
            buffers,
            state,
            keep=self.config.train.keep_checkpoints,
        )

    def checkpoint_due(self) -> bool:
        """Whether the episode that just ended should be checkpointed."""
        return self.episode % self.config.train.checkpoint_every == 0

    def mid_episode_checkpoint_due(self) -> bool:
        """Whether a ``train.checkpoint_every_steps`` checkpoint is due at this env step."""
        every = self.config.train.checkpoint_every_steps
        return every > 0 and self.env_steps % every == 0

    # ----------------------------------------------------------------- progress and end
    def progress(self) -> tqdm[Any]:
        """A progress bar over env steps (silent off a terminal)."""
        quiet = not (self.config.train.progress and sys.stderr.isatty())
        self._bar = tqdm(
            total=self.config.total_steps,
            initial=self.env_steps,
            unit="step",
            desc=f"{self.config.algo} {self.config.env}",
            disable=quiet,
            dynamic_ncols=True,
        )
        return self._bar

    def advance(self) -> None:
        """Count one real env step (and move the progress bar)."""
        self.env_steps += 1
        if self._bar is not None:
            self._bar.update(1)

    def show(self, **values: float) -> None:
        """Update the progress bar's postfix (episode return, last eval RMSE …)."""
        if self._bar is not None and not self._bar.disable:
            self._bar.set_postfix({k: f"{v:.4g}" for k, v in values.items()}, refresh=False)

    def wall_time(self) -> float:
        """Seconds spent on this run, summed over resumed sessions."""
        return self.wall_time_before + time.perf_counter() - self._started

    def finish(
        self, agent: SAC, eval_env: gym.Env[Any, Any], extra: dict[str, Any] | None = None
    ) -> None:
        """The final evaluation (unless one just ran), then ``agent.pt`` and ``summary.json``."""
        if self.last_eval_step != self.env_steps:
            self.evaluate(agent, eval_env)
        _write_agent(self.folder, agent.state_dict())
        wall = self.wall_time()
        summary = {
            "algo": self.config.algo,
            "env": self.config.env,
            "seed": self.config.seed,
            "env_steps": self.env_steps,
            "episodes": self.episode,
            "final_eval": self.last_eval,
            "best_eval": self.best_eval or None,
            "wall_time_s": wall,
            "env_steps_per_s": self.env_steps / wall if wall > 0 else None,
            "machine": platform.platform(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "code": self.code,
            "code_history": self.code_history,
            "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            **(extra or {}),
        }
        atomic_write_json(self.folder / "summary.json", summary)
        self.logger.close()
        if self._bar is not None:
            self._bar.close()


def _check_run_state(folder: Path, state: dict[str, Any]) -> None:
    """Refuse a checkpoint ``state.json`` whose counters are not what :meth:`Run.save` writes."""
    for key in ("env_steps", "episode", "next_eval"):
        value = state[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise RunError(
                f"the checkpoint of {str(folder)!r} has {key}={value!r} in its state.json: "
                "expected an int >= 0; it is damaged, delete the run folder to train it again"
            )
    wall = state["wall_time"]
    if isinstance(wall, bool) or not isinstance(wall, int | float) or not wall >= 0:
        raise RunError(
            f"the checkpoint of {str(folder)!r} has wall_time={wall!r} in its state.json: "
            "expected seconds >= 0; it is damaged, delete the run folder to train it again"
        )
    rows = state["rows"]
    if not isinstance(rows, dict) or not all(
        isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in rows.values()
    ):
        raise RunError(
            f"the checkpoint of {str(folder)!r} has rows={rows!r} in its state.json: expected "
            "CSV row counts; it is damaged, delete the run folder to train it again"
        )


def _check_same_config(folder: Path, state: dict[str, Any], config: RunConfig) -> None:
    """Refuse a ``config.json`` that differs from the one the checkpoint was written under.

    Both are compared as this version reads them (``from_dict`` fills a field added since
    with its default), so that newer code resumes an older run. Checkpoints from before the
    config was recorded in them (no ``config`` key) pass: ``config.json`` itself was read and
    validated. A recorded config this version cannot read, next to a ``config.json`` it can,
    is refused: the two were written as one, so they differ.
    """
    saved = state.get("config")
    if saved is None:
        return
    try:
        recorded = to_dict(from_dict(RunConfig, saved))
    except ValueError as err:
        raise RunError(
            f"the checkpoint of {str(folder)!r} records a config this version cannot read "
            f"({err}), so config.json, which it reads, is not the config the checkpoint was "
            "written under; a run resumes only with its own config (restore config.json, or "
            "start a new run)"
        ) from None
    changed = [
        f"{key}: checkpoint {old!r}, config.json {new!r}"
        for key, old, new in dict_differences(recorded, to_dict(config))
    ]
    if changed:
        shown = "; ".join(changed[:5]) + (
            f" and {len(changed) - 5} more" if len(changed) > 5 else ""
        )
        raise RunError(
            f"config.json of {str(folder)!r} is not the config its checkpoint was written "
            f"under: {shown}; a run resumes only with its own config (restore config.json, or "
            "start a new run)"
        )


def _older_checkpoint_hint(damaged: Path) -> str:
    """How to resume from the newest earlier checkpoint that loads ("" if none does).

    The choice is the user's: the run then repeats the steps since that checkpoint, and its
    CSVs are cut back to it, as after a kill.
    """
    for older in sorted(damaged.parent.glob("ckpt-*"), reverse=True):
        if older.name >= damaged.name or not older.is_dir():
            continue
        try:
            load_checkpoint(older)
        except CheckpointError:
            continue
        pointer = damaged.parent / "latest.json"
        return (
            f"; the earlier checkpoint {older.name} loads: to resume from it, point "
            f"{pointer} at it ({json.dumps({'name': older.name})}) and resume again"
        )
    return ""


def _remove_write_debris(folder: Path) -> None:
    """Delete what killed atomic writes left in a run folder (its own names only)."""
    for entry in folder.glob(".*.tmp"):
        if entry.is_file() and written_by_a_run(entry.name):
            entry.unlink(missing_ok=True)
    remove_debris(folder / "checkpoint")


class _PolicyController:
    """A deterministic policy as an evaluation controller (gains mode)."""

    name = "agent"
    mode = "gains"

    def __init__(self, policy: Policy) -> None:
        self.policy = policy

    def reset(self) -> None:
        """The policy is memoryless."""

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        """The policy's action."""
        return self.policy(obs)


def _replace(config: RunConfig, **changes: Any) -> RunConfig:
    return dataclasses.replace(config, **changes)
