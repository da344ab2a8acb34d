"""Speed: the batched ``GaussianEnsemble`` against a Python loop over B separate member MLPs.

Both sides: 7 members, 4 x 200 SiLU (``--hidden``; the quick preset's world model is
``--hidden 128 128 128``), input 14, output 9 means + 9 log-variances (soft-clamped by
per-member bounds), float32 on CPU, one torch thread, the same Adam (lr 1e-3, default foreach
implementation) on the loss of Eq. 15 plus the bound regulariser.

(a) training steps per second: forward + backward + Adam on 256 rows per member;
(b) inference samples per second: every member's mean and log-variance on the same 100,000
    inputs (no gradients), counted as 100,000 input rows;
(b') the same in chunks of 1,024 rows on both sides, as ``predict`` does;
(c) for reference, the batched model's ``predict(x, "ts1")`` on 100,000 raw inputs (only the 5
    elites are evaluated, plus normalisation and the per-sample member pick).

Rounds alternate between the two sides so that drifts in machine load hit both alike; medians
of the rounds and of the paired ratios are reported.

With ``--bf16`` both sides run under ``torch.autocast`` with bfloat16 (float32 weights and Adam,
bfloat16 matrix products: AMX on CPUs that have it); the table goes to ``ensemble_speed_bf16.md``.

Run: ``taskset -c 1 .venv/bin/python benchmarks/ensemble_speed.py``; on a GPU,
``.venv/bin/python benchmarks/ensemble_speed.py --device cuda`` (timings synchronise the
device; the issue's 3x target is a GPU-style expectation: on one CPU core both sides run at the
matrix products' own speed).
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from _offpolicy_loop import machine_report
from torch import Tensor, nn

from cmpo.cli import configure_torch
from cmpo.models import EnsembleConfig, GaussianEnsemble, gaussian_nll, soft_clamp_logvar

B, IN, OUT, HIDDEN, BATCH, N_INFER, CHUNK = 7, 14, 9, (200, 200, 200, 200), 256, 100_000, 1024


class LoopEnsemble(nn.Module):
    """The reference: B independent ``nn.Sequential`` MLPs, evaluated one after the other."""

    def __init__(self, hidden: tuple[int, ...] = HIDDEN) -> None:
        super().__init__()
        self.members = nn.ModuleList()
        for _ in range(B):
            layers: list[nn.Module] = []
            sizes = [IN, *hidden]
            for fan_in, fan_out in itertools.pairwise(sizes):
                layers += [nn.Linear(fan_in, fan_out), nn.SiLU()]
            layers.append(nn.Linear(sizes[-1], 2 * OUT))
            self.members.append(nn.Sequential(*layers))
        self.max_logvar = nn.Parameter(torch.full((B, 1, OUT), 0.5))
        self.min_logvar = nn.Parameter(torch.full((B, 1, OUT), -10.0))

    def forward(self, x: list[Tensor]) -> list[tuple[Tensor, Tensor]]:
        """Per member ``b``: ``(mean, logvar)`` of its own input ``x[b]``."""
        outs = []
        for b, member in enumerate(self.members):
            mean, raw = member(x[b]).split(OUT, dim=-1)
            outs.append((mean, soft_clamp_logvar(raw, self.min_logvar[b], self.max_logvar[b])))
        return outs


def batched_train_step(
    model: GaussianEnsemble, opt: torch.optim.Optimizer, x: Tensor, y: Tensor
) -> None:
    mean, logvar = model(x)
    loss = gaussian_nll(mean, logvar, y)
    loss = loss + 0.01 * (model.max_logvar.sum() - model.min_logvar.sum())
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


def loop_train_step(model: LoopEnsemble, opt: torch.optim.Optimizer, x: Tensor, y: Tensor) -> None:
    xs = list(x.unbind(0))
    loss = torch.zeros(())
    for b, (mean, logvar) in enumerate(model(xs)):
        loss = loss + gaussian_nll(mean.unsqueeze(0), logvar.unsqueeze(0), y[b])
    loss = loss + 0.01 * (model.max_logvar.sum() - model.min_logvar.sum())
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


def sync() -> None:
    """Wait for queued device work (timings on a GPU would measure only the launches)."""
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.synchronize()


def timed(fn: Callable[[], None], repeats: int) -> float:
    """Seconds per call of ``fn`` over ``repeats`` calls (after the caller's warm-up)."""
    sync()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    sync()
    return (time.perf_counter() - start) / repeats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train-rounds", type=int, default=7)
    parser.add_argument("--train-steps", type=int, default=40, help="steps per round")
    parser.add_argument("--infer-rounds", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--device", default="cpu", help="cpu, or cuda on a GPU machine")
    parser.add_argument("--bf16", action="store_true", help="autocast both sides to bfloat16")
    parser.add_argument(
        "--hidden", type=int, nargs="+", default=list(HIDDEN), help="hidden layer sizes"
    )
    args = parser.parse_args()
    hidden = tuple(args.hidden)
    if not hidden or min(hidden) < 1:
        parser.error(f"--hidden {args.hidden}: expected one or more positive layer sizes")
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        parser.error(f"--device {args.device}: this torch build sees no CUDA device")
    configure_torch()  # one thread and flushed subnormals, as `cmpo train` runs
    load_at_start = os.getloadavg()
    torch.manual_seed(0)

    batched = GaussianEnsemble(IN, OUT, EnsembleConfig(hidden_sizes=hidden), seed=0).to(device)
    loop = LoopEnsemble(hidden).to(device)
    opt_b = torch.optim.Adam(batched.parameters(), lr=1e-3)
    opt_l = torch.optim.Adam(loop.parameters(), lr=1e-3)
    x = torch.randn(B, BATCH, IN, device=device)
    y = torch.randn(B, BATCH, OUT, device=device)

    def cast() -> torch.autocast:
        return torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.bf16)

    def step_b() -> None:
        with cast():
            batched_train_step(batched, opt_b, x, y)

    def step_l() -> None:
        with cast():
            loop_train_step(loop, opt_l, x, y)

    x_inf = torch.randn(N_INFER, IN, device=device)

    def infer_b() -> None:
        with torch.no_grad(), cast():
            batched(x_inf)

    def infer_l() -> None:
        with torch.no_grad(), cast():
            loop([x_inf] * B)

    chunks = x_inf.split(CHUNK)

    def infer_b_chunked() -> None:
        with torch.no_grad(), cast():
            for c in chunks:
                batched(c)

    def infer_l_chunked() -> None:
        with torch.no_grad(), cast():
            for c in chunks:
                loop([c] * B)

    gen = torch.Generator(device=device).manual_seed(0)

    def predict_ts1() -> None:
        batched.predict(x_inf, "ts1", generator=gen)

    for fn in (step_b, step_l):
        timed(fn, 5)  # warm-up: allocator, Adam state
    for fn in (infer_b, infer_l, infer_b_chunked, infer_l_chunked, predict_ts1):
        timed(fn, 1)

    train_b, train_l, infer_rates_b, infer_rates_l, ts1_rates = [], [], [], [], []
    chunk_b: list[float] = []
    chunk_l: list[float] = []
    for _ in range(args.train_rounds):
        train_b.append(1.0 / timed(step_b, args.train_steps))
        train_l.append(1.0 / timed(step_l, args.train_steps))
    for _ in range(args.infer_rounds):
        infer_rates_b.append(N_INFER / timed(infer_b, 1))
        infer_rates_l.append(N_INFER / timed(infer_l, 1))
        chunk_b.append(N_INFER / timed(infer_b_chunked, 1))
        chunk_l.append(N_INFER / timed(infer_l_chunked, 1))
        ts1_rates.append(N_INFER / timed(predict_ts1, 1))

    flops_row = 2 * sum(a * b for a, b in itertools.pairwise([IN, *hidden, 2 * OUT]))
    step_flops = 3 * flops_row * BATCH * B

    def row(name: str, fast: list[float], slow: list[float], fmt: str) -> str:
        ratio = statistics.median(f / s for f, s in zip(fast, slow, strict=True))
        rounds = ", ".join(format(v, fmt) for v in fast) + " / "
        rounds += ", ".join(format(v, fmt) for v in slow)
        return (
            f"| {name} | {statistics.median(fast):{fmt}} | {statistics.median(slow):{fmt}} "
            f"| {ratio:.2f}x | {'yes' if ratio >= 3.0 else '**no**'} | {rounds} |"
        )

    train_ratio = statistics.median(b / lo for b, lo in zip(train_b, train_l, strict=True))
    met = "met" if train_ratio >= 3.0 else "not met"
    if device.type == "cpu":
        verdict = (
            "On one CPU thread both sides are bound by the matmuls themselves when their speeds"
            " are this close, and the loop's extra cost (7x more operator dispatches and"
            " autograd nodes) is a few milliseconds per step; mbrl-lib's ~2.5x comes from GPUs,"
            f" where launches dominate. The >= 3x training target is {met} here"
            f" ({train_ratio:.2f}x). Unchunked [{B}, {N_INFER // 1000}k, {max(hidden)}]"
            f" activations ({B * N_INFER * max(hidden) * 4 / 1e6:.0f} MB each) fall out of"
            " cache, which is why `predict` works in chunks."
        )
    else:
        verdict = f"The >= 3x training target is {met} on this device ({train_ratio:.2f}x)."
    lines = [
        "# Ensemble speed: batched `GaussianEnsemble` against a loop over member MLPs",
        "",
        *machine_report(sys.argv, load_at_start),
        f"- Device: {args.device}"
        + (f" ({torch.cuda.get_device_name(device)})" if device.type == "cuda" else ""),
        f"- Both sides: {B} members, hidden {' x '.join(map(str, hidden))} SiLU, input {IN},"
        f" output {OUT}"
        f" means + {OUT} log-variances, "
        + ("bfloat16 autocast (float32 weights)" if args.bf16 else "float32")
        + ", Adam 1e-3 (foreach), NLL of Eq. 15 + bound"
        " regulariser",
        "",
        "| measurement | batched (median) | loop (median) | batched / loop (median of paired"
        " ratios) | >= 3x | every round: batched / loop |",
        "|---|---:|---:|---:|:---:|---|",
        row(
            f"(a) training steps/s, {BATCH} rows per member, forward + backward + Adam,"
            f" {args.train_rounds} rounds of {args.train_steps}",
            train_b,
            train_l,
            ".1f",
        ),
        row(
            f"(b) inference input rows/s, all {B} members on {N_INFER:,} rows,"
            f" {args.infer_rounds} rounds",
            infer_rates_b,
            infer_rates_l,
            ",.0f",
        ),
        row(
            f"(b') the same in chunks of {CHUNK:,} rows on both sides (what `predict` does)",
            chunk_b,
            chunk_l,
            ",.0f",
        ),
        "",
        f"(c) `GaussianEnsemble.predict(x, 'ts1')` on {N_INFER:,} raw rows (5 elites, float64"
        f" z-scoring, member pick): median {statistics.median(ts1_rates):,.0f} rows/s"
        f" (rounds: {', '.join(f'{v:,.0f}' for v in ts1_rates)}).",
        "",
        "## Reading",
        "",
        f"One member's forward pass costs {flops_row / 1e3:.1f} kFLOP per row, so a training step"
        f" (forward + backward, about 3x) is {step_flops / 1e9:.2f} GFLOP: the batched side runs"
        f" at {step_flops * statistics.median(train_b) / 1e9:.0f} GFLOP/s and the loop at"
        f" {step_flops * statistics.median(train_l) / 1e9:.0f} GFLOP/s; chunked inference runs at"
        f" {flops_row * B * statistics.median(chunk_b) / 1e9:.0f} and"
        f" {flops_row * B * statistics.median(chunk_l) / 1e9:.0f} GFLOP/s. {verdict}",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    name = "ensemble_speed" + ("_bf16" if args.bf16 else "")
    if hidden != HIDDEN:
        name += "_h" + "-".join(map(str, hidden))
    (args.out / f"{name}.md").write_text(text)


if __name__ == "__main__":
    main()
