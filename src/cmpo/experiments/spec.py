"""Declaring runs: what an experiment trains and evaluates, and where each result lives.

A :class:`RunSpec` is one ``cmpo train`` run (algorithm × arm variant × seed × overrides,
optionally fine-tuned from another run); an :class:`EvalSpec` is one ``cmpo evaluate`` of a
classical controller or of a trained run's agent. Both are frozen and hashable, and their
folder names are derived from their fields alone, so that experiments sharing a run (every
experiment needs CMPO on ``basic``) share its folder and train it once. A :class:`Budget` is
the preset plus the overrides applied to every run (e.g. a tiny budget for tests); a
:class:`Layout` maps specs to absolute folders under the experiment's ``--out``::

    OUT/runs/<budget>/<run name>/      cmpo train folders
    OUT/evals/<budget>/<eval name>/    cmpo evaluate folders (metrics.json, trajectory.csv, …)
    OUT/logs/<budget>/<name>.log       the output of each attempt
    OUT/<experiment>/                  figures, report.md, claims.json
    OUT/REPORT.md                      every claim measured so far
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cmpo.algorithms import algorithm_names
from cmpo.engine.config import PRESETS, RunConfig, coerce, preset_config
from cmpo.envs.config import EVALUATION_DURATION
from cmpo.envs.presets import VARIANTS, arm_params
from cmpo.envs.reward import SPEC_REWARD

__all__ = [
    "Budget",
    "EvalSpec",
    "Layout",
    "Overrides",
    "Plan",
    "RunSpec",
    "apply_overrides",
    "config_value",
    "normalize_overrides",
    "override_args",
    "parse_override",
]

#: ``((dotted field, value), ...)``, sorted by field: hashable and order-independent.
Overrides = tuple[tuple[str, Any], ...]
#: Fields a :class:`RunSpec` sets itself; they are not overrides.
SPEC_FIELDS = ("algo", "env", "seed", "preset", "init_from")
CONTROLLERS = ("pid", "smc", "agent")
#: Folder names longer than this use a hash of the overrides instead of spelling them out.
MAX_SLUG = 80


# ------------------------------------------------------------------------- overrides
def _canonical_key(key: str) -> str:
    """``--sac.lr-actor`` / ``sac.lr-actor`` / ``sac.lr_actor`` → ``sac.lr_actor``."""
    return key.strip().lstrip("-").replace("-", "_")


def _field_hint(obj: Any, name: str, key: str) -> Any:
    names = [f.name for f in dataclasses.fields(obj)]
    if name not in names:
        raise ValueError(
            f"unknown override {key!r}: {type(obj).__name__} has no field {name!r}; "
            f"its fields are {', '.join(names)}"
        )
    return typing.get_type_hints(type(obj))[name]


def config_value(config: RunConfig, key: str) -> Any:
    """The value of the dotted field ``key`` (e.g. ``"sac.lr_actor"``) of ``config``.

    >>> config_value(RunConfig(), "sac.lr_actor")
    0.0003
    """
    obj: Any = config
    for name in _canonical_key(key).split("."):
        _field_hint(obj, name, key)
        obj = getattr(obj, name)
    return obj


def _set_all(obj: Any, tree: dict[str, Any]) -> Any:
    """``obj`` with the fields of ``tree`` set in one ``replace`` per section.

    ``tree`` maps a field name to ``(key, value)`` or to the tree of its section, so that a
    section validates the new values of all its fields together (``eta_init <= eta_max``,
    ``num_elites <= ensemble_size``), not one field at a time.
    """
    changes: dict[str, Any] = {}
    for name, node in tree.items():
        if isinstance(node, dict):
            inner = getattr(obj, name)
            changes[name] = _set_all(inner, node)
            continue
        key, value = node
        hint = _field_hint(obj, name, key)
        if dataclasses.is_dataclass(hint):
            first = dataclasses.fields(hint)[0].name
            raise ValueError(
                f"override {key!r} sets a whole section: set its fields, e.g. {key}.{first}=..."
            )
        changes[name] = coerce(hint, value, f"override {key}")
    return dataclasses.replace(obj, **changes)


def _override_tree(config: RunConfig, overrides: Iterable[tuple[str, Any]]) -> dict[str, Any]:
    """The overrides as the nested tree :func:`_set_all` takes, each key checked."""
    tree: dict[str, Any] = {}
    for key, value in overrides:
        canonical = _canonical_key(key)
        if canonical in SPEC_FIELDS:
            instead = {
                "preset": "; choose it with `cmpo experiment NAME --preset …`",
                "seed": "; choose how many with --seeds",
            }
            raise ValueError(
                f"override {key!r}: {canonical} is set by the run declaration, not an override"
                + instead.get(canonical, "")
            )
        *sections, name = canonical.split(".")
        node, obj = tree, config
        for section in sections:
            _field_hint(obj, section, key)
            obj = getattr(obj, section)
            if not dataclasses.is_dataclass(obj):
                raise ValueError(f"unknown override {key!r}: {section!r} has no sub-fields")
            node = node.setdefault(section, {})
            if not isinstance(node, dict):
                raise ValueError(f"override {key!r}: its section is overridden as a whole too")
        node[name] = (key, value)
    return tree


def apply_overrides(config: RunConfig, overrides: Iterable[tuple[str, Any]]) -> RunConfig:
    """``config`` with each dotted field set to its value, validated by the configs together.

    >>> apply_overrides(RunConfig(), [("sac.lr_actor", 1e-3), ("total_steps", 500)]).sac.lr_actor
    0.001
    >>> apply_overrides(RunConfig(), [("cmpo.eta_max", 3.0), ("cmpo.eta_init", 2.0)]).cmpo.eta_init
    2.0
    """
    tree = _override_tree(config, overrides)
    try:
        return typing.cast(RunConfig, _set_all(config, tree))
    except (TypeError, ValueError) as err:
        raise ValueError(str(err)) from None


def normalize_overrides(
    overrides: Mapping[str, Any] | Iterable[tuple[str, Any]], base: RunConfig | None = None
) -> Overrides:
    """Overrides as sorted, typed ``(dotted_field, value)`` pairs.

    With ``base``, overrides that equal ``base``'s value are dropped, so that spelling out a
    default names the same run (and folder) as leaving it out.

    >>> normalize_overrides({"sac.lr-actor": 3e-4, "model.lr": 1e-4}, base=RunConfig())
    (('model.lr', 0.0001),)
    """
    items = list(overrides.items() if isinstance(overrides, Mapping) else overrides)
    reference = base if base is not None else RunConfig()
    canonical = [(_canonical_key(key), value) for key, value in items]
    keys = [key for key, _ in canonical]
    twice = sorted({key for key in keys if keys.count(key) > 1})
    if twice:
        raise ValueError(
            f"override {twice[0]} is given {keys.count(twice[0])} times: give each field once"
        )
    # applied together: some fields are only valid in combination (eta_init <= eta_max)
    configured = apply_overrides(reference, canonical)
    typed = {key: config_value(configured, key) for key, _ in canonical}
    if base is not None:
        typed = {k: v for k, v in typed.items() if config_value(base, k) != v}
    return tuple(sorted(typed.items()))


def parse_override(text: str) -> tuple[str, Any]:
    """``"KEY=VALUE"`` from the command line as a ``(key, value)`` pair.

    The value is read as a Python literal where it is one (``1e-3``, ``8,8`` as a tuple,
    ``False``, ``None``), else kept as a string.

    >>> parse_override("sac.hidden-sizes=8,8")
    ('sac.hidden_sizes', (8, 8))
    >>> parse_override("train.divergence=terminal")
    ('train.divergence', 'terminal')
    """
    import ast

    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"--override {text!r}: expected KEY=VALUE, e.g. sac.lr-actor=1e-3")
    try:
        value = ast.literal_eval(raw.strip())
    except (ValueError, SyntaxError):
        value = raw.strip()
    return _canonical_key(key), value


def _arg_value(value: Any) -> list[str]:
    if value is None:
        return ["None"]
    if isinstance(value, tuple):
        return [a for v in value for a in _arg_value(v)]
    if isinstance(value, float):
        return [repr(value)]
    return [str(value)]


def override_args(overrides: Iterable[tuple[str, Any]]) -> list[str]:
    """``cmpo train`` options for the overrides (tyro's spelling: dashes, ``--no-`` flags).

    >>> override_args([("cmpo.expansion", False), ("sac.hidden_sizes", (8, 8))])
    ['--cmpo.no-expansion', '--sac.hidden-sizes', '8', '8']
    """
    args: list[str] = []
    for key, value in overrides:
        parts = _canonical_key(key).split(".")
        if isinstance(value, bool):
            leaf = parts[-1].replace("_", "-")
            name = ".".join([*[p.replace("_", "-") for p in parts[:-1]], leaf])
            if not value:
                name = ".".join([*[p.replace("_", "-") for p in parts[:-1]], "no-" + leaf])
            args.append("--" + name)
        else:
            args += ["--" + ".".join(p.replace("_", "-") for p in parts), *_arg_value(value)]
    return args


#: Training options that change the plant, and the ``cmpo evaluate`` option of each (a
#: trailing dot: a prefix whose sub-field names carry over).
PLANT_OPTIONS = {
    "task.arm.": "--arm.",
    "task.torque_limit": "--torque-limit",
    "task.gain_ranges.": "--gain-ranges.",
    "task.trajectory.": "--trajectory.",
}


def _plant_option(key: str) -> str | None:
    """The ``cmpo evaluate`` option of a plant override ``key``; None for any other key."""
    key = _canonical_key(key)
    for train, option in PLANT_OPTIONS.items():
        if train.endswith(".") and key.startswith(train):
            return option + key.removeprefix(train)
        if key == train:
            return option
    return None


def check_plant_overrides(overrides: Iterable[tuple[str, Any]], variants: Iterable[str]) -> None:
    """Refuse an arm override that would erase a difference between the plan's variants.

    An override sets one value for every run and evaluation, whatever its variant: setting
    ``payload`` for a plan with ``basic`` and ``large-change`` would make the two one arm.

    >>> check_plant_overrides([("task.arm.m2", 2.0)], ["basic", "large-change"])
    >>> check_plant_overrides(
    ...     [("task.arm.payload", 0.5)], ["basic", "large-change"]
    ... )  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ValueError: --override task.arm.payload=0.5 would give basic and large-change one ...
    """
    names = sorted(set(variants))
    for key, value in overrides:
        key = _canonical_key(key)
        if not key.startswith("task.arm."):
            continue
        name = key.removeprefix("task.arm.")
        values = [getattr(arm_params(v), name) for v in names]
        if len(set(values)) > 1:
            raise ValueError(
                f"--override {key}={value!r} would give {' and '.join(names)} one {name} "
                f"(now {', '.join(f'{v:g}' for v in values)}): set only parameters that the "
                "experiment's variants share"
            )


def plant_args(overrides: Iterable[tuple[str, Any]]) -> list[str]:
    """``cmpo evaluate`` options for the overrides that change the plant (your own arm or task).

    Training takes them as ``task.arm.*``, ``task.torque_limit``, ``task.gain_ranges.*`` and
    ``task.trajectory.*``; every evaluation of an experiment gets them too, so that its
    agents, PID and sliding mode all meet the arm and reference the agents were trained on.
    Other overrides do not reach evaluations.

    >>> plant_args([("task.arm.payload", 0.5), ("task.torque_limit", 80), ("sac.lr_actor", 1e-3)])
    ['--arm.payload', '0.5', '--torque-limit', '80']
    >>> plant_args([("task.trajectory.offset", (0.3, -0.2))])
    ['--trajectory.offset', '0.3', '-0.2']
    """
    args: list[str] = []
    for key, value in overrides:
        option = _plant_option(key)
        if option is not None:
            args += [option, *_arg_value(value)]
    return args


def _format_value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple):
        return "x".join(_format_value(v) for v in value)
    return str(value)


def _slug(overrides: Overrides) -> str:
    """Readable folder-name part of the overrides (a hash when that would be too long)."""
    parts = []
    for key, value in overrides:
        leaf = key.split(".")[-1]
        if isinstance(value, bool):
            parts.append(leaf if value else f"no_{leaf}")
        else:
            parts.append(f"{key}={_format_value(value)}")
    slug = re.sub(r"[^A-Za-z0-9._=+-]", "_", "-".join(parts))
    if len(slug) > MAX_SLUG:
        digest = hashlib.sha1(json.dumps(overrides, default=str).encode()).hexdigest()[:10]
        slug = f"cfg{digest}"
    return slug


# ------------------------------------------------------------------------- specs
@dataclass(frozen=True)
class Budget:
    """The preset and the overrides that every run of an experiment gets.

    >>> Budget().tag
    'quick'
    >>> Budget("quick", (("total_steps", 200),)).tag
    'quick-2a3cf18e'
    """

    preset: str = "quick"
    """Named preset of ``cmpo train`` (quick, paper or pid-start)."""
    overrides: Overrides = ()
    """Overrides applied to every run before the run's own (e.g. a tiny test budget)."""

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(
                f"unknown preset {self.preset!r}: expected one of {', '.join(PRESETS)}"
            )
        object.__setattr__(self, "overrides", normalize_overrides(self.overrides))

    def config(self) -> RunConfig:
        """The preset's config with the budget overrides applied."""
        return apply_overrides(preset_config(self.preset), self.overrides)

    @property
    def tag(self) -> str:
        """Folder name of this budget: the preset, plus a hash of any overrides."""
        if not self.overrides:
            return self.preset
        text = json.dumps([[k, v] for k, v in self.overrides], default=str)
        return f"{self.preset}-{hashlib.sha1(text.encode()).hexdigest()[:8]}"

    def run(
        self,
        algo: str,
        env: str,
        seed: int,
        overrides: Mapping[str, Any] | None = None,
        init_from: RunSpec | None = None,
    ) -> RunSpec:
        """A :class:`RunSpec` whose overrides are normalised against this budget's config."""
        return RunSpec(
            algo, env, seed, normalize_overrides(overrides or {}, self.config()), init_from
        )

    def describe(self) -> str:
        """One line for reports: the preset and the budget overrides."""
        if not self.overrides:
            return f"preset {self.preset}"
        extra = " ".join(override_args(self.overrides))
        return f"preset {self.preset} with {extra}"


@dataclass(frozen=True)
class RunSpec:
    """One ``cmpo train`` run: algorithm × variant × seed × overrides (× a source run).

    >>> RunSpec("cmpo", "basic", 0).name
    'cmpo-basic-s0'
    >>> RunSpec("cmpo", "basic", 3, (("cmpo.expansion", False),)).name
    'cmpo-basic-no_expansion-s3'
    >>> src = RunSpec("cmpo", "basic", 1)
    >>> RunSpec("cmpo", "large-change", 1, (("total_steps", 4000),), src).name
    'cmpo-large-change-total_steps=4000-from_cmpo-basic-s1-s1'
    """

    algo: str
    """Algorithm: sac, mbpo, ampo or cmpo."""
    env: str
    """Arm variant (or any env id ``cmpo train`` accepts)."""
    seed: int
    """Training seed."""
    overrides: Overrides = ()
    """Dotted config fields and values on top of the budget (see :func:`apply_overrides`)."""
    init_from: RunSpec | None = None
    """Run whose trained networks start this one (fine-tuning); it must finish first."""

    def __post_init__(self) -> None:
        if self.algo not in algorithm_names():
            raise ValueError(
                f"unknown algorithm {self.algo!r}: expected one of {', '.join(algorithm_names())}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed={self.seed!r}: expected an integer >= 0")
        object.__setattr__(self, "overrides", normalize_overrides(self.overrides))
        plant = [key for key, _ in self.overrides if _plant_option(key) is not None]
        if plant:
            raise ValueError(
                f"run {self.algo}-{self.env}-s{self.seed}: overrides {plant} change the plant; "
                "only an experiment's budget (--override) may, so that its evaluations match"
            )

    @property
    def name(self) -> str:
        """Folder name, derived from the fields alone."""
        parts = [self.algo, self.env]
        if self.overrides:
            parts.append(_slug(self.overrides))
        if self.init_from is not None:
            parts.append(f"from_{self.init_from.name}")
        parts.append(f"s{self.seed}")
        return "-".join(parts)

    def config(self, budget: Budget, source_folder: Path | None = None) -> RunConfig:
        """The resolved config this run trains with (as its ``config.json`` will hold it)."""
        config = apply_overrides(budget.config(), self.overrides)
        init = None
        if self.init_from is not None:
            if source_folder is None:
                raise ValueError(f"run {self.name}: its source run's folder is needed")
            init = str(source_folder)
        algo: Any = self.algo  # validated in __post_init__ against algorithm_names()
        return dataclasses.replace(config, algo=algo, env=self.env, seed=self.seed, init_from=init)

    def describe(self) -> str:
        """Human-readable: algorithm, variant, overrides, source and seed."""
        text = f"{self.algo} on {self.env}"
        if self.overrides:
            text += " with " + " ".join(override_args(self.overrides))
        if self.init_from is not None:
            text += f", fine-tuned from {self.init_from.name}"
        return f"{text}, seed {self.seed}"


@dataclass(frozen=True)
class EvalSpec:
    """One ``cmpo evaluate``: a controller on a variant with a disturbance seed.

    >>> EvalSpec("pid", "basic", 1000).name
    'pid-basic-p0.75-d30-s1000'
    >>> EvalSpec("smc", "basic", 1000, model_error=0.2).name
    'smc-e0.2-basic-p0.75-d30-s1000'
    >>> EvalSpec("agent", "small-change", 1000, run=RunSpec("cmpo", "basic", 0)).name
    'agent_cmpo-basic-s0-small-change-p0.75-d30-s1000'
    """

    controller: str
    """pid (the shipped tuned gains), smc (sliding mode) or agent (``run``'s trained agent)."""
    env: str
    """Arm variant of the plant."""
    seed: int
    """Disturbance seed."""
    run: RunSpec | None = None
    """The trained run (for ``agent``); it must finish first."""
    model_error: float = 0.0
    """Relative model error ε of the sliding-mode controller."""
    disturbance_prob: float = 0.75
    """Probability p_d that a joint is disturbed at a step."""
    duration: float = EVALUATION_DURATION
    """Seconds simulated."""
    reward: tuple[float, float, float] = SPEC_REWARD
    """``(σ, ς, tail)`` of the reward that the evaluation's ``return`` sums (SPEC §3's by
    default; a budget's ``task.reward_*`` to compare with its runs' periodic evaluations)."""

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(
                f"unknown controller {self.controller!r}: expected one of {CONTROLLERS}"
            )
        if self.env not in VARIANTS:
            raise ValueError(f"unknown arm variant {self.env!r}: expected one of {VARIANTS}")
        if (self.controller == "agent") != (self.run is not None):
            raise ValueError("an agent evaluation needs run=..., and only it takes one")
        if self.model_error != 0.0 and self.controller != "smc":
            raise ValueError("model_error applies only to the sliding-mode controller 'smc'")
        if not 0.0 <= self.disturbance_prob <= 1.0:
            raise ValueError(f"disturbance_prob={self.disturbance_prob!r}: expected [0, 1]")
        if not (math.isfinite(self.duration) and self.duration > 5.0):
            raise ValueError(f"duration={self.duration!r}: expected > 5 s (metrics skip 5 s)")
        try:
            reward = tuple(float(v) for v in self.reward)
        except (TypeError, ValueError):
            reward = ()
        if len(reward) != 3:
            raise ValueError(f"reward={self.reward!r}: expected (sigma, varsigma, tail)")
        object.__setattr__(self, "reward", reward)  # a list too: hashable, compared as SPEC's

    @property
    def name(self) -> str:
        """Folder name, derived from the fields alone."""
        who = self.controller
        if self.controller == "smc":
            who += f"-e{self.model_error:g}"
        if self.run is not None:
            who += f"_{self.run.name}"
        name = f"{who}-{self.env}-p{self.disturbance_prob:g}-d{self.duration:g}-s{self.seed}"
        if self.reward != SPEC_REWARD:
            name += "-r" + "_".join(f"{v:g}" for v in self.reward)
        return name

    def args(self) -> list[str]:
        """``cmpo evaluate`` options, without ``--run`` and ``--out``."""
        args = ["--controller", self.controller, "--env", self.env, "--seed", str(self.seed)]
        args += ["--disturbance-prob", repr(float(self.disturbance_prob))]
        args += ["--duration", repr(float(self.duration))]
        if self.controller == "smc":
            args += ["--model-error", repr(float(self.model_error))]
        if self.reward != SPEC_REWARD:
            sigma, varsigma, tail = (repr(float(v)) for v in self.reward)
            args += ["--reward-sigma", sigma, "--reward-varsigma", varsigma, "--reward-tail", tail]
        return args


@dataclass(frozen=True)
class Plan:
    """The runs and evaluations of an experiment (order kept, duplicates dropped)."""

    runs: tuple[RunSpec, ...] = ()
    """Training runs, sources included."""
    evals: tuple[EvalSpec, ...] = ()
    """Evaluations."""

    def __post_init__(self) -> None:
        runs: list[RunSpec] = []
        for spec in self.runs:  # sources first, so a plan is always in dependency order
            chain = []
            s: RunSpec | None = spec
            while s is not None:
                chain.append(s)
                s = s.init_from
            runs += [r for r in reversed(chain) if r not in runs]
        for ev in self.evals:
            if ev.run is not None and ev.run not in runs:
                runs.append(ev.run)
        object.__setattr__(self, "runs", tuple(dict.fromkeys(runs)))
        object.__setattr__(self, "evals", tuple(dict.fromkeys(self.evals)))

    def __add__(self, other: Plan) -> Plan:
        return Plan(self.runs + other.runs, self.evals + other.evals)


@dataclass(frozen=True)
class Layout:
    """Where the specs of one ``--out`` folder and budget live (absolute paths)."""

    out: Path
    """The experiment output folder (``--out``), made absolute."""
    budget: Budget = field(default_factory=Budget)
    """The budget, whose tag names the runs' and evaluations' parent folders."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", Path(self.out).expanduser().resolve())

    def run_folder(self, spec: RunSpec) -> Path:
        """``OUT/runs/<budget>/<name>``."""
        return self.out / "runs" / self.budget.tag / spec.name

    def eval_folder(self, spec: EvalSpec) -> Path:
        """``OUT/evals/<budget>/<name>``."""
        return self.out / "evals" / self.budget.tag / spec.name

    def log_file(self, kind: str, name: str) -> Path:
        """``OUT/logs/<budget>/<kind>-<name>.log``."""
        return self.out / "logs" / self.budget.tag / f"{kind}-{name}.log"

    def experiment_folder(self, name: str) -> Path:
        """``OUT/<experiment>``: its figures, ``report.md`` and ``claims.json``."""
        return self.out / name
