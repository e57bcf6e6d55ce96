"""Stages of ``tidal run`` and their cache: a stage reruns only when its key changes.

A stage's key is a SHA-256 of its config (a JSON-able mapping), the bytes of its input files and the
source of the code it runs (the Python files of its packages). The output folder's manifest.json
records, per stage, the key it last ran with and a hash of every file it wrote; a stage whose key is
unchanged and whose outputs are all present and unaltered is skipped. Outputs are only ever written
whole (``pipeline.outputs.OutputDir``) and the manifest is updated after them, so a run killed at any
moment leaves either the old or the new state of a stage, never a file that looks whole but is not,
and the next run redoes exactly what is missing.
"""
from __future__ import annotations

import hashlib
import json
import os
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, Mapping

MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = "tidal.manifest/1"
#: the packages whose source makes each stage's code version
STAGE_PACKAGES = {
    "simulate": ("sim",),
    "secondary": ("sim", "skinning"),
    "skin": ("sim", "skinning"),
    "offsets": ("skinning",),
    "export": ("skinning", "exporters"),
    "report": ("pipeline",),
}


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def code_version(packages: Iterable[str]) -> str:
    """SHA-256 over the Python sources of ``packages`` (paths and bytes, sorted): any edit changes it."""
    digest = hashlib.sha256()
    for package in packages:
        root = resources.files(package)
        for path in sorted(_python_files(root), key=lambda p: p[0]):
            digest.update(f"{package}/{path[0]}\0".encode())
            digest.update(path[1].read_bytes())
    return digest.hexdigest()


def _python_files(root, prefix: str = ""):
    for entry in root.iterdir():
        name = f"{prefix}{entry.name}"
        if entry.is_dir():
            if entry.name != "__pycache__":
                yield from _python_files(entry, name + "/")
        elif entry.name.endswith(".py"):
            yield name, entry


def stage_key(stage: str, config: Mapping[str, Any], inputs: Mapping[str, str | Path] = {}) -> str:
    """The key of ``stage`` for this config, these input files (name → path) and the current code."""
    payload = {"stage": stage, "config": config,
               "inputs": {name: file_digest(path) for name, path in sorted(inputs.items())},
               "code": code_version(STAGE_PACKAGES[stage])}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


class Manifest:
    """The output folder's record of which stage ran with which key and wrote which files."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.stages: dict[str, dict] = {}
        path = self.folder / MANIFEST_FILE
        if path.is_file():
            try:
                data = json.loads(path.read_text())
                if data.get("format") == MANIFEST_FORMAT:
                    self.stages = dict(data.get("stages", {}))
            except (ValueError, AttributeError):
                self.stages = {}   # unreadable: every stage reruns

    def is_current(self, stage: str, key: str) -> bool:
        """True when ``stage`` last ran with ``key`` and every file it wrote is there, unaltered."""
        entry = self.stages.get(stage)
        if not entry or entry.get("key") != key:
            return False
        for name, digest in entry.get("outputs", {}).items():
            path = self.folder / name
            if not path.is_file() or file_digest(path) != digest:
                return False
        return True

    def record(self, stage: str, key: str, outputs: Iterable[str | Path]) -> None:
        """Note that ``stage`` ran with ``key`` and wrote ``outputs``; saved at once, atomically."""
        files = {}
        for path in outputs:
            path = Path(path)
            try:   # a path inside the folder (absolute or relative alike) ...
                name = path.relative_to(self.folder).as_posix()
            except ValueError:   # ... or a name relative to it
                name = path.as_posix()
            files[name] = file_digest(self.folder / name)
        self.stages[stage] = {"key": key, "outputs": dict(sorted(files.items()))}
        self.save()

    def forget(self, stage: str) -> None:
        self.stages.pop(stage, None)
        self.save()

    def save(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        text = json.dumps({"format": MANIFEST_FORMAT, "stages": self.stages}, sort_keys=True, indent=2) + "\n"
        tmp = self.folder / f".{MANIFEST_FILE}.tmp"
        tmp.write_text(text)
        os.replace(tmp, self.folder / MANIFEST_FILE)
