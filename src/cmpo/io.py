"""Atomic file writes: a run folder never holds a half-written file."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Permissions of a written file: what ``open`` would give (mkstemp's own are 0600).
FILE_MODE = 0o666 & ~_umask()
#: Permissions of a created folder: what ``mkdir`` would give (mkdtemp's own are 0700).
DIR_MODE = 0o777 & ~_umask()


def written_by(name: str, names: Collection[str]) -> bool:
    """Whether a folder entry ``name`` is one of ``names`` or a killed write's leftover of one.

    :func:`atomic_write` leaves ``.NAME.<random>.tmp`` when it is killed before its rename.

    >>> [written_by(n, ("eval.csv",)) for n in ("eval.csv", ".eval.csv.x1.tmp", "notes.txt")]
    [True, True, False]
    """
    return name in names or (
        name.endswith(".tmp") and any(name.startswith(f".{known}.") for known in names)
    )


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        os.chmod(tmp, FILE_MODE)
        write(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""

    def write(tmp: Path) -> None:
        tmp.write_text(text)

    return atomic_write(path, write)


def atomic_write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON to ``path`` atomically."""
    return atomic_write_text(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def check_output_folder(out: str | Path) -> None:
    """Refuse an output folder that is, or lies under, an existing file.

    A folder that does not exist yet is fine (it is created); one that exists is written into.

    Raises:
        ValueError: Naming the folder and the file.
    """
    out = Path(out)
    for folder in (out, *out.parents):
        if folder.exists():
            if not folder.is_dir():
                what = "is a file" if folder == out else f"lies under the file {str(folder)!r}"
                raise ValueError(
                    f"output folder {str(out)!r} {what}: expected a folder (an existing one, "
                    "or a new one to create)"
                )
            return


def read_failure(path: str | os.PathLike[str], err: BaseException) -> str:
    """Why a file could not be read, for an error message: empty, or the error's type and text.

    >>> read_failure("/nonexistent", OSError("bad header"))
    'OSError: bad header'
    """
    file = Path(path)
    if file.is_file() and file.stat().st_size == 0:
        return "the file is empty (0 bytes)"
    return f"{type(err).__name__}: {err}" if str(err) else f"{type(err).__name__} (truncated?)"
