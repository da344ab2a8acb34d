"""Accuracy of the MBPO world model on the arm, and rollout throughput (issue 4).

(a) One-step and k-step accuracy. Real transitions come from the training env of ``basic``
    (``disturbance_prob`` 0.75, 50 s episodes = 5000 steps) under two behaviour policies:

    * ``iid``: uniformly random gains in the action box, a fresh draw at every step (what a
      high-entropy SAC policy does early in training);
    * ``held``: uniformly random gains held for ``--hold-steps`` steps (1 s by default), a
      piecewise-constant gain schedule closer to a trained policy, whose gains move slowly.

    For each policy, one training stream of 50k steps (seeds 0...) is cut into nested prefixes of
    5k, 20k and 50k steps (as the data grows in a run), and a separate evaluation set of
    ``--test-episodes`` episodes comes from other seeds (1000...), never from a training buffer.
    On each prefix two models are trained from scratch: the reference (``EnsembleConfig()``:
    7 members, 4 x 200 SiLU, 5 elites; ``TrainerConfig()``: early stopping, patience 5) and the
    quick preset's lighter model (3 x 128, at most 10 epochs).

    * One-step: MSE of the predicted ``delta s`` per state dimension and of the reward on every
      evaluation transition, with the elites' mixture mean (``predict(x, "mean")``).
      References: the variance of each target (the MSE of predicting its mean) and the
      disturbance noise floor, ``E[Var(delta s | loop state, a)]``, estimated by stepping a twin
      env from the same full loop state (including the PID's hidden integral and previous
      error) with a different disturbance key: ``0.5 E[(delta s - delta s')^2]``.
    * k-step open loop: from ``--starts`` evaluation states, the model is stepped k times with
      the recorded actions and compared with the real state after k steps; RMSE per dimension
      for k = 1...20, both for the deterministic mixture mean (``ModelEnv(mode="mean",
      noise=False)``) and for MBPO's sampled rollouts (``mode="ts1", noise=True``). The model's
      own divergence flag (``|q_dot| > 50``) is counted but does not stop the measurement.
      Reference: "nothing moves", ``s_{t+k} = s_t``.

(b) Rollout throughput: ``branched_rollout`` of ``--rollout-states`` start states (drawn from the
    50k ``iid`` buffer) for k = 1 and 5 steps (the quick preset's schedule ends at 5), TS1 with
    noise and the arm's termination function, with two policies: uniformly random actions and a
    random-init SAC actor (``SACConfig()``, 2 x 256, stochastic ``act``). States x steps per
    second = transitions produced / wall time; the policy's share is timed separately.

The reference model's training is capped at ``--ref-max-steps`` gradient steps (converted to
``TrainerConfig.max_epochs`` for each data size), which keeps the whole script near 30 minutes on
one shared core; the default, 6000, is about where the 5k-step reference model stops early by
itself, so the cap binds at 20k and 50k only, and the tables say where it did.

Everything runs on one torch thread. Run (from the repository root):
``taskset -c 0 .venv/bin/python benchmarks/model_accuracy.py \
--out benchmarks/results/model_accuracy.md``
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from _offpolicy_loop import machine_report

from cmpo.agents.sac import SAC, SACConfig
from cmpo.cli import configure_torch
from cmpo.envs.config import TrackingConfig
from cmpo.envs.tracking_env import ManipulatorTrackingEnv
from cmpo.models import EnsembleConfig, GaussianEnsemble, ModelTrainer, TrainerConfig, TrainReport
from cmpo.models.rollout import ModelEnv, branched_rollout
from cmpo.models.termination import arm_termination
from cmpo.models.world import model_data
from cmpo.replay import ReplayBuffer

OBS_NAMES = ("q1", "q2", "qd1", "qd2", "dq1", "dq2", "dqd1", "dqd2")
"""Observation layout ``(q1, q2, q_d1, q_d2, q̇1, q̇2, q̇_d1, q̇_d2)``."""
LABELS = ("q₁", "q₂", "q_d1", "q_d2", "q̇₁", "q̇₂", "q̇_d1", "q̇_d2")
OBS_DIM, ACT_DIM = 8, 6
KS = (1, 5, 20)
K_MAX = max(KS)


def make_env() -> ManipulatorTrackingEnv:
    """The training env of ``cmpo train --env basic`` (``engine.run.make_env``)."""
    return ManipulatorTrackingEnv(
        TrackingConfig(variant="basic", duration=50.0, disturbance_prob=0.75)
    )


@dataclass
class Transitions:
    """Real transitions in time order, with their episode and step index."""

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    twin_next_obs: np.ndarray | None = None
    twin_reward: np.ndarray | None = None

    def buffer(self, n: int) -> ReplayBuffer:
        """The first ``n`` transitions in a replay buffer (what a run would hold)."""
        buf = ReplayBuffer(n, (OBS_DIM,), (ACT_DIM,))
        buf.add(
            self.obs[:n],
            self.action[:n],
            self.reward[:n],
            self.next_obs[:n],
            self.terminated[:n],
            self.truncated[:n],
        )
        return buf


def collect(behaviour: str, steps: int, seed: int, hold: int, twin: bool) -> Transitions:
    """Run the real env for ``steps`` steps under a random-gain behaviour policy.

    Episode ``i`` is reset with seed ``seed + i``. With ``twin``, every step is also taken by a
    second env from the same full loop state with another disturbance key (the noise floor).
    """
    env, shadow = make_env(), make_env()
    rng = np.random.default_rng(seed)
    cols: dict[str, list[object]] = {
        k: [] for k in ("obs", "action", "reward", "next", "term", "trunc", "ep", "step")
    }
    twin_next: list[np.ndarray] = []
    twin_reward: list[float] = []
    episode, k = 0, 0
    obs, _ = env.reset(seed=seed)
    action = rng.uniform(-1.0, 1.0, ACT_DIM).astype(np.float32)
    for _ in range(steps):
        if behaviour == "iid" or k % hold == 0:
            action = rng.uniform(-1.0, 1.0, ACT_DIM).astype(np.float32)
        if twin:
            # The disturbance of a step is a pure function of (episode key, step): the same loop
            # state with another key is an independent draw of the disturbance only.
            state = env._state
            assert state is not None
            shadow._state = state._replace(key=(state.key + 0x5DEECE66D) & (2**64 - 1))
            shadow._done = False
            t_obs, t_rew, *_ = shadow.step(action)
            twin_next.append(t_obs)
            twin_reward.append(float(t_rew))
        next_obs, reward, terminated, truncated, _ = env.step(action)
        for name, value in zip(
            cols,
            (obs, action, float(reward), next_obs, terminated, truncated, episode, k),
            strict=True,
        ):
            cols[name].append(value)
        obs, k = next_obs, k + 1
        if terminated or truncated:
            episode, k = episode + 1, 0
            obs, _ = env.reset(seed=seed + episode)
    return Transitions(
        obs=np.asarray(cols["obs"], np.float32),
        action=np.asarray(cols["action"], np.float32),
        reward=np.asarray(cols["reward"], np.float32),
        next_obs=np.asarray(cols["next"], np.float32),
        terminated=np.asarray(cols["term"], bool),
        truncated=np.asarray(cols["trunc"], bool),
        episode=np.asarray(cols["ep"], np.int64),
        step=np.asarray(cols["step"], np.int64),
        twin_next_obs=np.asarray(twin_next, np.float32) if twin else None,
        twin_reward=np.asarray(twin_reward, np.float32) if twin else None,
    )


@dataclass
class Accuracy:
    """What one trained model scores on one evaluation set."""

    behaviour: str
    steps: int
    model: str
    report: TrainReport
    one_step_mse: np.ndarray
    """[9]: MSE of (delta s, r) per target, mixture mean."""
    kstep_mean: np.ndarray
    """[K_MAX, 9]: RMSE of (s_{t+k}, r_{t+k-1}) per dimension, mixture mean, no noise."""
    kstep_ts1: np.ndarray
    """[K_MAX, 9]: the same for TS1 with noise."""
    diverged_ts1: float
    """Share of TS1 rollouts the model flags as diverged within K_MAX steps."""
    aleatoric_std: np.ndarray
    """[9]: root of the elites' mean predicted variance (what TS1 samples), over the test rows."""
    max_epochs: int | None
    """The epoch cap this model trained under."""


