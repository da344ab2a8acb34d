"""Training algorithms, one loop per file: ``sac``, ``mbpo`` (here), ``ampo``, ``cmpo``."""

from __future__ import annotations

from collections.abc import Callable
from importlib import import_module

from cmpo.engine.run import Run

#: Algorithm name → module holding its ``train(run)`` loop.
LOOPS = {
    "sac": "cmpo.algos.sac",
    "mbpo": "cmpo.algos.mbpo",
    "ampo": "cmpo.algos.ampo",
    "cmpo": "cmpo.algos.cmpo",
}
#: Algorithms of the paper that later issues add (SPEC §9 names them already).
PLANNED: dict[str, str] = {}


def training_loop(algo: str) -> Callable[[Run], None]:
    """The ``train(run)`` function of an algorithm, or a clear error."""
    if algo in LOOPS:
        loop: Callable[[Run], None] = import_module(LOOPS[algo]).train
        return loop
    if algo in PLANNED:
        raise ValueError(
            f"algorithm {algo!r} is not implemented in this version ({PLANNED[algo]}); "
            f"available: {', '.join(LOOPS)}"
        )
    raise ValueError(f"unknown algorithm {algo!r}: expected one of {', '.join(LOOPS | PLANNED)}")
