"""The skin stage's values: SkinFrames (the skin over a whole recording) and BreathClip (one loop).

Both are frozen dataclasses of numpy arrays saved as deterministic .npz files (no pickles; the same
data gives the same bytes). Units: metres, seconds.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from tidal.core.errors import InputError
from tidal.core.npz import COUNT, NON_NEGATIVE, POSITIVE, NpzFile, floats, stored, triangles

SKIN_FORMAT = "tidal.skin/2"
CLIP_FORMAT = "tidal.clip/1"


@dataclass(frozen=True)
class SkinFrames(NpzFile):
    """The tessellated skin over a recording at the output rate.

    F frames, V vertices, M faces.

    Attributes
    ----------
    time : (F,) float64 [s]
    frames : (F, V, 3) float32 [m]
    normals : (F, V, 3) float32
        Unit normals.
    tangents : (F, V, 3) float32
        Unit tangents: the surface's direction around the torso (increasing u).
    lung_volume_l : (F,) float64 [L]
        At those times.
    faces : (M, 3) int32
        Outward winding.
    uv : (V, 2) float64
        In [0, 1]: u around from the front midline, v from pelvis to neck.
    rows, columns : int
        The grid: V = rows x (columns + 1), the seam column duplicated.
    meta : dict
        style (its TOML mapping), fps, rows, columns, skin_config, secondary_volume_error_max.
    """

    # what each saved array holds (core.npz.Member): letters are sizes every array naming them shares
    time: np.ndarray = stored(floats("F"))
    frames: np.ndarray = stored(floats("F", "V", 3, dtype=np.float32))
    normals: np.ndarray = stored(floats("F", "V", 3, dtype=np.float32))
    tangents: np.ndarray = stored(floats("F", "V", 3, dtype=np.float32))
    lung_volume_l: np.ndarray = stored(floats("F"))
    faces: np.ndarray = stored(triangles("V"))
    uv: np.ndarray = stored(floats("V", 2))
    rows: int = stored(COUNT)
    columns: int = stored(COUNT)
    meta: dict

    NPZ_FORMAT = SKIN_FORMAT
    NPZ_FIELD = "skin"

    @classmethod
    def checked(cls, skin: "SkinFrames", field: str) -> "SkinFrames":
        """Also: V is ``rows x (columns + 1)`` (the surface's grid, its seam column doubled)."""
        vertices = skin.frames.shape[1]
        if vertices != skin.rows * (skin.columns + 1):
            raise InputError(f"{field}.frames", f"hold rows x (columns + 1) = {skin.rows * (skin.columns + 1)} "
                                                "vertices a frame", vertices)
        return skin


@dataclass(frozen=True)
class BreathClip(NpzFile):
    """One looping breath as offsets from the relaxed end-of-exhale shape (the bind shape).

    F frames, V vertices, M faces, K basis shapes.

    Attributes
    ----------
    rest_points : (V, 3) float64 [m]
    faces : (M, 3) int
    uv : (V, 2) float64
    rest_normals : (V, 3) float64
    offsets : (F, V, 3) float64 [m]
        In the rest frame (frame 0 is zero; frame F would equal frame 0).
    normal_offsets : (F, V, 3) float64
        Per-frame unit normal minus rest normal.
    tangent_frames : (V, 3, 3) float64
        Rows (tangent, bitangent, normal) at rest.
    tangent_offsets : (F, V, 3) float64 [m]
        Offsets along those rows (for vertex textures after skinning).
    basis : (K, V, 3) float64 [m]
    weights : (F, K) float64
        offsets ≈ weights @ basis within basis_max_error_m; each basis shape is the offset at full
        weight, and its weights peak at exactly 1 (tidal's clips: range [0, 1], a basis vector of both
        signs split into two shapes; a clip from elsewhere may hold any).
    basis_max_error_m : float [m]
    lung_volume_l : (F,) float64 [L]
    fps : float [1/s]
        The playback rate, F / period_s, so F frames last exactly one breath.
    period_s : float [s]
    loop_seam_mm : float [mm]
    meta : dict
        style (its TOML mapping), rows, columns, skin_config, t_start_s (where the loop starts in the
        recording), secondary_volume_error_max, basis_components (the PCA vectors before they were
        split into halves).
    """

    # what each saved array holds (core.npz.Member): letters are sizes every array naming them shares
    rest_points: np.ndarray = stored(floats("V", 3))
    faces: np.ndarray = stored(triangles("V"))
    uv: np.ndarray = stored(floats("V", 2))
    rest_normals: np.ndarray = stored(floats("V", 3))
    offsets: np.ndarray = stored(floats("F", "V", 3))
    normal_offsets: np.ndarray = stored(floats("F", "V", 3))
    tangent_frames: np.ndarray = stored(floats("V", 3, 3))
    tangent_offsets: np.ndarray = stored(floats("F", "V", 3))
    basis: np.ndarray = stored(floats("K", "V", 3))
    weights: np.ndarray = stored(floats("F", "K"))
    basis_max_error_m: float = stored(NON_NEGATIVE)
    lung_volume_l: np.ndarray = stored(floats("F"))
    fps: float = stored(POSITIVE)
    period_s: float = stored(POSITIVE)
    loop_seam_mm: float = stored(NON_NEGATIVE)
    meta: dict

    @property
    def frame_count(self) -> int:
        """F, the number of frames in the loop."""
        return int(self.offsets.shape[0])

    def head(self, frames: int) -> "BreathClip":
        """A shot's clip (``meta.looping`` False) cut to its first ``frames`` frames (at most F), its
        ``period_s`` their length: what plays of it under a motion. The basis bound still holds (it
        bounds every frame)."""
        if self.meta.get("looping", True) is not False:
            raise ValueError("only a shot's clip (one that plays once) can be cut")
        n = max(1, min(int(frames), self.frame_count))
        return dataclasses.replace(self, offsets=self.offsets[:n], normal_offsets=self.normal_offsets[:n],
                                   tangent_offsets=self.tangent_offsets[:n], weights=self.weights[:n],
                                   lung_volume_l=self.lung_volume_l[:n], period_s=n / float(self.fps))

    # read back by NpzFile.load_npz: each array's kind, shape and sizes (every V, F and K the same)
    # and finite values; how the arrays agree beyond their shapes (the basis bound, the style's
    # name) is exporters.common.check_clip's, which also checks clips that were never saved
    NPZ_FORMAT = CLIP_FORMAT
    NPZ_FIELD = "clip"