def start_indices(test: Transitions, count: int, seed: int) -> np.ndarray:
    """Evaluation indices with K_MAX further steps in the same episode."""
    n = len(test.obs)
    ok = np.zeros(n, bool)
    ok[: n - K_MAX] = test.episode[K_MAX:] == test.episode[: n - K_MAX]
    # No termination inside the window: a terminated step ends its episode, so the episode
    # check already covers it.
    idx = np.flatnonzero(ok)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(idx, size=min(count, len(idx)), replace=False))


def kstep_rmse(
    model: GaussianEnsemble, test: Transitions, starts: np.ndarray, mode: str, seed: int
) -> tuple[np.ndarray, float]:
    """Open-loop RMSE per dimension after k = 1...K_MAX steps, and the share flagged diverged."""
    env = ModelEnv(
        model,
        lambda o: arm_termination(o, 50.0),
        "mean" if mode == "mean" else "ts1",
        noise=mode != "mean",
        generator=torch.Generator().manual_seed(seed),
    )
    obs = torch.from_numpy(test.obs[starts])
    flagged = torch.zeros(len(starts), dtype=torch.bool)
    out = np.zeros((K_MAX, OBS_DIM + 1))
    for k in range(K_MAX):
        step = env.step(obs, torch.from_numpy(test.action[starts + k]))
        flagged |= step.terminated
        obs = step.next_obs
        real = test.next_obs[starts + k]
        out[k, :OBS_DIM] = np.sqrt(((obs.numpy() - real) ** 2).mean(axis=0))
        out[k, OBS_DIM] = np.sqrt(((step.reward.numpy() - test.reward[starts + k]) ** 2).mean())
    return out, float(flagged.float().mean())


