"""Checkpoints: tensors and plain data only, written so that a kill at any moment loses nothing.

A checkpoint is a folder ``checkpoint/ckpt-<env_steps>/`` holding ``state.pt`` (state dicts
of networks and optimisers, loaded with ``torch.load(weights_only=True)`` so that a checkpoint
from elsewhere cannot run code), one ``.npz`` per replay buffer and ``state.json`` (counters,
random-generator states). It is assembled under a temporary name and renamed into place; only
then does ``checkpoint/latest.json`` (itself replaced atomically) point at it.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from cmpo.io import DIR_MODE, atomic_write_json, read_failure

FORMAT_VERSION = 1
#: What a save writes before it is complete, as ``glob`` patterns in the checkpoint folder: the
#: checkpoint under its temporary name (``mkdtemp``'s prefix) and ``latest.json``'s atomic write.
PARTIAL_CHECKPOINT, PARTIAL_POINTER = ".ckpt-*", ".latest.json.*.tmp"


class CheckpointError(ValueError):
    """A checkpoint is missing, incomplete or corrupted."""


class CheckpointBuffers(dict[str, Path]):
    """A checkpoint's ``.npz`` buffers by name; a missing one raises :class:`CheckpointError`.

    Which buffers a checkpoint must hold depends on the algorithm that reads it (``real`` for
    every one, ``model`` for MBPO and CMPO), so the lookup, not the load, finds one missing.
    """

    def __init__(self, folder: Path, buffers: dict[str, Path]) -> None:
        super().__init__(buffers)
        self.folder = folder

    def __missing__(self, name: str) -> Path:
        raise CheckpointError(f"checkpoint {self.folder} has no {name}.npz: incomplete")


@dataclass
class Checkpoint:
    """What a checkpoint holds once loaded."""

    tensors: dict[str, Any]
    """State dicts by component name (``agent``, ``model`` …)."""
    buffers: dict[str, Path]
    """Paths of the saved ``.npz`` buffers by name (a :class:`CheckpointBuffers` once loaded:
    looking up a missing one raises :class:`CheckpointError`)."""
    state: dict[str, Any]
    """Counters and generator states (JSON)."""


def save_checkpoint(
    folder: str | Path,
    name: str,
    tensors: dict[str, Any],
    buffers: dict[str, Any],
    state: dict[str, Any],
    keep: int = 2,
) -> Path:
    """Write a checkpoint ``folder/name`` atomically and point ``latest.json`` at it.

    ``buffers`` maps names to objects with ``save(path)`` (e.g. a replay buffer).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=folder))
    try:
        os.chmod(tmp, DIR_MODE)  # mkdtemp's own 0700 would hide it from a shared file system
        save_tensors(tensors, tmp / "state.pt")
        for key, buffer in buffers.items():
            buffer.save(tmp / f"{key}.npz")
        (tmp / "state.json").write_text(
            json.dumps({"format_version": FORMAT_VERSION, **state}, indent=1)
        )
        for path in tmp.iterdir():
            with open(path, "rb") as f:
                os.fsync(f.fileno())
        final = folder / name
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_json(folder / "latest.json", {"name": name})
    checkpoints = sorted(p for p in folder.glob("ckpt-*") if p.is_dir())
    for old in checkpoints[:-keep]:
        if old.name != name:
            shutil.rmtree(old, ignore_errors=True)
    remove_debris(folder)
    return final


def remove_debris(folder: Path) -> None:
    """Delete what killed saves left in a checkpoint folder: half-written checkpoints, pointers.

    One run writes its checkpoints, one save at a time, so none of them is being written now.
    """
    for debris in folder.glob(PARTIAL_CHECKPOINT):
        shutil.rmtree(debris, ignore_errors=True)
    for debris in folder.glob(PARTIAL_POINTER):
        debris.unlink(missing_ok=True)


