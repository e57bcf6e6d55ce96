"""The value the character exporters write: a character, its motion and its breath over time."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tidal.skinning.basis import reconstruct

from .model import Character, chain_transforms


@dataclass(frozen=True)
class MeshBreath:
    """The breath's blend shapes on one mesh of the character (bind space, applied before skinning).

    Attributes
    ----------
    mesh : int
        Index into ``Character.meshes``.
    vertices : (N,) int64
        The mesh's vertices the breath moves (its torso); every other vertex has zero offset.
    offsets : (K, N, 3) float64 [m]
        Each blend shape's offset at full weight, for those vertices.
    normal_offsets : (K, N, 3) float64
        Each blend shape's change of the unit normal at full weight (renormalise after adding).
    """

    mesh: int
    vertices: np.ndarray
    offsets: np.ndarray
    normal_offsets: np.ndarray


@dataclass(frozen=True)
class AnimatedCharacter:
    """A character playing a motion while it breathes, sampled at ``fps``.

    Attributes
    ----------
    character : Character
    fps : float [frames/s]
    local : (F, J, 4, 4) float64 [m]
        Each joint's transform relative to its parent (to the world for a root) per frame.
    shape_names : tuple of str, length K
        Blend-shape names, shared by every mesh's breath.
    weights : (F, K) float64
        Blend-shape weights per frame, in [0, 1].
    breath : tuple of MeshBreath
        One per mesh that breathes.
    name : str
        The output animation's name.
    source_animation : int or None
        Index (into ``character.animations``) of the file's own animation this one replays, so a
        writer editing the file can keep that animation's channels as they are; None when the motion
        came from elsewhere (a BVH) or there is none (the bind pose).
    cycles : int
        How many times that animation plays over in this one (a loop played until whole breaths
        fit, see ``characters.animate.animate``); 1 when it plays once.
    """

    character: Character
    fps: float
    local: np.ndarray
    shape_names: tuple[str, ...]
    weights: np.ndarray
    breath: tuple[MeshBreath, ...]
    name: str = "breath"
    source_animation: int | None = None
    cycles: int = 1

    @property
    def frame_count(self) -> int:
        return int(self.local.shape[0])

    def world(self) -> np.ndarray:
        """(F, J, 4, 4) float64 [m]: joint world transforms per frame."""
        return chain_transforms(self.local, self.character.skeleton.parents)

    def bind_offsets(self, mesh: int) -> np.ndarray:
        """(F, V, 3) float64 [m]: the breath's bind-space offsets of every vertex of one mesh per frame."""
        count = self.character.meshes[mesh].vertex_count
        out = np.zeros((self.frame_count, count, 3))
        for b in self.breath:
            if b.mesh == mesh:
                out[:, b.vertices] += reconstruct(b.offsets, self.weights)
        return out
