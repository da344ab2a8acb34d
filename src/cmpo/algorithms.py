"""The training algorithms by name: the paper's four and any that a package registers.

An algorithm is a ``train(run)`` loop (:mod:`cmpo.algos`) and the config sections it reads.
Another package adds one under the entry-point group ``cmpo.algorithms``: the entry point's
name is the algorithm's name (``cmpo train --algo NAME``, ``RunSpec("NAME", ...)``) and its
value an :class:`Algorithm`, e.g. in that package's ``pyproject.toml``::

    [project.entry-points."cmpo.algorithms"]
    my-sac = "mypkg.algo:ALGORITHM"  # ALGORITHM = Algorithm("my-sac", "mypkg.algo:train")

Names come from the installed packages' metadata without importing them, and this module
imports nothing of ``cmpo``'s but ``cmpo.plugins``: the config validates ``--algo`` against
them at import.
:func:`register_algorithm` adds one to this process only (Python use; the experiments run
every training in its own ``cmpo train`` process, which sees entry points only).
"""

from __future__ import annotations

import functools
import re
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from cmpo.plugins import PATH_PATTERN, import_object

__all__ = [
    "ENTRY_POINT_GROUP",
    "OPTIONAL_SECTIONS",
    "Algorithm",
    "algorithm_names",
    "get_algorithm",
    "register_algorithm",
]

#: The entry-point group that other packages register algorithms under.
ENTRY_POINT_GROUP = "cmpo.algorithms"
#: Config sections that only some algorithms read (every loop reads task, train and sac).
OPTIONAL_SECTIONS = frozenset({"mbpo", "model", "model_trainer", "curiosity", "cmpo", "ampo"})
_WORLD_MODEL = frozenset({"mbpo", "model", "model_trainer"})
_NAME = re.compile(r"[a-z][a-z0-9_-]*")


@dataclass(frozen=True)
class Algorithm:
    """A training algorithm: its name, its loop and the optional config sections it reads."""

    name: str
    """``--algo`` value: lower-case letters, digits, ``-`` and ``_``, starting with a letter."""
    loop: str
    """Its ``train(run)`` function as ``module:function`` (imported when a run starts)."""
    reads: frozenset[str] = field(default_factory=frozenset)
    """Which of :data:`OPTIONAL_SECTIONS` it reads (``mbpo``, ``model`` and ``model_trainer``
    for a world model); the others are "not read" notes, and the experiments compare run
    folders without them."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME.fullmatch(self.name):
            raise ValueError(
                f"Algorithm.name={self.name!r}: expected lower-case letters, digits, '-' and "
                "'_', starting with a letter"
            )
        if not isinstance(self.loop, str) or not PATH_PATTERN.fullmatch(self.loop):
            raise ValueError(
                f"Algorithm.loop={self.loop!r}: expected 'module:function' of its train(run)"
            )
        reads = frozenset(self.reads)
        if not reads <= OPTIONAL_SECTIONS:
            raise ValueError(
                f"Algorithm.reads={sorted(reads)}: expected sections among "
                f"{sorted(OPTIONAL_SECTIONS)}"
            )
        object.__setattr__(self, "reads", reads)

    @property
    def unread(self) -> frozenset[str]:
        """The optional sections its loop never reads."""
        return OPTIONAL_SECTIONS - self.reads

    @property
    def model_based(self) -> bool:
        """Whether it trains a world model (reads ``mbpo``)."""
        return "mbpo" in self.reads

    def train_function(self) -> Callable[[Any], None]:
        """Its ``train(run)``, imported; a clear ValueError if it cannot be."""
        where = f"algorithm {self.name!r} (loop {self.loop!r})"
        obj = import_object(self.loop, where)
        if not callable(obj):
            raise ValueError(f"{where}: {obj!r} is not a function")
        loop: Callable[[Any], None] = obj
        return loop


#: The paper's algorithms (SPEC §9).
BUILTIN = (
    Algorithm("sac", "cmpo.algos.sac:train"),
    Algorithm("mbpo", "cmpo.algos.mbpo:train", _WORLD_MODEL),
    Algorithm("ampo", "cmpo.algos.ampo:train", _WORLD_MODEL | {"ampo"}),
    Algorithm("cmpo", "cmpo.algos.cmpo:train", _WORLD_MODEL | {"curiosity", "cmpo"}),
)
_REGISTERED: dict[str, Algorithm] = {}


@functools.cache
def _entry_points() -> dict[str, Any]:
    """The installed packages' ``cmpo.algorithms`` entry points by name (not loaded).

    One named like a built-in algorithm is left out, with a warning: the built-in one runs.
    """
    builtin = {a.name for a in BUILTIN}
    found = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in builtin:
            warnings.warn(
                f"entry point {ep.name!r} = {ep.value!r} of group {ENTRY_POINT_GROUP!r} is "
                f"ignored: {ep.name!r} is a built-in algorithm (give it another name)",
                stacklevel=2,
            )
            continue
        found[ep.name] = ep
    return found


def algorithm_names() -> tuple[str, ...]:
    """Every algorithm's name: the built-in ones first, then entry points and registered ones.

    >>> algorithm_names()[:4]
    ('sac', 'mbpo', 'ampo', 'cmpo')
    """
    # Disjoint: an entry point named like a built-in is left out, a registration is refused.
    return (*(a.name for a in BUILTIN), *_entry_points(), *_REGISTERED)


def get_algorithm(name: str) -> Algorithm:
    """The algorithm called ``name`` (an entry point is loaded now), or a clear ValueError.

    >>> get_algorithm("mbpo").unread == {"curiosity", "cmpo", "ampo"}
    True
    """
    for algo in BUILTIN:
        if algo.name == name:
            return algo
    if name in _REGISTERED:
        return _REGISTERED[name]
    if name in _entry_points():
        return _load_entry_point(name)
    raise ValueError(f"unknown algorithm {name!r}: expected one of {', '.join(algorithm_names())}")


@functools.cache
def _load_entry_point(name: str) -> Algorithm:
    entry = _entry_points()[name]
    where = f"entry point {name!r} = {entry.value!r} of group {ENTRY_POINT_GROUP!r}"
    try:
        algo = entry.load()
    except Exception as err:  # an installed plug-in that does not import: say which
        raise ValueError(f"{where} cannot be loaded ({type(err).__name__}: {err})") from None
    if not isinstance(algo, Algorithm) or algo.name != name:
        raise ValueError(
            f"{where}: expected a cmpo.algorithms.Algorithm named {name!r}, got {algo!r}"
        )
    return algo


def register_algorithm(name: str, loop: str, reads: Iterable[str] = ()) -> Algorithm:
    """Add an algorithm to this process (``Run`` and ``training_loop`` find it by name).

    A config names it as any other (``RunConfig(algo=name)``); ``cmpo train`` in another
    process, and so the experiments, see only entry points (module docstring).

    Raises:
        ValueError: If the name is taken or a field is not what :class:`Algorithm` accepts.
    """
    if name in algorithm_names():
        raise ValueError(f"algorithm {name!r} exists already: expected a new name")
    algo = Algorithm(name, loop, frozenset(reads))
    _REGISTERED[name] = algo
    return algo