def save_tensors(tensors: Any, path: Path) -> None:
    """``torch.save`` through a file object, so that equal tensors give equal bytes.

    Given a path, ``torch.save`` names the archive inside the file after it, and an atomic
    write's temporary name is random; through a file object the name is always ``archive``.
    """
    with open(path, "wb") as f:
        torch.save(tensors, f)


def load_tensors(path: Path) -> Any:
    """``torch.load(path, weights_only=True)`` of a file whose every entry passes its CRC.

    ``torch.load`` does not check the CRCs of the zip it reads, so a flipped byte in a tensor
    would load as a wrong number; this reads the whole file once first. Raises
    :class:`CheckpointError` naming the file (and the damaged entry); a missing file raises
    ``FileNotFoundError``.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            damaged = archive.testzip()
    except FileNotFoundError:
        raise
    except (OSError, zipfile.BadZipFile) as err:
        raise CheckpointError(
            f"{path} cannot be loaded, it is truncated or damaged: {read_failure(path, err)}"
        ) from None
    if damaged is not None:
        raise CheckpointError(f"{path} is damaged: its entry {damaged!r} fails its CRC check")
    try:
        return torch.load(path, weights_only=True)
    except Exception as err:  # torch raises many types on a damaged file
        raise CheckpointError(f"{path} cannot be loaded: {read_failure(path, err)}") from None


def latest_checkpoint(folder: str | Path) -> Path | None:
    """The folder that ``latest.json`` points at, or ``None`` when no checkpoint exists yet.

    Without ``latest.json`` it is the newest ``ckpt-*`` folder: a kill between the first
    checkpoint's rename and its pointer leaves that state, and a folder gets its ``ckpt-``
    name only once complete (the names sort by env step: ``ckpt-<env_steps:09d>``).
    """
    pointer = Path(folder) / "latest.json"
    if not pointer.exists():
        written = sorted(p for p in Path(folder).glob("ckpt-*") if p.is_dir())
        return written[-1] if written else None
    try:
        name = json.loads(pointer.read_text())["name"]
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        why = "it has no 'name' of a checkpoint folder" if isinstance(err, KeyError) else err
        raise CheckpointError(f"{pointer} is corrupted ({why}); cannot resume") from None
    if not isinstance(name, str) or "/" in name or not name.startswith("ckpt-"):
        raise CheckpointError(
            f"{pointer} is corrupted: its name {name!r} is not a checkpoint folder (ckpt-…); "
            "cannot resume"
        )
    path = Path(folder) / name
    if not path.is_dir():
        raise CheckpointError(f"{pointer} points at {name!r}, which does not exist")
    return path


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Load a checkpoint folder written by :func:`save_checkpoint`, with clear errors."""
    path = Path(path)
    try:
        state = json.loads((path / "state.json").read_text())
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path} has no state.json: incomplete") from None
    except json.JSONDecodeError as err:
        raise CheckpointError(f"checkpoint {path}/state.json is corrupted: {err}") from None
    if state.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {state.get('format_version')!r}; "
            f"this cmpo reads version {FORMAT_VERSION}"
        )
    try:
        tensors = load_tensors(path / "state.pt")
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path} has no state.pt: incomplete") from None
    except CheckpointError as err:
        raise CheckpointError(f"checkpoint {err}") from None
    buffers = {p.stem: p for p in sorted(path.glob("*.npz"))}
    for buffer in buffers.values():
        _check_zip(buffer)
    return Checkpoint(tensors=tensors, buffers=CheckpointBuffers(path, buffers), state=state)


def _check_zip(file: Path) -> None:
    """Refuse a buffer ``.npz`` whose zip directory cannot be read (a truncated write).

    Only the directory at the file's end is read; damage inside an array is found when the
    buffer is loaded (:meth:`cmpo.replay.ReplayBuffer.load` names the file).
    """
    try:
        with zipfile.ZipFile(file):
            pass
    except (OSError, zipfile.BadZipFile) as err:
        raise CheckpointError(
            f"checkpoint buffer {file} cannot be read, it is truncated or damaged: "
            f"{read_failure(file, err)}"
        ) from None
