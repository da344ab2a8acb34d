"""Training algorithms, one loop per file: ``sac``, ``mbpo``, ``ampo``, ``cmpo``.

Which loop an ``--algo`` name runs is :mod:`cmpo.algorithms`' registry (the four here and any
that an installed package registers).
"""

from __future__ import annotations

from collections.abc import Callable

from cmpo.algorithms import get_algorithm
from cmpo.engine.run import Run


def training_loop(algo: str) -> Callable[[Run], None]:
    """The ``train(run)`` function of an algorithm, or a clear ValueError."""
    return get_algorithm(algo).train_function()
