"""Verdicts and reports: ``OUT/<experiment>/report.md`` and the top-level ``OUT/REPORT.md``.

Each claim of SPEC §8 is split into **conditions**, each a comparison of numbers measured over
seeds, and every condition gets a status by one rule:

- **holds**: the 95 % bootstrap confidence interval of the compared quantity (a difference, a
  ratio, a slope) lies entirely on the claimed side;
- **weak**: the mean is on the claimed side but the interval reaches across;
- **fails**: the mean is on the other side;
- **missing**: a group has no finished run or evaluation.

A claim is **reproduced** when all its conditions hold, **not reproduced** when all fail,
**partly** otherwise, and **not measured** while any condition is missing. The conditions,
their numbers and the budget are written next to every verdict.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from cmpo.experiments.results import read_json
from cmpo.experiments.stats import (
    bootstrap_ci,
    bootstrap_diff_ci,
    bootstrap_ratio_ci,
    bootstrap_statistic_ci,
    summarize,
)
from cmpo.io import atomic_write_json, atomic_write_text

__all__ = [
    "ClaimResult",
    "Condition",
    "at_least",
    "at_most",
    "compare",
    "compare_statistic",
    "fmt",
    "markdown_table",
    "sign",
    "verdict",
    "verdict_table",
    "within",
    "write_experiment_report",
    "write_top_report",
]

ConditionStatus = Literal["holds", "weak", "fails", "missing"]
Verdict = Literal["reproduced", "partly", "not reproduced", "not measured"]

RULE = (
    "A condition **holds** when the 95 % bootstrap confidence interval (10 000 resamples of "
    "the seeds, seeded) of the compared quantity lies entirely on the claimed side, with at "
    "least 2 seeds in every group, is **weak** when only the mean does (or a group has a "
    "single seed), and **fails** otherwise; it is **missing** while a "
    "group has no finished run. A claim is **reproduced** when all its conditions hold, "
    "**not reproduced** when all fail, **partly** otherwise, and **not measured** while a "
    "condition is missing. Where the same agents are compared under two conditions (marked "
    "*paired by seed*), each seed's pair is resampled together. With 3 seeds the interval "
    "of a mean spans nearly the range of the seeds, so there **holds** means that every seed "
    "agrees; **fails** means the claimed side is not shown, not that the opposite is."
)


@dataclass(frozen=True)
class Condition:
    """One tested part of a claim, its status and the numbers that decide it."""

    text: str
    """What is tested, e.g. "CMPO's rmse on basic is below the tuned PID's"."""
    status: ConditionStatus
    """holds, weak, fails or missing (see the module's rule)."""
    numbers: str
    """The deciding numbers, with their intervals."""


def status_counts(conditions: Sequence[Condition]) -> str:
    """How many conditions hold, are weak, fail or are missing, e.g. ``"1 weak, 2 fails"``.

    >>> status_counts([Condition("a", "fails", ""), Condition("b", "weak", "")])
    '1 weak, 1 fails'
    """
    statuses = [c.status for c in conditions]
    return ", ".join(
        f"{statuses.count(k)} {k}" for k in ("holds", "weak", "fails", "missing") if k in statuses
    )


def verdict(conditions: Sequence[Condition]) -> Verdict:
    """The claim's verdict from its conditions (the module's rule).

    >>> c = lambda s: Condition("x", s, "")
    >>> verdict([c("holds"), c("holds")]), verdict([c("holds"), c("weak")])
    ('reproduced', 'partly')
    >>> verdict([c("fails"), c("fails")]), verdict([c("holds"), c("missing")])
    ('not reproduced', 'not measured')
    """
    statuses = [c.status for c in conditions]
    if not statuses or "missing" in statuses:
        return "not measured"
    if all(s == "holds" for s in statuses):
        return "reproduced"
    if all(s == "fails" for s in statuses):
        return "not reproduced"
    return "partly"


def fmt(value: float, scale: float = 1.0, digits: int = 3) -> str:
    """A number × ``scale`` with ``digits`` significant digits (``inf`` and NaN spelled out).

    >>> fmt(0.0012345, 1e3), fmt(math.inf), fmt(1234567.0)
    ('1.23', 'inf', '1.23e+06')
    """
    if math.isnan(value):
        return "n/a"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value * scale:.{digits}g}"


