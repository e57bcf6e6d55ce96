"""The simulation's output value: a Recording of one run, saved as .npz without pickles.

Everything is in SI units (metres, seconds) except volumes, which are litres as physiology reports
them. The thorax and gut meshes are stored whole per frame so anyone can recompute the volumes.
"""
from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

RECORDING_FORMAT = "tidal.recording/1"


@dataclass(frozen=True)
class Recording:
    """One simulated run, sampled at ``fps`` frames per second after warm-up.

    time: (F,) [s] from the end of warm-up; lung_volume_l, gut_volume_l: (F,) [L];
    thorax_vertices: (F, N, 3) [m], thorax_faces: (M, 3) int; gut_vertices: (F, G, 3) [m],
    gut_faces: (K, 3) int; rib_angles_deg: (F, 20) rotation of each rib about its joint from its
    rest pose [deg] (left ribs 1..10 then right ribs 1..10); body_positions: (F, B, 3) and
    body_quaternions: (F, B, 4) (w, x, y, z) of the rigid bodies named in ``body_names``;
    landmarks: (F, L, 3) [m] surface points named in ``landmark_names``; activation: (F, 4) a(t)
    and contraction: (F, 4) r(t) of the control channels; meta: JSON-able run description.
    """

    fps: float
    time: np.ndarray
    lung_volume_l: np.ndarray
    gut_volume_l: np.ndarray
    thorax_vertices: np.ndarray
    thorax_faces: np.ndarray
    gut_vertices: np.ndarray
    gut_faces: np.ndarray
    rib_angles_deg: np.ndarray
    body_names: tuple[str, ...]
    body_positions: np.ndarray
    body_quaternions: np.ndarray
    landmark_names: tuple[str, ...]
    landmarks: np.ndarray
    activation: np.ndarray
    contraction: np.ndarray
    meta: dict = field(default_factory=dict)
    #: wall-clock timings of the run that made it [s]; not saved, so equal runs save equal bytes
    timing: dict = field(default_factory=dict, compare=False)

    @property
    def frame_count(self) -> int:
        return int(self.time.shape[0])

    def save_npz(self, path: str | Path) -> None:
        """Write the recording as a compressed .npz (no pickled objects), byte-identical for equal data.

        ``np.savez_compressed`` stamps each member with the current time; this writes the same
        format (readable by ``np.load``) with a fixed timestamp. Strings are unicode arrays.
        """
        arrays = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "timing":
                continue
            if f.name == "meta":
                arrays["meta_json"] = np.array(json.dumps(value, sort_keys=True))
            elif f.name in ("body_names", "landmark_names"):
                arrays[f.name] = np.array(value, dtype=np.str_)
            elif f.name == "fps":
                arrays[f.name] = np.array(float(value))
            else:
                arrays[f.name] = np.ascontiguousarray(value)
        arrays["format"] = np.array(RECORDING_FORMAT)
        write_npz(path, arrays)

    @classmethod
    def load_npz(cls, path: str | Path) -> "Recording":
        """Read a recording written by ``save_npz``. Raises ValueError if it is not one."""
        with np.load(path, allow_pickle=False) as data:
            check_format(data, RECORDING_FORMAT, path)
            kwargs = {}
            for f in fields(cls):
                if f.name == "timing":
                    continue
                if f.name == "meta":
                    kwargs["meta"] = json.loads(str(data["meta_json"]))
                elif f.name in ("body_names", "landmark_names"):
                    kwargs[f.name] = tuple(str(s) for s in data[f.name])
                elif f.name == "fps":
                    kwargs["fps"] = float(data["fps"])
                else:
                    if f.name not in data:
                        raise ValueError(f"recording array {f.name!r} must be present, got none")
                    kwargs[f.name] = data[f.name]
        return cls(**kwargs)


def check_format(data, expected: str, path: str | Path) -> None:
    """ValueError unless the opened .npz ``data`` says it holds ``expected`` (its ``format`` array)."""
    found = str(data["format"]) if "format" in data else None
    if found != expected:
        raise ValueError(f"{Path(path).name} format must be {expected!r}, got {found!r}")


def write_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Write arrays as a deflate-compressed .npz whose bytes depend only on the arrays."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name in sorted(arrays):
            buffer = io.BytesIO()
            np.lib.format.write_array(buffer, np.asanyarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, buffer.getvalue(), compresslevel=6)