def evaluate(
    model: GaussianEnsemble, test: Transitions, starts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]:
    """One-step MSE per target, k-step RMSE (mean and TS1), and the predicted aleatoric std."""
    x = torch.from_numpy(np.concatenate([test.obs, test.action], axis=1))
    mean, _ = model.predict(x, "mean")
    target = np.concatenate([test.next_obs - test.obs, test.reward[:, None]], axis=1)
    one_step = ((mean.numpy() - target) ** 2).mean(axis=0)
    variances = [model.predict(x, "member", member=b)[1].numpy() for b in model.elites]
    aleatoric = np.sqrt(np.mean(variances, axis=0).mean(axis=0))
    k_mean, _ = kstep_rmse(model, test, starts, "mean", seed=0)
    k_ts1, diverged = kstep_rmse(model, test, starts, "ts1", seed=1)
    return one_step, k_mean, k_ts1, diverged, aleatoric


def model_settings(
    name: str, rows: int, ref_max_steps: int | None
) -> tuple[EnsembleConfig, TrainerConfig]:
    """The reference model (SPEC.md section 6) or the quick preset's lighter one.

    The reference's gradient-step budget becomes an epoch cap for ``rows`` rows of data
    (the trainer's hold-out is 20 %, at most 5000 rows; 256 rows per step).
    """
    if name == "reference":
        if ref_max_steps is None:
            return EnsembleConfig(), TrainerConfig()
        defaults = TrainerConfig()
        n_train = rows - min(int(rows * defaults.holdout_ratio), defaults.max_holdout)
        per_epoch = math.ceil(n_train / defaults.batch_size)
        return EnsembleConfig(), TrainerConfig(max_epochs=math.ceil(ref_max_steps / per_epoch))
    return EnsembleConfig(hidden_sizes=(128, 128, 128)), TrainerConfig(max_epochs=10)


def zero_change_rmse(test: Transitions, starts: np.ndarray) -> np.ndarray:
    """[K_MAX, 8]: RMSE of predicting ``s_{t+k} = s_t``."""
    out = np.zeros((K_MAX, OBS_DIM))
    for k in range(K_MAX):
        diff = test.next_obs[starts + k] - test.obs[starts]
        out[k] = np.sqrt((diff**2).mean(axis=0))
    return out


