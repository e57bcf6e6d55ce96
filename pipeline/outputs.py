"""All-or-nothing output folders: a command's files appear together, or not at all.

A command writes into a hidden staging folder inside its output folder. Only when the command
finishes without an exception are the staged files renamed into place; a rename within one file
system is atomic, so a reader never sees a half-written file under its final name. On any
exception (bad input found late, a diverged simulation, Ctrl-C) the staging folder is deleted,
and so is the output folder itself if this command created it and it is still empty.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from core.errors import InputError

STAGING_PREFIX = ".tidal-staging-"  #: hidden, so a half-finished run is not mistaken for output


class OutputDir:
    """Stage a command's files and publish them on success.

    Use as a context manager::

        with OutputDir("out/casual") as out:
            recording.save_npz(out.path("recording.npz"))
            out.write_json("metrics.json", metrics)
        # here out/casual/recording.npz and metrics.json exist; out.written lists them

    Entering creates the folder (and missing parents) and proves it is writable, raising
    ``InputError("out", "be a writable folder", path)`` otherwise, so a command can check its
    output before any long computation. Files already in the folder are left alone unless the
    command writes a file of the same name, which then replaces them.
    """

    def __init__(self, folder: str | Path, field: str = "out", publish_first: tuple[str, ...] = ()):
        self.folder = Path(folder)
        # names moved into place before the others (a manifest that must list them first)
        self.publish_first = tuple(publish_first)
        self.field = field  # names the folder in error messages
        self.written: list[Path] = []  #: final paths of the published files, after a success
        self._staging: Path | None = None
        self._created: list[Path] = []  # folders this command made, deepest last

    # ------------------------------------------------------------------------------------
    def __enter__(self) -> "OutputDir":
        try:
            self._make_folders()
            self._staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=self.folder))
        except OSError:
            self._remove_created_folders()
            raise InputError(self.field, "be a writable folder", str(self.folder)) from None
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            try:
                self._publish()
            except BaseException:
                self._discard()
                raise
        else:
            self._discard()

    # ------------------------------------------------------------------------------------
    def path(self, name: str) -> Path:
        """Where to write the output file ``name`` (relative, e.g. ``metrics.json``) while staging."""
        if self._staging is None:
            raise RuntimeError("OutputDir.path() must be called inside the with-block")
        relative = Path(name)
        if relative.is_absolute() or ".." in relative.parts or not relative.parts:
            raise ValueError(f"output name must be a relative path inside the folder, got {name!r}")
        target = self._staging / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        return target

    @property
    def root(self) -> Path:
        """The staging folder itself (for writers that lay out several files under a folder)."""
        if self._staging is None:
            raise RuntimeError("OutputDir.root must be used inside the with-block")
        return self._staging

    def write_text(self, name: str, text: str) -> Path:
        """Stage a UTF-8 text file with Unix line endings; returns its staging path."""
        target = self.path(name)
        with open(target, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        return target

    def write_json(self, name: str, data: Any) -> Path:
        """Stage ``data`` as deterministic JSON: sorted keys, indent 2, numbers as plain numbers.

        numpy scalars and arrays become numbers and lists; NaN and infinities become null so the
        file stays valid JSON.
        """
        text = json.dumps(to_jsonable(data), sort_keys=True, indent=2, allow_nan=False)
        return self.write_text(name, text + "\n")

    # ------------------------------------------------------------------------------------
    def _make_folders(self) -> None:
        missing = []
        folder = self.folder.absolute()
        while not folder.exists() and folder != folder.parent:
            missing.append(folder)
            folder = folder.parent
        for folder in reversed(missing):
            folder.mkdir()
            self._created.append(folder)
        if not self.folder.is_dir():
            raise NotADirectoryError(str(self.folder))

    def _publish(self) -> None:
        assert self._staging is not None
        first = [self._staging / name for name in self.publish_first]
        staged = [p for p in first if p.is_file()] + sorted(
            p for p in self._staging.rglob("*") if p.is_file() and p not in first)
        for source in staged:
            target = self.folder / source.relative_to(self._staging)
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(source, target)
            self.written.append(target)
        shutil.rmtree(self._staging, ignore_errors=True)
        self._staging = None

    def _discard(self) -> None:
        if self._staging is not None:
            shutil.rmtree(self._staging, ignore_errors=True)
            self._staging = None
        self._remove_created_folders()

    def _remove_created_folders(self) -> None:
        for folder in reversed(self._created):
            try:
                folder.rmdir()  # only succeeds while empty: never deletes anything else
            except OSError:
                break
        self._created.clear()


def replace_text(path: str | Path, text: str) -> Path:
    """Write a UTF-8 text file through a hidden temporary sibling (``.<name>.tmp``) and a rename, so a
    reader never sees half of it; :func:`sweep_stale` removes what a killed writer left."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path


def sweep_stale(root: str | Path) -> list[Path]:
    """Remove what killed writers left under ``root``: staging folders (``.tidal-staging-*``) and
    hidden temporary files (``.<name>.tmp``), which a process killed with SIGKILL cannot clean up.

    Call it only when no writer can be at work under ``root`` (every task of the command has
    finished): a live writer's staging folder looks the same. Returns what was removed.
    """
    removed = []
    root = Path(root)
    if not root.is_dir():
        return removed
    for path in sorted(root.rglob(STAGING_PREFIX + "*")):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    for path in sorted(root.rglob(".*.tmp")):
        if path.is_file() or path.is_symlink():
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def to_jsonable(value: Any) -> Any:
    """``value`` with numpy types, tuples and non-finite floats made plain JSON values."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, Path):
        return value.as_posix()
    raise TypeError(f"value must be JSON-representable, got {type(value).__name__}")
