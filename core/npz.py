"""tidal's .npz files: versioned, without pickles, byte-identical for equal data.

Every file holds a ``format`` array naming what it is and its version (``tidal.clip/1``); readers
refuse any other. Arrays are stored as ``.npy`` members of an uncompressed zip (``ZIP_STORED``)
whose timestamps are fixed, so the same arrays always give the same bytes. Not compressed, by
measurement: deflate shrinks tidal's float arrays by about a sixth (a 60 s recording: 45.8 MB
stored, 38.3-38.5 MB at levels 1-6) and costs six times the write (0.21 s stored, 1.2-1.5 s
deflated) and the read (0.06 s against 0.35 s). Each member is streamed into the archive, never
copied whole in memory first. ``save_dataclass`` and
``load_dataclass`` map a frozen dataclass of arrays onto such a file:

- a ``dict`` field is stored as JSON text in ``<name>_json``;
- a ``tuple[str, ...]`` field as a unicode array, read back as a tuple of ``str``;
- an ``int`` or ``float`` field as a 0-d array, read back as a Python scalar;
- an array field as itself; a field whose metadata has ``saved=False`` is not stored.
"""
from __future__ import annotations

import json
import zipfile
from dataclasses import fields
from pathlib import Path
from typing import Any, Mapping, TypeVar

import numpy as np

FORMAT_KEY = "format"
JSON_SUFFIX = "_json"
_DATE = (1980, 1, 1, 0, 0, 0)   # the zip format's earliest date: no clock in the bytes

T = TypeVar("T")


def write_npz(path: str | Path, arrays: Mapping[str, Any], format: str) -> None:
    """Write ``arrays`` and the ``format`` tag as a deterministic, uncompressed .npz.

    Parameters
    ----------
    path : str or Path
        The file to write (replaced if it exists).
    arrays : mapping of str to array_like
        Member name (without ``.npy``) to array; object arrays are refused.
    format : str
        ``kind/version``, e.g. ``tidal.recording/2``.
    """
    members = {**arrays, FORMAT_KEY: np.array(format)}
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as archive:
        for name in sorted(members):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_DATE)
            info.compress_type = zipfile.ZIP_STORED
            info.external_attr = 0o644 << 16
            # zip64 always: a member may pass 2 GiB, and one header layout keeps the bytes repeatable
            with archive.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(members[name]), allow_pickle=False)


def read_npz(path: str | Path, format: str) -> dict[str, np.ndarray]:
    """Every array of a tidal .npz, after checking it says it holds ``format``.

    Parameters
    ----------
    path : str or Path
        The file to read.
    format : str
        The ``kind/version`` tag the file must carry, e.g. ``tidal.recording/2``.

    Returns
    -------
    dict of str to ndarray
        Member name (without ``.npy``) to array; the ``format`` tag itself is left out.

    Raises
    ------
    ValueError
        The file is not an .npz of that kind and version (message names the file and what it holds).
    OSError
        The file cannot be read.
    """
    with np.load(path, allow_pickle=False) as data:
        found = str(data[FORMAT_KEY]) if FORMAT_KEY in data else None
        if found != format:
            raise ValueError(f"{Path(path).name} format must be {format!r}, got {found!r}")
        return {name: data[name] for name in data.files if name != FORMAT_KEY}


def require(arrays: Mapping[str, np.ndarray], name: str, path: str | Path) -> np.ndarray:
    """``arrays[name]``, or an error naming the file when the array is missing.

    Parameters
    ----------
    arrays : mapping of str to ndarray
        As returned by :func:`read_npz`.
    name : str
        The member wanted.
    path : str or Path
        The file the arrays came from (for the message).

    Returns
    -------
    ndarray

    Raises
    ------
    ValueError
        ``arrays`` holds no array ``name``.
    """
    if name not in arrays:
        raise ValueError(f"{Path(path).name} must hold the array {name!r}, got none")
    return arrays[name]


def _is_str_tuple(field_type: Any) -> bool:
    return str(field_type).replace(" ", "").startswith("tuple[str")


def save_dataclass(obj: Any, path: str | Path, format: str) -> None:
    """Write the dataclass instance ``obj`` as a tidal .npz (see the module docstring).

    Parameters
    ----------
    obj : dataclass instance
        Fields of arrays, scalars, ``tuple[str, ...]`` or ``dict``; fields with ``saved=False`` metadata
        are skipped.
    path : str or Path
        The file to write.
    format : str
        ``kind/version`` tag stored with the arrays.
    """
    arrays: dict[str, Any] = {}
    for f in fields(obj):
        if not f.metadata.get("saved", True):
            continue
        value = getattr(obj, f.name)
        if isinstance(value, dict):
            arrays[f.name + JSON_SUFFIX] = np.array(json.dumps(value, sort_keys=True))
        elif _is_str_tuple(f.type):
            arrays[f.name] = np.array(value, dtype=np.str_)
        elif isinstance(value, (int, float)):
            arrays[f.name] = np.array(value)
        else:
            arrays[f.name] = np.ascontiguousarray(value)
    write_npz(path, arrays, format)


def load_dataclass(cls: type[T], path: str | Path, format: str) -> T:
    """Read a file written by :func:`save_dataclass` for ``cls``.

    Parameters
    ----------
    cls : type
        The dataclass to build.
    path : str or Path
        The file to read.
    format : str
        The ``kind/version`` tag the file must carry.

    Returns
    -------
    instance of ``cls``

    Raises
    ------
    ValueError
        The file is not of that format or lacks a field's array.
    """
    arrays = read_npz(path, format)
    kwargs: dict[str, Any] = {}
    for f in fields(cls):
        if not f.metadata.get("saved", True):
            continue
        if f.name + JSON_SUFFIX in arrays:
            kwargs[f.name] = json.loads(str(arrays[f.name + JSON_SUFFIX]))
            continue
        value = require(arrays, f.name, path)
        if _is_str_tuple(f.type):
            kwargs[f.name] = tuple(str(s) for s in value)
        else:
            kwargs[f.name] = value.item() if value.ndim == 0 else value
    return cls(**kwargs)