def rollout_throughput(
    model: GaussianEnsemble,
    start_obs: np.ndarray,
    policy: Callable[[np.ndarray], np.ndarray],
    length: int,
    rounds: int,
) -> tuple[float, float]:
    """Median states x steps per second of ``branched_rollout``, and the policy's time share."""
    rates, shares = [], []
    spent = [0.0]

    def timed_policy(obs: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        action = policy(obs)
        spent[0] += time.perf_counter() - t0
        return action

    for r in range(rounds):
        spent[0] = 0.0

        env = ModelEnv(
            model,
            lambda o: arm_termination(o, 50.0),
            "ts1",
            noise=True,
            generator=torch.Generator().manual_seed(r),
        )
        t0 = time.perf_counter()
        batch = branched_rollout(env, timed_policy, start_obs, length)
        wall = time.perf_counter() - t0
        rates.append(len(batch) / wall)
        shares.append(spent[0] / wall)
    return statistics.median(rates), statistics.median(shares)


# ----------------------------------------------------------------------------------------------
# Markdown
# ----------------------------------------------------------------------------------------------


def sci(v: float) -> str:
    """Compact scientific notation (``3.1e-9``)."""
    return f"{v:.1e}".replace("e-0", "e-").replace("e+0", "e")


def one_step_table(
    rows: list[Accuracy], var: dict[str, np.ndarray], floor: dict[str, np.ndarray]
) -> list[str]:
    dims = [0, 1, 4, 5, 2, 3, 6, 7]
    head = " | ".join(f"Δ{LABELS[d]}" for d in dims)
    lines = [
        f"| policy | real steps | model | {head} | r | trainer hold-out MSE (elites) |"
        " epochs (cap) | drop over last 10 epochs | train time [s] |",
        "|---|---:|---|" + "---:|" * (len(dims) + 5),
    ]
    for behaviour in var:
        cells = " | ".join(sci(var[behaviour][d]) for d in [*dims, OBS_DIM])
        lines.append(f"| {behaviour} | — | variance of the target | {cells} | | | | |")
        cells = " | ".join(sci(floor[behaviour][d]) for d in [*dims, OBS_DIM])
        lines.append(f"| {behaviour} | — | disturbance noise floor | {cells} | | | | |")
        for a in rows:
            if a.behaviour != behaviour:
                continue
            elites = a.report.elites
            elite_mse = float(np.mean([a.report.holdout_mse[i] for i in elites]))
            cells = " | ".join(sci(a.one_step_mse[d]) for d in [*dims, OBS_DIM])
            hist = np.asarray(a.report.holdout_mse_history)[:, elites].mean(axis=1)
            back = hist[max(0, len(hist) - 11)]
            drop = f"{100 * (1 - hist[-1] / back):.1f} %"
            cap = "" if a.max_epochs is None else f" ({a.max_epochs})"
            lines.append(
                f"| {behaviour} | {a.steps:,} | {a.model} | {cells} | {sci(elite_mse)} |"
                f" {a.report.epochs}{cap} | {drop} | {a.report.wall_time_s:.0f} |"
            )
    return lines


def nmse_table(rows: list[Accuracy], var: dict[str, np.ndarray]) -> list[str]:
    dims = [0, 1, 4, 5, OBS_DIM]
    head = " | ".join(f"Δ{LABELS[d]}" if d < OBS_DIM else "r" for d in dims)
    lines = [
        f"| policy | real steps | model | {head} | Δq_d, Δq̇_d (max) |",
        "|---|---:|---|" + "---:|" * (len(dims) + 1),
    ]
    for a in rows:
        n = a.one_step_mse / var[a.behaviour]
        cells = " | ".join(f"{100 * n[d]:.2f}" for d in dims)
        worst = 100 * n[[2, 3, 6, 7]].max()
        lines.append(f"| {a.behaviour} | {a.steps:,} | {a.model} | {cells} | {worst:.3f} |")
    return lines


def noise_table(rows: list[Accuracy], floor: dict[str, np.ndarray]) -> list[str]:
    """Predicted aleatoric std (what TS1 adds per step) against the real one-step error."""
    dims = [0, 1, 4, 5, OBS_DIM]
    units = {0: "mrad", 1: "mrad", 4: "rad/s", 5: "rad/s", OBS_DIM: ""}
    scale = {0: 1e3, 1: 1e3, 4: 1.0, 5: 1.0, OBS_DIM: 1.0}
    head = " | ".join(f"Δ{LABELS[d]} [{units[d]}]" if d < OBS_DIM else "r" for d in dims)
    lines = [
        f"| policy | real steps | model | {head} | smallest log-variance (hold-out) |",
        "|---|---:|---|" + "---:|" * (len(dims) + 1),
    ]
    for behaviour in floor:
        cells = " | ".join(f"{scale[d] * math.sqrt(floor[behaviour][d]):.3g}" for d in dims)
        lines.append(f"| {behaviour} | — | disturbance noise floor σ | {cells} | |")
        for a in rows:
            if a.behaviour != behaviour:
                continue
            cells = " | ".join(
                f"{scale[d] * a.aleatoric_std[d]:.3g} / {scale[d] * a.one_step_mse[d] ** 0.5:.3g}"
                for d in dims
            )
            lines.append(
                f"| {behaviour} | {a.steps:,} | {a.model} | {cells} | {a.report.logvar_min:.2f} |"
            )
    return lines


def kstep_table(rows: list[Accuracy], baseline: dict[str, np.ndarray], which: str) -> list[str]:
    ks = " | ".join(f"q₁ / q₂, k={k} [mrad]" for k in KS)
    kv = " | ".join(f"q̇₁ / q̇₂, k={k} [rad/s]" for k in KS)
    lines = [
        f"| policy | real steps | model | {ks} | {kv} | r, k=1 / 5 / 20 |"
        " q_d₁ / q_d₂, k=20 [mrad] |" + (" diverged by k=20 |" if which == "ts1" else ""),
        "|---|---:|---|" + "---:|" * (2 * len(KS) + 2 + (which == "ts1")),
    ]

    def cells(err: np.ndarray, reward: bool) -> str:
        qs = [f"{1e3 * err[k - 1, 0]:.2f} / {1e3 * err[k - 1, 1]:.2f}" for k in KS]
        vs = [f"{err[k - 1, 4]:.3f} / {err[k - 1, 5]:.3f}" for k in KS]
        r = " / ".join(f"{err[k - 1, OBS_DIM]:.4f}" for k in KS) if reward else "—"
        qd = f"{1e3 * err[K_MAX - 1, 2]:.2f} / {1e3 * err[K_MAX - 1, 3]:.2f}"
        return " | ".join([*qs, *vs, r, qd])

    for behaviour, base in baseline.items():
        lines.append(
            f"| {behaviour} | — | nothing moves (s_t+k = s_t) | {cells(base, False)} |"
            + (" |" if which == "ts1" else "")
        )
        for a in rows:
            if a.behaviour != behaviour:
                continue
            err = a.kstep_mean if which == "mean" else a.kstep_ts1
            extra = f" {100 * a.diverged_ts1:.1f} % |" if which == "ts1" else ""
            lines.append(f"| {behaviour} | {a.steps:,} | {a.model} | {cells(err, True)} |{extra}")
    return lines


def plot(rows: list[Accuracy], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    ks = np.arange(1, K_MAX + 1)
    styles = {"reference": "-", "quick": "--"}
    for col, behaviour in enumerate(("iid", "held")):
        for a in rows:
            if a.behaviour != behaviour:
                continue
            label = f"{a.model}, {a.steps // 1000}k"
            color = {5000: "C0", 20000: "C1", 50000: "C2"}.get(a.steps, "C3")
            q = 1e3 * a.kstep_mean[:, [0, 1]].mean(axis=1)
            v = a.kstep_mean[:, [4, 5]].mean(axis=1)
            axes[0, col].plot(ks, q, styles[a.model], color=color, label=label)
            axes[1, col].plot(ks, v, styles[a.model], color=color, label=label)
        axes[0, col].set_title(f"behaviour: {behaviour} (mixture mean, open loop)")
        axes[0, col].set_ylabel("RMSE of q, mean of joints [mrad]")
        axes[1, col].set_ylabel("RMSE of q̇, mean of joints [rad/s]")
        axes[1, col].set_xlabel("k (steps of 10 ms)")
        for ax in axes[:, col]:
            ax.set_yscale("log")
            ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/model_accuracy.md"))
    parser.add_argument("--sizes", type=int, nargs="+", default=[5_000, 20_000, 50_000])
    parser.add_argument("--behaviours", nargs="+", default=["iid", "held"])
    parser.add_argument("--models", nargs="+", default=["reference", "quick"])
    parser.add_argument("--hold-steps", type=int, default=100)
    parser.add_argument("--test-episodes", type=int, default=2)
    parser.add_argument("--starts", type=int, default=2000)
    parser.add_argument(
        "--ref-max-steps",
        type=int,
        default=6000,
        help="gradient-step budget of the reference model, as an epoch cap (0: none)",
    )
    parser.add_argument("--rollout-states", type=int, default=100_000)
    parser.add_argument("--rollout-rounds", type=int, default=3)
    parser.add_argument("--no-plot", action="store_true")
    args = parser.parse_args()
    configure_torch()  # one thread and flushed subnormals, as `cmpo train` runs
    load_at_start = os.getloadavg()
    t_start = time.perf_counter()

    largest = max(args.sizes)
    train_data, test_data, starts = {}, {}, {}
    for behaviour in args.behaviours:
        train_data[behaviour] = collect(behaviour, largest, 0, args.hold_steps, twin=False)
        test_data[behaviour] = collect(
            behaviour, 5000 * args.test_episodes, 1000, args.hold_steps, twin=True
        )
        starts[behaviour] = start_indices(test_data[behaviour], args.starts, seed=0)
    t_data = time.perf_counter() - t_start
    print(f"data collected in {t_data:.0f} s", flush=True)

    var, floor, baseline = {}, {}, {}
    for behaviour, test in test_data.items():
        target = np.concatenate([test.next_obs - test.obs, test.reward[:, None]], axis=1)
        var[behaviour] = target.var(axis=0)
        assert test.twin_next_obs is not None and test.twin_reward is not None
        twin = np.concatenate([test.twin_next_obs - test.obs, test.twin_reward[:, None]], axis=1)
        floor[behaviour] = 0.5 * ((target - twin) ** 2).mean(axis=0)
        baseline[behaviour] = zero_change_rmse(test, starts[behaviour])

    rows: list[Accuracy] = []
    models: dict[tuple[str, int, str], GaussianEnsemble] = {}
    for behaviour in args.behaviours:
        for steps in args.sizes:
            buffer = train_data[behaviour].buffer(steps)
            for name in args.models:
                ens_cfg, tr_cfg = model_settings(name, steps, args.ref_max_steps or None)
                model = GaussianEnsemble(OBS_DIM + ACT_DIM, OBS_DIM + 1, ens_cfg, seed=0)
                report = ModelTrainer(model, tr_cfg, seed=0).train(*model_data(buffer))
                one, k_mean, k_ts1, diverged, aleatoric = evaluate(
                    model, test_data[behaviour], starts[behaviour]
                )
                rows.append(
                    Accuracy(
                        behaviour,
                        steps,
                        name,
                        report,
                        one,
                        k_mean,
                        k_ts1,
                        diverged,
                        aleatoric,
                        tr_cfg.max_epochs if name == "reference" else None,
                    )
                )
                models[behaviour, steps, name] = model
                print(
                    f"{behaviour} {steps} {name}: {report.epochs} epochs, "
                    f"{report.wall_time_s:.0f} s, k=20 q rmse "
                    f"{1e3 * k_mean[-1, :2]} mrad",
                    flush=True,
                )

    # (b) rollout throughput
    rng = np.random.default_rng(0)
    pool = train_data[args.behaviours[0]]
    start_obs = pool.obs[rng.integers(0, len(pool.obs), args.rollout_states)]
    env = make_env()
    actor = SAC(env.observation_space, env.action_space, SACConfig(), seed=0)
    uniform_rng = np.random.default_rng(1)

    def uniform(obs: np.ndarray) -> np.ndarray:
        return uniform_rng.uniform(-1.0, 1.0, (len(obs), ACT_DIM)).astype(np.float32)

    def sac_policy(obs: np.ndarray) -> np.ndarray:
        return actor.act(obs)

    throughput = []
    for name in args.models:
        model = models[args.behaviours[0], largest, name]
        for policy_name, policy in (
            ("uniform random", uniform),
            ("SAC actor (2 x 256)", sac_policy),
        ):
            for length in (1, 5):
                rate, share = rollout_throughput(
                    model, start_obs, policy, length, args.rollout_rounds
                )
                throughput.append((name, policy_name, length, rate, share))
                print(f"rollout {name} {policy_name} k={length}: {rate:,.0f}/s", flush=True)
    total = time.perf_counter() - t_start

    ens_ref = EnsembleConfig()
    caps = ", ".join(
        f"{model_settings('reference', s, args.ref_max_steps or None)[1].max_epochs} at {s:,}"
        for s in args.sizes
    )
    lines = [
        "# World-model accuracy on the arm, and rollout throughput (issue 4)",
        "",
        *machine_report(sys.argv, load_at_start),
        f"- Total wall time {total / 60:.1f} min (data collection {t_data:.0f} s)",
        f"- Data: `basic`, disturbance_prob 0.75, 50 s episodes (5000 steps). Behaviour"
        f" policies: `iid` = uniform random gains (action box [-1, 1]^6) drawn at every step;"
        f" `held` = uniform random gains held for {args.hold_steps} steps"
        f" ({args.hold_steps / 100:g} s). Training data: one stream per policy (episode seeds"
        f" 0, 1, ...), nested prefixes of {', '.join(f'{s:,}' for s in args.sizes)} steps."
        f" Evaluation: {args.test_episodes} separate episodes per policy (seeds 1000, ...),"
        f" {len(next(iter(starts.values())))} k-step start states.",
        f"- Models, trained from scratch on each prefix: `reference` = EnsembleConfig()"
        f" ({ens_ref.ensemble_size} members, {len(ens_ref.hidden_sizes)} x"
        f" {ens_ref.hidden_sizes[0]} SiLU, {ens_ref.num_elites} elites) with TrainerConfig("
        f"max_epochs=cap) (early stopping, patience 5, 1 %; 20 % hold-out, at most 5000 rows;"
        f" the cap is {args.ref_max_steps} gradient steps of 256 rows per member, as epochs:"
        f" {caps}); `quick` = EnsembleConfig(hidden_sizes=(128, 128, 128)) with"
        f" TrainerConfig(max_epochs=10) (the quick preset's).",
        "",
        "## One-step hold-out MSE of (Δs, r) on the evaluation episodes",
        "",
        "Mixture mean of the elites. Units: rad² for Δq, (rad/s)² for Δq̇, reward²."
        " 'variance of the target' is the MSE of predicting each target's mean; 'disturbance"
        " noise floor' is the part of it no model of (s, a) can remove (see the script's"
        " docstring). 'trainer hold-out MSE' is the trainer's own score (random 20 % of the"
        " training rows, mean over 9 targets and the elites).",
        "",
        *one_step_table(rows, var, floor),
        "",
        "Normalised: one-step MSE / variance of the target, in % (fraction of variance"
        " unexplained).",
        "",
        *nmse_table(rows, var),
        "",
        "Predicted noise against the real error, per target: `σ predicted (root of the elites'"
        " mean variance: what TS1 adds per step) / RMSE of the mixture mean`; the floor row gives"
        " the σ of the disturbance alone.",
        "",
        *noise_table(rows, floor),
        "",
        "## k-step open-loop RMSE (predicted against real state after k steps, same actions)",
        "",
        "Per joint, `joint 1 / joint 2`; the reward column is the RMSE of the reward of step k;"
        " `q_d` is the desired trajectory, which the model must also carry (a known rotation,"
        " `q_d = (sin t, cos t)`). Mixture mean of the elites, no noise (the model's best"
        " guess):",
        "",
        *kstep_table(rows, baseline, "mean"),
        "",
        "MBPO's rollouts (TS1: a random elite per sample per step, plus sampled noise); the"
        " real trajectory carries its own disturbance noise, so this RMSE includes both:",
        "",
        *kstep_table(rows, baseline, "ts1"),
        "",
        f"## Rollout throughput: `branched_rollout` of {args.rollout_states:,} start states",
        "",
        f"Models trained on {largest:,} `{args.behaviours[0]}` steps; TS1 with noise,"
        f" termination `|q̇| > 50`; median of {args.rollout_rounds} rounds; one thread.",
        "",
        "| model | policy | k | states × steps / s | policy's share of the time |",
        "|---|---|---:|---:|---:|",
        *(
            f"| {m} | {p} | {k} | {rate:,.0f} | {100 * share:.0f} % |"
            for m, p, k, rate, share in throughput
        ),
        "",
    ]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    if not args.no_plot:
        figure = args.out.with_suffix(".png")
        plot(rows, figure)
        print(f"wrote {args.out} and {figure}")


if __name__ == "__main__":
    main()
