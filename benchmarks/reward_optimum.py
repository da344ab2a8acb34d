"""What tracking does SPEC §3's reward ask for? Reward-maximising gain schedules on ``basic``.

Issue 5's target (and the paper's claim C1) is a learned gain schedule whose eval rmse is at
most the tuned PID's. An RL agent maximises the reward, not the rmse. This script searches,
by the cross-entropy method, for the schedule with the highest mean reward per step on the
30 s evaluation task within three families an agent's policy can represent or approximate,
and reports the rmse (joint mean after 5 s) that the reward's optimum tracks with:

- ``constant``: one gain set for the whole run (6 numbers, the action box's coordinates);
- ``switched``: gain set A until a time T, then B (13 numbers; T is not clipped: T ≤ 0 is
  the constant B);
- ``error-scheduled``: ``a = clip(b + W·g)``, ``g`` the four ``log10(|x| + 1e-4) + 4`` of the
  tracking errors ``e₁, e₂, ė₁, ė₂`` computed from the observation (30 numbers): gains set by
  how far off the arm is, the state feedback a policy network sees.

Each family starts from the tuned PID (its best member at zero curiosity, so to speak) and,
separately, from the box centre. Candidates are scored on the optimisation seeds (the
evaluation's disturbance seed 10 000 and 10 001, the same for every candidate) with the vector
env; the final schedules are re-scored with ``cmpo.evaluation.rollout`` on seed 10 000 (the
engine's periodic evaluation) and on 5 held-out seeds.

``taskset -c 0 .venv/bin/python benchmarks/reward_optimum.py`` writes
``benchmarks/results/reward_optimum.md``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cmpo.control.fixed_pid import default_gains
from cmpo.control.gains import GainRanges, gains_to_action
from cmpo.envs.config import TrackingConfig
from cmpo.envs.vector_env import ManipulatorTrackingVectorEnv
from cmpo.evaluation.rollout import rollout

EVAL_SEED = 10_000
SEARCH_SEEDS = (10_000, 10_001)
HELD_OUT_SEEDS = (20_000, 20_001, 20_002, 20_003, 20_004)
WORST = -1.0  # the reward's lower bound per step (SPEC §1): a diverged arm's remaining steps


def error_features(obs: np.ndarray) -> np.ndarray:
    """``log10(|x| + 1e-4) + 4`` of ``e₁, e₂, ė₁, ė₂`` from observations ``[N, 8]`` → ``[N, 4]``."""
    e = obs[:, 2:4] - obs[:, 0:2]
    de = obs[:, 6:8] - obs[:, 4:6]
    return np.log10(np.abs(np.concatenate([e, de], axis=1)) + 1e-4) + 4.0


@dataclass(frozen=True)
class Family:
    """A parameterised gain schedule: ``actions(theta [P, D], obs [P, 8], t) → [P, 6]``."""

    name: str
    dim: int
    actions: Callable[[np.ndarray, np.ndarray, float], np.ndarray]
    start: Callable[[np.ndarray], np.ndarray]  # a constant action → the family's parameters
    scale: np.ndarray  # initial CEM standard deviation per parameter


def _constant(theta: np.ndarray, obs: np.ndarray, t: float) -> np.ndarray:
    return np.clip(theta, -1.0, 1.0)


def _switched(theta: np.ndarray, obs: np.ndarray, t: float) -> np.ndarray:
    before = t < theta[:, 12:13]
    return np.clip(np.where(before, theta[:, :6], theta[:, 6:12]), -1.0, 1.0)


def _scheduled(theta: np.ndarray, obs: np.ndarray, t: float) -> np.ndarray:
    g = error_features(obs)  # [P, 4]
    w = theta[:, 6:].reshape(-1, 6, 4)
    return np.clip(theta[:, :6] + np.einsum("pij,pj->pi", w, g), -1.0, 1.0)


FAMILIES = {
    "constant": Family("constant", 6, _constant, lambda a: a.copy(), np.full(6, 0.3)),
    "switched": Family(
        "switched",
        13,
        _switched,
        lambda a: np.concatenate([a, a, [5.0]]),
        np.concatenate([np.full(12, 0.3), [3.0]]),
    ),
    "error-scheduled": Family(
        "error-scheduled",
        30,
        _scheduled,
        lambda a: np.concatenate([a, np.zeros(24)]),
        np.concatenate([np.full(6, 0.3), np.full(24, 0.1)]),
    ),
}


def mean_rewards(
    family: Family, theta: np.ndarray, config: TrackingConfig, seeds: tuple[int, ...]
) -> np.ndarray:
    """Mean reward per step of each candidate ``theta [P, D]`` over ``seeds`` (vector env)."""
    p, k = theta.shape[0], len(seeds)
    env = ManipulatorTrackingVectorEnv(p * k, config)
    obs, _ = env.reset(seed=[s for _ in range(p) for s in seeds])
    rep = np.repeat(theta, k, axis=0)
    total = np.zeros(p * k)
    alive = np.ones(p * k, dtype=bool)
    steps = config.episode_steps
    for i in range(steps):
        obs, reward, terminated, _, _ = env.step(family.actions(rep, obs, i * config.dt))
        total += np.where(alive, reward, 0.0)
        dead = alive & terminated
        total[dead] += WORST * (steps - i - 1)
        alive &= ~terminated
    return (total / steps).reshape(p, k).mean(axis=1)


def cem(
    family: Family,
    mean: np.ndarray,
    config: TrackingConfig,
    rng: np.random.Generator,
    population: int,
    elites: int,
    iterations: int,
) -> tuple[np.ndarray, float, list[float]]:
    """Cross-entropy maximisation of the mean reward; returns the best parameters seen."""
    std = family.scale.copy()
    best, best_score, history = mean.copy(), -np.inf, []
    for _ in range(iterations):
        theta = mean + std * rng.standard_normal((population, family.dim))
        theta[0] = best  # keep the incumbent: the best score never falls
        scores = mean_rewards(family, theta, config, SEARCH_SEEDS)
        order = np.argsort(scores)[::-1]
        if scores[order[0]] > best_score:
            best, best_score = theta[order[0]].copy(), float(scores[order[0]])
        top = theta[order[:elites]]
        mean, std = top.mean(axis=0), 0.8 * std + 0.2 * top.std(axis=0) + 1e-3
        history.append(best_score)
    return best, best_score, history


class Schedule:
    """One member of a family as a controller for ``cmpo.evaluation.rollout``."""

    name, mode = "schedule", "gains"

    def __init__(self, family: Family, theta: np.ndarray) -> None:
        self.family, self.theta = family, theta[None, :]

    def reset(self) -> None:
        """Memoryless."""

    def act(self, obs: np.ndarray, t: float) -> np.ndarray:
        """The schedule's gains for this observation and time."""
        row = np.asarray(obs, dtype=np.float64)[None, :]
        return self.family.actions(self.theta, row, t)[0].astype(np.float32)