def _arr(x: ArrayLike) -> np.ndarray:
    """The finite samples of ``x`` (NaN: not measured; inf: never reached): :func:`_left_out`."""
    arr = np.asarray(x, dtype=np.float64).reshape(-1)
    return arr[np.isfinite(arr)]


def _pair(a: ArrayLike, b: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Both arrays where *both* are finite, so that ``a[i]`` and ``b[i]`` stay a pair."""
    xa = np.asarray(a, dtype=np.float64).reshape(-1)
    xb = np.asarray(b, dtype=np.float64).reshape(-1)
    if xa.size != xb.size:
        raise ValueError(f"paired samples need equal sizes, got {xa.size} and {xb.size}")
    keep = np.isfinite(xa) & np.isfinite(xb)
    return xa[keep], xb[keep]


def _left_out(
    raw: Sequence[ArrayLike], kept: Sequence[np.ndarray], names: Sequence[str], paired: bool = False
) -> str:
    """What a condition's numbers add when samples were not finite and so left out.

    A condition is computed on the finite samples only; the count of the others is written
    next to the numbers, so that a group whose seeds never got there is not read as complete.
    ``paired``: ``raw[0]`` and ``kept[0]`` are the first group of pairs (a pair goes when
    either of its samples is not finite).

    >>> _left_out([[1.0, math.nan, math.inf], [2.0]], [np.array([1.0]), np.array([2.0])], "ab")
    '; left out as not finite: 2 of 3 samples of a'
    >>> _left_out([[1.0, math.nan]], [np.array([1.0])], ["a"], paired=True)
    '; left out as not finite: 1 of 2 seed pairs'
    >>> _left_out([[1.0]], [np.array([1.0])], ["a"])
    ''
    """
    if paired:
        total = np.asarray(raw[0], dtype=np.float64).size
        gone = total - kept[0].size
        return f"; left out as not finite: {gone} of {total} seed pairs" if gone else ""
    parts = []
    for x, k, name in zip(raw, kept, names, strict=True):
        total = np.asarray(x, dtype=np.float64).size
        if total > k.size:
            parts.append(f"{total - k.size} of {total} samples of {name}")
    return f"; left out as not finite: {', '.join(parts)}" if parts else ""


#: Fewest samples in every group for a condition to *hold*: one seed's bootstrap interval has
#: zero width, so a single seed can show at most the direction ("weak").
MIN_SAMPLES_TO_HOLD = 2


def _side(
    low: float, high: float, mean: float, want_positive: bool, n: int = MIN_SAMPLES_TO_HOLD
) -> ConditionStatus:
    """The status of an interval ``[low, high]`` around ``mean``; ``n``: the smallest group.

    >>> _side(0.5, 1.0, 0.7, True), _side(0.5, 1.0, 0.7, True, n=1), _side(-1, 1, 0.1, True)
    ('holds', 'weak', 'weak')
    """
    if want_positive:
        status: ConditionStatus = "holds" if low > 0 else ("weak" if mean > 0 else "fails")
    else:
        status = "holds" if high < 0 else ("weak" if mean < 0 else "fails")
    return "weak" if status == "holds" and n < MIN_SAMPLES_TO_HOLD else status


def _summary_text(name: str, x: np.ndarray, scale: float, unit: str) -> str:
    s = summarize(x)
    return f"{name} {s.format(scale)}{unit} (n={s.n})"


def compare(
    text: str,
    a: ArrayLike,
    b: ArrayLike,
    better: Literal["lower", "higher"],
    names: tuple[str, str],
    scale: float = 1.0,
    unit: str = "",
    paired: bool = False,
) -> Condition:
    """Whether ``a`` is ``better`` (lower or higher) than ``b``: the difference of means.

    With ``paired``, ``a[i]`` and ``b[i]`` are the same seed under two conditions and the
    bootstrap resamples the pairs (:func:`~cmpo.experiments.stats.bootstrap_diff_ci`).

    >>> compare("a below b", [1.0, 1.1], [2.0, 2.1], "lower", ("A", "B")).status
    'holds'
    >>> compare("a below b", [1.0, 3.0], [2.0, 2.1], "lower", ("A", "B")).status
    'weak'
    >>> compare("a below b", [], [2.0], "lower", ("A", "B")).status
    'missing'
    >>> compare("a below b", [1.0], [2.0, 2.1], "lower", ("A", "B")).status  # one seed
    'weak'
    """
    xa, xb = _pair(a, b) if paired else (_arr(a), _arr(b))
    if xa.size == 0 or xb.size == 0:
        return Condition(
            text,
            "missing",
            f"no finished runs for {names[0] if xa.size == 0 else names[1]}"
            f"{_left_out([a, b], [xa, xb], names, paired)}",
        )
    diff = float(xa.mean() - xb.mean())
    low, high = bootstrap_diff_ci(xa, xb, paired=paired)
    status = _side(low, high, diff, better == "higher", min(xa.size, xb.size))
    numbers = (
        f"{_summary_text(names[0], xa, scale, unit)} vs "
        f"{_summary_text(names[1], xb, scale, unit)}; "
        f"difference {fmt(diff, scale)} [{fmt(low, scale)}, {fmt(high, scale)}]{unit}"
        f"{' (paired by seed)' if paired else ''}"
        f"{_left_out([a, b], [xa, xb], names, paired)}"
    )
    return Condition(text, status, numbers)


def within(
    text: str,
    a: ArrayLike,
    b: ArrayLike,
    tolerance: float,
    names: tuple[str, str],
    paired: bool = False,
) -> Condition:
    """Whether ``mean(a) / mean(b)`` lies within ``1 ± tolerance`` ("similar").

    ``paired`` as in :func:`compare`: the same seeds under two conditions, resampled as pairs.

    >>> within("similar", [1.0, 1.0], [1.1, 1.1], 0.25, ("A", "B")).status
    'holds'
    >>> within("similar", [2.0, 2.0], [1.0, 1.0], 0.25, ("A", "B")).status
    'fails'
    """
    xa, xb = _pair(a, b) if paired else (_arr(a), _arr(b))
    if xa.size == 0 or xb.size == 0:
        return Condition(
            text,
            "missing",
            f"no finished runs for one of the groups{_left_out([a, b], [xa, xb], names, paired)}",
        )
    if np.any(xb <= 0):
        return Condition(text, "fails", f"{names[1]} has non-positive values {xb.tolist()}")
    ratio = float(xa.mean() / xb.mean())
    low, high = bootstrap_ratio_ci(xa, xb, paired=paired)
    lo_ok, hi_ok = 1.0 - tolerance, 1.0 + tolerance
    if lo_ok <= low and high <= hi_ok and min(xa.size, xb.size) >= MIN_SAMPLES_TO_HOLD:
        status: ConditionStatus = "holds"
    elif lo_ok <= ratio <= hi_ok:
        status = "weak"
    else:
        status = "fails"
    numbers = (
        f"{names[0]}/{names[1]} = {fmt(ratio, digits=4)} [{fmt(low, digits=4)}, "
        f"{fmt(high, digits=4)}]"
        f"{' (paired by seed)' if paired else ''}, accepted {fmt(lo_ok)}–{fmt(hi_ok)}"
        f"{_left_out([a, b], [xa, xb], names, paired)}"
    )
    return Condition(text, status, numbers)


def at_least(
    text: str, samples: ArrayLike, bound: float, name: str, scale: float = 1.0, unit: str = ""
) -> Condition:
    """Whether the mean of ``samples`` is at least ``bound`` (``at_most`` by negating).

    >>> at_least("ratio >= 0.1", [0.5, 0.6], 0.1, "ratio").status
    'holds'
    >>> at_least("ratio >= 0.1", [0.05, 0.06], 0.1, "ratio").status
    'fails'
    >>> at_least("ratio >= 0.1", [0.1, 0.1], 0.1, "ratio").status  # on the bound
    'weak'
    """
    return _against_bound(text, samples, bound, name, scale, unit, above=True)


def at_most(
    text: str, samples: ArrayLike, bound: float, name: str, scale: float = 1.0, unit: str = ""
) -> Condition:
    """Whether the mean of ``samples`` is at most ``bound``.

    >>> at_most("ratio <= 1.25", [1.0, 1.1], 1.25, "ratio").status
    'holds'
    >>> at_most("ratio <= 1.25", [1.0, 1.4], 1.25, "ratio").status   # mean 1.2, CI to 1.4
    'weak'
    >>> at_most("ratio <= 1.25", [1.2, 1.4], 1.25, "ratio").status
    'fails'
    >>> at_most("ratio <= 1.25", [1.25, 1.25], 1.25, "ratio").status  # on the bound
    'weak'
    """
    return _against_bound(text, samples, bound, name, scale, unit, above=False)


def _against_bound(
    text: str,
    samples: ArrayLike,
    bound: float,
    name: str,
    scale: float,
    unit: str,
    above: bool,
) -> Condition:
    """:func:`at_least` (``above``) or :func:`at_most`: the mean's CI against ``bound``."""
    x = _arr(samples)
    if x.size == 0:
        return Condition(
            text, "missing", f"no finished runs for {name}{_left_out([samples], [x], [name])}"
        )
    low, high = bootstrap_ci(x)
    mean = float(x.mean())
    status = _side(low - bound, high - bound, mean - bound, above, x.size)
    if mean == bound:  # on the bound: met, but by no margin, either way
        status = "weak"
    numbers = (
        f"{name} {fmt(mean, scale)} [{fmt(low, scale)}, {fmt(high, scale)}]{unit} "
        f"(n={x.size}), bound {fmt(bound, scale)}{unit}{_left_out([samples], [x], [name])}"
    )
    return Condition(text, status, numbers)


def sign(
    text: str,
    samples: ArrayLike,
    positive: bool,
    name: str,
    scale: float = 1.0,
    unit: str = "",
) -> Condition:
    """Whether ``samples`` (e.g. per-seed slopes) are positive (or negative) on average.

    >>> sign("rises", [0.2, 0.3, 0.1], True, "slope").status
    'holds'
    >>> sign("rises", [0.2, -0.3, 0.2], True, "slope").status
    'weak'
    """
    x = _arr(samples)
    if x.size == 0:
        return Condition(
            text, "missing", f"no finished runs for {name}{_left_out([samples], [x], [name])}"
        )
    low, high = bootstrap_ci(x)
    mean = float(x.mean())
    status = _side(low, high, mean, positive, x.size)
    numbers = (
        f"{name} {fmt(mean, scale)} [{fmt(low, scale)}, {fmt(high, scale)}]{unit} (n={x.size})"
        f"{_left_out([samples], [x], [name])}"
    )
    return Condition(text, status, numbers)


def compare_statistic(
    text: str,
    statistic: Any,
    groups: Sequence[ArrayLike],
    positive: bool,
    description: str,
) -> Condition:
    """Whether ``statistic(groups)`` is positive (or negative), bootstrapping each group.

    ``statistic`` maps a list of sample arrays to a float; used for differences of spreads.

    >>> diff = lambda g: float(g[0].mean() - g[1].mean())
    >>> compare_statistic("a above b", diff, [[3.0, 3.1], [1.0, 1.1]], True, "a − b").status
    'holds'
    """
    arrays = [_arr(g) for g in groups]
    dropped = _left_out(groups, arrays, [f"group {i + 1}" for i in range(len(arrays))])
    if any(a.size == 0 for a in arrays):
        return Condition(text, "missing", f"no finished runs for one of the groups{dropped}")
    value = float(statistic(arrays))
    low, high = bootstrap_statistic_ci(statistic, arrays)
    status = _side(low, high, value, positive, min(a.size for a in arrays))
    return Condition(
        text, status, f"{description} = {fmt(value)} [{fmt(low)}, {fmt(high)}]{dropped}"
    )


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    r"""A GitHub markdown table (a ``|`` inside a cell is escaped).

    >>> print(markdown_table(["a", "max|e|"], [[1, "x"]]))
    | a | max\|e\| |
    |---|---|
    | 1 | x |
    """

    def cell(value: Any) -> str:  # a bare | would end the cell (max|e|, |e| ≤ band)
        return re.sub(r"(?<!\\)\|", r"\\|", str(value)).replace("\n", " ")

    lines = ["| " + " | ".join(cell(h) for h in header) + " |"]
    lines.append("|" + "---|" * len(header))
    lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


@dataclass
class ClaimResult:
    """A claim of SPEC §8 as measured: conditions, table, figures and verdict."""

    claim: str
    """Claim id, C1 … C11."""
    statement: str
    """The claim, as SPEC §8 words it."""
    paper_figure: str
    """The paper's figure it reproduces, e.g. "Fig. 4"."""
    conditions: list[Condition]
    """The tested parts of the claim."""
    table: str = ""
    """Markdown table of the numbers per group."""
    figures: list[str] = field(default_factory=list)
    """PNG file names, relative to the experiment folder."""
    notes: str = ""
    """How the claim was measured (metrics, thresholds)."""

    @property
    def verdict(self) -> Verdict:
        """The verdict by the module's rule."""
        return verdict(self.conditions)

    def to_dict(self) -> dict[str, Any]:
        """Plain data for ``claims.json``."""
        data = asdict(self)
        data["verdict"] = self.verdict
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ClaimResult:
        """Inverse of :meth:`to_dict` (the verdict is recomputed)."""
        return cls(
            claim=data["claim"],
            statement=data["statement"],
            paper_figure=data["paper_figure"],
            conditions=[Condition(**c) for c in data["conditions"]],
            table=data.get("table", ""),
            figures=list(data.get("figures", [])),
            notes=data.get("notes", ""),
        )

    def markdown(self, figure_prefix: str = "", level: int = 2) -> str:
        """The claim's section: verdict, conditions, table and figures."""
        hashes = "#" * level
        lines = [
            f"{hashes} {self.claim} ({self.paper_figure}): {self.statement}",
            "",
            f"**Verdict: {self.verdict}** ({status_counts(self.conditions)}; "
            f"{len(self.conditions)} condition{'s' if len(self.conditions) != 1 else ''}).",
            "",
            markdown_table(
                ["condition", "status", "numbers (mean [95 % CI])"],
                [[c.text, c.status, c.numbers] for c in self.conditions],
            ),
            "",
        ]
        if self.notes:
            lines += [self.notes, ""]
        if self.table:
            lines += [self.table, ""]
        for fig in self.figures:
            lines += [f"![{self.claim}: {fig}]({figure_prefix}{fig})", ""]
        return "\n".join(lines)


def _budget_lines(budget: dict[str, Any]) -> list[str]:
    wall = budget.get("wall_time_s", 0.0)
    lines = [
        f"- budget: {budget.get('budget', '')}; seeds {budget.get('seeds', '')}",
        f"- runs: {budget.get('runs_done', 0)} of {budget.get('runs', 0)} finished, "
        f"{budget.get('env_steps', 0):,} env steps in all; evaluations: "
        f"{budget.get('evals_done', 0)} of {budget.get('evals', 0)}",
        f"- wall-clock: {wall / 3600:.2f} h ({wall:.0f} s) of training, summed over the runs' "
        "summary.json"
        + (
            f"; this invocation (its jobs) {invocation:.0f} s"
            if (invocation := float(budget.get("invocation_s", 0.0))) >= 1
            else ""
        ),
        f"- machine (runs): {budget.get('machine', '')}; report written on "
        f"{budget.get('report_machine', '')}",
    ]
    if budget.get("code"):
        lines.append(f"- code the runs were trained with (summary.json): {budget['code']}")
    if budget.get("interim"):
        lines.append(
            "- **interim report** (`--report-only`): verdicts from the runs finished so far; "
            "the experiment is still running"
        )
    failed = budget.get("failed", [])
    if failed:
        lines.append(f"- **failed or blocked ({len(failed)})**: " + "; ".join(failed))
    return lines


def write_experiment_report(
    folder: Path,
    name: str,
    claims: Sequence[ClaimResult],
    budget: dict[str, Any],
    command: str,
) -> Path:
    """Write ``folder/report.md`` and ``folder/claims.json``; returns the report's path."""
    folder.mkdir(parents=True, exist_ok=True)
    ids = ", ".join(c.claim for c in claims)
    lines = [f"# Experiment `{name}` ({ids})", "", f"`{command}`", ""]
    lines += [*_budget_lines(budget), ""]
    lines += [
        markdown_table(
            ["claim", "verdict", "figure"],
            [[c.claim, f"**{c.verdict}**", c.paper_figure] for c in claims],
        ),
        "",
    ]
    for claim in claims:
        lines.append(claim.markdown())
    lines += ["## Verdict rule", "", RULE, ""]
    path = atomic_write_text(folder / "report.md", "\n".join(lines))
    atomic_write_json(
        folder / "claims.json",
        {
            "experiment": name,
            "command": command,
            "budget": budget,
            "claims": [c.to_dict() for c in claims],
        },
    )
    return path


def _claim_order(claim: str) -> int:
    digits = "".join(ch for ch in claim if ch.isdigit())
    return int(digits) if digits else 0


def _claim_entries(out: Path) -> list[tuple[str, dict[str, Any], ClaimResult]]:
    """``(experiment, claims.json data, claim)`` of every ``out/*/claims.json``, in claim order."""
    entries: list[tuple[str, dict[str, Any], ClaimResult]] = []
    for path in sorted(out.glob("*/claims.json")):
        data = read_json(path)
        assert data is not None  # globbed, so it exists
        for claim in data["claims"]:
            entries.append((path.parent.name, data, ClaimResult.from_dict(claim)))
    entries.sort(key=lambda e: _claim_order(e[2].claim))
    return entries


def verdict_table(out: Path, link_prefix: str = "") -> str:
    """The short verdict table of every claim measured under ``out`` (the README's).

    One row per claim: its statement, its verdict with how many conditions hold, are weak or
    fail, the finished runs and seeds, and a link ``{link_prefix}{experiment}/report.md``.
    """
    rows = []
    entries = _claim_entries(out)
    for exp, data, c in entries:
        counts = status_counts(c.conditions)
        budget = data.get("budget", {})
        rows.append(
            [
                c.claim,
                c.statement,
                f"**{c.verdict}** ({counts})",
                f"{budget.get('runs_done')}/{budget.get('runs')} runs, {budget.get('seeds')} seeds",
                f"[{exp}]({link_prefix}{exp}/report.md)",
            ]
        )
    # The paper's claims are SPEC §8's C1-C11; an own experiment's claims are its own.
    spec_only = all(re.fullmatch(r"C([1-9]|1[01])", c.claim) for _, _, c in entries)
    statement = "statement (SPEC §8)" if spec_only else "statement"
    return markdown_table(
        ["claim", statement, "verdict", "runs of its experiment", "experiment"], rows
    )


def write_top_report(out: Path) -> Path:
    """Write ``out/REPORT.md`` from every ``out/*/claims.json``, in claim order.

    Also writes ``out/VERDICTS.md``, the short :func:`verdict_table`.
    """
    entries = _claim_entries(out)
    atomic_write_text(out / "VERDICTS.md", verdict_table(out) + "\n")
    lines = [
        "# Reproduction report: the claims of SPEC §8",
        "",
        "Every number below is produced by `cmpo experiment …` from the run folders under "
        "`runs/` and `evals/`; re-running a command only re-plots what is done.",
        "",
        markdown_table(
            ["claim", "statement", "verdict", "deciding numbers", "experiment"],
            [
                [
                    c.claim,
                    c.statement,
                    f"**{c.verdict}**",
                    # one line per condition, none cut (a cut fell mid-number)
                    "<br>".join(f"{cond.status}: {cond.numbers}" for cond in c.conditions),
                    f"[{exp}]({exp}/report.md)",
                ]
                for exp, _, c in entries
            ],
        ),
        "",
    ]
    seen: set[str] = set()
    for exp, data, _ in entries:
        if exp in seen:
            continue
        seen.add(exp)
        lines += [f"**`{exp}`**: `{data.get('command', '')}`", ""]
        lines += [*_budget_lines(data.get("budget", {})), ""]
    for exp, _, claim in entries:
        lines.append(claim.markdown(figure_prefix=f"{exp}/"))
    lines += ["## Verdict rule", "", RULE, ""]
    return atomic_write_text(out / "REPORT.md", "\n".join(lines))
