"""What a run folder may hold, and whether a ``--out`` may become (or replace) one.

``--overwrite`` deletes a folder only if everything in it is a run's own
(:func:`foreign_entries`), so that nobody's other files are lost to a mistyped ``--out``.
"""

from __future__ import annotations

import fnmatch
from pathlib import Path

from cmpo.engine.checkpoint import PARTIAL_CHECKPOINT, PARTIAL_POINTER
from cmpo.io import check_output_folder, written_by


class RunError(ValueError):
    """A run folder cannot be created, resumed or read."""


#: Every name a run writes at the top of its folder: :class:`~cmpo.engine.run.Run` (``config.json``,
#: ``checkpoint/``, ``best/``, ``agent.pt``, ``summary.json``) and its
#: :class:`~cmpo.engine.logger.Logger` (one CSV per namespace: train, eval, model, curiosity,
#: adapt; ``tb/``). ``--overwrite`` replaces only a folder that holds nothing else (and the
#: temporary files of an interrupted atomic write), in its subfolders too
#: (:data:`RUN_SUBFOLDERS`, :func:`foreign_entries`). An exported policy (``SOURCE.md``) or a
#: run's ``best/`` (``best.json``) is not a run's folder.
RUN_FOLDER_NAMES = frozenset(
    {
        "config.json",
        "metrics.csv",
        "eval.csv",
        "model.csv",
        "curiosity.csv",
        "adapt.csv",
        "tb",
        "checkpoint",
        "best",
        "agent.pt",
        "summary.json",
    }
)


def written_by_a_run(name: str) -> bool:
    """Whether an entry ``name`` of a folder is one a run writes (:data:`RUN_FOLDER_NAMES`).

    Also the temporary file ``.NAME.<random>.tmp`` that a killed atomic write leaves.
    """
    return written_by(name, RUN_FOLDER_NAMES)


#: The folders a run creates inside its folder (paths with ``fnmatch`` patterns per part) and
#: the names of the files each holds: ``checkpoint/``
#: (:func:`~cmpo.engine.checkpoint.save_checkpoint`: ``latest.json`` and one folder per
#: checkpoint, ``.ckpt-*`` while one is written), ``tb/``
#: (:class:`~cmpo.engine.tensorboard.EventWriter`) and ``best/`` (the run's own names).
RUN_SUBFOLDERS: dict[str, tuple[str, ...]] = {
    "checkpoint": ("latest.json", PARTIAL_POINTER),
    "checkpoint/ckpt-*": ("state.pt", "state.json", "*.npz"),
    f"checkpoint/{PARTIAL_CHECKPOINT}": ("state.pt", "state.json", "*.npz", ".*.npz.*.tmp"),
    "tb": ("events.out.tfevents.*",),
    "best": tuple(
        pattern
        for name in ("agent.pt", "best.json", "config.json")  # Run._write_best
        for pattern in (name, f".{name}.*.tmp")
    ),
}


def subfolder_kind(rel: str) -> str | None:
    """The key of :data:`RUN_SUBFOLDERS` that the relative folder path ``rel`` matches."""
    parts = rel.split("/")
    for pattern in RUN_SUBFOLDERS:
        wanted = pattern.split("/")
        if len(wanted) == len(parts) and all(map(fnmatch.fnmatchcase, parts, wanted)):
            return pattern
    return None


def foreign_entries(folder: Path) -> list[str]:
    """The entries below a run folder that no run writes, at any depth, as relative paths.

    A file at the top is a run's if :func:`written_by_a_run`; a folder only if it is one of
    :data:`RUN_SUBFOLDERS`, and then its files must have that folder's names. A file where a
    run writes a folder, or a folder where it writes a file, is foreign too: ``--overwrite``
    deletes nothing that someone else put there.
    """
    found: list[str] = []

    def visit(path: Path, rel: str, kind: str | None) -> None:  # kind None: the run folder
        for entry in sorted(path.iterdir()):
            sub = f"{rel}/{entry.name}" if rel else entry.name
            inner = subfolder_kind(sub) if entry.is_dir() else None
            if inner is not None:
                visit(entry, sub, inner)
            elif entry.is_file() and (
                any(fnmatch.fnmatchcase(entry.name, p) for p in RUN_SUBFOLDERS[kind])
                if kind is not None
                else written_by_a_run(entry.name) and entry.name not in RUN_SUBFOLDERS
            ):
                continue
            else:
                found.append(sub + ("/" if entry.is_dir() else ""))

    visit(folder, "", None)
    return found


def check_out_folder(folder: Path, overwrite: bool) -> bool:
    """Refuse a ``--out`` that cannot become a new run's folder; deletes nothing.

    A file (or a file among its parents) is refused; so is an existing non-empty folder,
    unless ``overwrite`` and it is a run's (no :func:`foreign_entries`, as the debris of a
    killed run has none either). Returns whether the folder is to be replaced.
    """
    check_output_folder(folder)
    if not (folder.is_dir() and any(folder.iterdir())):
        return False
    if overwrite and folder.is_symlink():  # rmtree refuses a link; say so before anything
        raise RunError(
            f"--overwrite refuses {str(folder)!r}: it is a symbolic link (to "
            f"{str(folder.resolve())!r}); give the folder itself"
        )
    foreign = foreign_entries(folder)
    if not overwrite:
        if (folder / "summary.json").is_file():
            then = f"or fine-tune from it with --init-from {folder}"
        elif (folder / "config.json").is_file():
            then = f"or continue it with --resume {folder}"
        else:
            then = "or choose another --out"
        if not foreign:
            raise RunError(
                f"run folder {str(folder)!r} already exists: pass --overwrite to replace it, "
                + then
            )
    if foreign:
        shown = ", ".join(foreign[:5]) + (
            f" and {len(foreign) - 5} more" if len(foreign) > 5 else ""
        )
        if (folder / "config.json").is_file():
            what = f"beside a run's files it holds {shown}, which no run writes"
        else:
            what = f"it is not a run folder: it has no config.json, and it holds {shown}"
        refusal = "--overwrite refuses" if overwrite else "cannot start a run in"
        raise RunError(
            f"{refusal} {str(folder)!r}: {what}; nothing was deleted: remove it yourself or "
            "choose another --out"
        )
    return True