def score(family: Family, theta: np.ndarray, config: TrackingConfig, seed: int) -> tuple:
    """Joint-mean rmse after 5 s [mrad], mean reward per step, diverged (single env)."""
    record = rollout(Schedule(family, theta), config, seed)
    after = record.t > 5.0
    rmse = float(np.sqrt((record.error[after] ** 2).mean(axis=0)).mean()) if after.any() else np.nan
    return 1e3 * rmse, float(record.reward.mean()), record.diverged


def main() -> None:
    """Search every family from both starts and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--population", type=int, default=48)
    parser.add_argument("--elites", type=int, default=6)
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--families", nargs="+", default=list(FAMILIES), choices=list(FAMILIES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sigma", type=float, default=0.35, help="σ of Eq. 27 (SPEC: 0.35)")
    parser.add_argument("--varsigma", type=float, default=2.0, help="ς of Eq. 27 (SPEC: 2)")
    parser.add_argument(
        "--box-scale", type=float, default=1.0, help="Kp's and Ki's upper bounds × this (SPEC: 1)"
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/reward_optimum.md"))
    args = parser.parse_args()
    start = time.perf_counter()
    spec = GainRanges()
    box = GainRanges(
        kp=tuple((lo, hi * args.box_scale) for lo, hi in spec.kp),  # type: ignore[arg-type]
        ki=tuple((lo, hi * args.box_scale) for lo, hi in spec.ki),  # type: ignore[arg-type]
        kd=spec.kd,
    )
    config = TrackingConfig(
        variant="basic", duration=30.0, sigma=args.sigma, varsigma=args.varsigma, gains=box
    )
    tuned = gains_to_action(default_gains(), box).astype(np.float64)
    starts = {"tuned PID": tuned, "box centre": np.zeros(6)}
    const = FAMILIES["constant"]
    pid_rmse, pid_reward, _ = score(const, tuned, config, EVAL_SEED)
    pid_held = [score(const, tuned, config, s) for s in HELD_OUT_SEEDS]
    lines = [
        "# Reward-maximising gain schedules on basic",
        "",
        f"Command: `benchmarks/reward_optimum.py --families {' '.join(args.families)} "
        f"--out {args.out} --population {args.population} --elites "
        f"{args.elites} --iterations {args.iterations} --seed {args.seed} --sigma {args.sigma} "
        f"--varsigma {args.varsigma} --box-scale {args.box_scale}`. Mean reward per "
        f"step (SPEC §3) on the 30 s evaluation task, maximised over the seeds {SEARCH_SEEDS}; "
        f"rmse = joint mean after 5 s. Seed {EVAL_SEED} is the engine's periodic evaluation; "
        f"held-out: seeds {HELD_OUT_SEEDS[0]}–{HELD_OUT_SEEDS[-1]} (mean).",
        "",
        "| schedule | start | mean reward / step (seed 10 000) | rmse [mrad] (seed 10 000) "
        "| held-out reward | held-out rmse [mrad] | diverged "
        "| parameters (the first 13; beyond ±1 acts as ±1) |",
        "|---|---|---:|---:|---:|---:|:---:|---|",
        f"| tuned PID (constant) | — | {pid_reward:.5f} | {pid_rmse:.2f} | "
        f"{np.mean([h[1] for h in pid_held]):.5f} | {np.mean([h[0] for h in pid_held]):.2f} | "
        f"no | {np.array2string(tuned, precision=2)} |",
    ]
    rng = np.random.default_rng(args.seed)
    for name in args.families:
        family = FAMILIES[name]
        for label, action in starts.items():
            t0 = time.perf_counter()
            theta, _, history = cem(
                family, family.start(action), config, rng, args.population, args.elites,
                args.iterations,
            )  # fmt: skip
            rmse, reward, diverged = score(family, theta, config, EVAL_SEED)
            held = [score(family, theta, config, s) for s in HELD_OUT_SEEDS]
            shown = np.array2string(theta[:13], precision=2, max_line_width=10_000)
            lines.append(
                f"| {name} | {label} | {reward:.5f} | {rmse:.2f} | "
                f"{np.mean([h[1] for h in held]):.5f} | {np.mean([h[0] for h in held]):.2f} | "
                f"{'yes' if diverged or any(h[2] for h in held) else 'no'} | {shown} |"
            )
            print(
                f"{name} from {label}: reward {reward:.5f} rmse {rmse:.2f} mrad "
                f"({time.perf_counter() - t0:.0f} s; search best by iteration "
                f"{[round(h, 5) for h in history[:: max(1, len(history) // 6)]]})",
                flush=True,
            )
    lines += ["", f"Total {time.perf_counter() - start:.0f} s."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
