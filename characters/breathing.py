"""tidal's breath clip carried onto a character: blend shapes on its torso and weights over time.

The clip's blend shapes (its PCA basis, each the offset at full weight) are expressed in tidal's
tangent frames and mapped onto the character's torso by ``characters.torso`` (a linear map), so
the character gets K shapes driven by the clip's own weights. A fixed style plays its loop at the
style's period: the breath's phase at time t is ``t / period mod 1``, and the weights are the
clip's, interpolated linearly between its frames (the loop is seamless, so the phase wraps
without a jump).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tidal.core.errors import InputError
from tidal.skinning.basis import reconstruct, shape_normal_offsets
from tidal.skinning.offsets import to_tangent_space

from .animated import MeshBreath
from .model import Character
from .torso import TorsoFrame, map_character_torso, torso_frame

#: joint-name fragments that mark breast joints (rigs for characters with breasts often have them)
BREAST_NAME_PARTS = ("breast", "boob", "pec")


@dataclass(frozen=True)
class TorsoJoints:
    """The joints that locate the torso, indices into the character's skeleton.

    Attributes
    ----------
    hips, neck : int
    left, right : int
        A left/right pair across the chest (clavicles or upper arms) giving the facing.
    torso : tuple of int
        Joints whose skin weights make the torso: hips, spine, chest, clavicles, breasts.
    """

    hips: int
    neck: int
    left: int
    right: int
    torso: tuple[int, ...]


def torso_joints_from_roles(character: Character, roles) -> TorsoJoints:
    """The torso's joints from a ``characters.skeletons.SkeletonMap`` of the character.

    Raises
    ------
    InputError
        No hips, neck or left/right pair among the roles (the message says to pass ``--joint-map``).
    """
    names = character.skeleton.joint_names
    left = next((j for j in (roles.clavicle_l, roles.upper_arm_l, roles.thigh_l) if j is not None), None)
    right = next((j for j in (roles.clavicle_r, roles.upper_arm_r, roles.thigh_r) if j is not None), None)
    if roles.hips is None or roles.neck is None or left is None or right is None:
        raise InputError("joint_map", "be given (--joint-map MAP.toml): the character's hips, neck and a "
                                      "left/right pair were not all found", list(names[:6]))
    torso = {roles.hips, *roles.spine}
    torso.update(j for j in (roles.clavicle_l, roles.clavicle_r) if j is not None)
    torso.update(j for j, name in enumerate(names) if any(p in name.lower() for p in BREAST_NAME_PARTS))
    return TorsoJoints(hips=roles.hips, neck=roles.neck, left=left, right=right, torso=tuple(sorted(torso)))


@dataclass(frozen=True)
class CharacterBreath:
    """The breath on every mesh of a character, and what the mapping found.

    Attributes
    ----------
    meshes : tuple of MeshBreath
        One per mesh with torso vertices.
    frame : TorsoFrame
    scale : float
        Character torso length over tidal's.
    weights : tuple of (V,) float64
        Every mesh's torso weights (zeros where it does not breathe).
    """

    meshes: tuple[MeshBreath, ...]
    frame: TorsoFrame
    scale: float
    weights: tuple[np.ndarray, ...]


def breath_on_character(character: Character, joints: TorsoJoints, clip) -> CharacterBreath:
    """Map the clip's blend shapes onto every mesh of the character.

    Parameters
    ----------
    character : Character
    joints : TorsoJoints
    clip : skinning.clip.BreathClip

    Raises
    ------
    InputError
        No vertex of any mesh is weighted to the torso joints.
    """
    frame = torso_frame(character.skeleton, joints.hips, joints.neck, joints.left, joints.right)
    rows, columns = int(clip.meta["rows"]), int(clip.meta["columns"])
    basis_tangent = to_tangent_space(np.asarray(clip.basis, dtype=np.float64), clip.tangent_frames)
    normal_shapes = shape_normal_offsets(clip.weights, clip.normal_offsets)
    normal_tangent = to_tangent_space(normal_shapes, clip.tangent_frames)
    breaths, all_weights = [], []
    torso = map_character_torso(list(character.meshes), frame, joints.torso, clip)
    if torso is not None:
        offsets = torso.values(basis_tangent, rows, columns)
        normal_offsets = torso.values(normal_tangent, rows, columns, lengths=False)
    for m, mesh in enumerate(character.meshes):
        weights = np.zeros(mesh.vertex_count)
        vertices = torso.mesh_vertices(m) if torso is not None else np.empty(0, dtype=np.int64)
        all_weights.append(weights)
        if not vertices.size:
            continue
        welded = torso.index[m][vertices]
        weights[vertices] = torso.weights[welded]
        breaths.append(MeshBreath(mesh=m, vertices=vertices, offsets=offsets[:, welded],
                                  normal_offsets=normal_offsets[:, welded]))
    if not breaths:
        raise InputError("character", "have vertices skinned to its torso joints (hips, spine, chest)",
                         [character.skeleton.joint_names[j] for j in joints.torso][:6])
    return CharacterBreath(meshes=tuple(breaths), frame=frame, scale=torso.scale, weights=tuple(all_weights))


def fixed_style_weights(clip, times: np.ndarray) -> np.ndarray:
    """The clip's blend-shape weights at ``times``, looping at its period.

    Parameters
    ----------
    clip : skinning.clip.BreathClip
    times : (T,) float64 [s]

    Returns
    -------
    (T, K) float64
    """
    frames = clip.weights.shape[0]
    position = np.mod(np.asarray(times, dtype=np.float64) / clip.period_s, 1.0) * frames
    k0 = np.floor(position).astype(np.int64) % frames
    k1 = (k0 + 1) % frames
    fraction = (position - np.floor(position))[:, None]
    return clip.weights[k0] * (1.0 - fraction) + clip.weights[k1] * fraction


def clip_on_mesh(character: Character, breath: CharacterBreath, clip, mesh: int):
    """The breath loop on one mesh of the character as a ``skinning.clip.BreathClip``, for the
    vertex-texture exporter: the clip's frames and weights, the character's bind mesh, its offsets
    in bind space (zero off the torso) and along each vertex's tangent frame (to add after skinning).

    Parameters
    ----------
    character : Character
    breath : CharacterBreath
    clip : skinning.clip.BreathClip
    mesh : int
        Index into ``character.meshes``; must breathe.

    Returns
    -------
    skinning.clip.BreathClip
    """
    from tidal.skinning.clip import BreathClip
    from tidal.skinning.offsets import to_tangent_space

    from .torso import tangent_frames_around

    source = character.meshes[mesh]
    b = next(x for x in breath.meshes if x.mesh == mesh)
    count = source.vertex_count
    basis = np.zeros((b.offsets.shape[0], count, 3))
    basis[:, b.vertices] = b.offsets
    normal_basis = np.zeros_like(basis)
    normal_basis[:, b.vertices] = b.normal_offsets
    weights = np.asarray(clip.weights, dtype=np.float64)
    offsets = reconstruct(basis, weights)   # a matrix product (BLAS): a shot has hundreds of shapes
    normal_offsets = reconstruct(normal_basis, weights)
    # the texture's frames are the mesh's own (its normals, as an engine has them): the bind-space
    # offsets are only re-expressed in them, exactly
    frames = tangent_frames_around(source.points, source.normals, breath.frame)
    uv = source.uv if source.uv is not None else np.zeros((count, 2))
    return BreathClip(rest_points=source.points, faces=source.faces, uv=uv, rest_normals=source.normals,
                      offsets=offsets, normal_offsets=normal_offsets, tangent_frames=frames,
                      tangent_offsets=to_tangent_space(offsets, frames), basis=basis, weights=weights,
                      basis_max_error_m=0.0, lung_volume_l=np.asarray(clip.lung_volume_l), fps=float(clip.fps),
                      period_s=float(clip.period_s), loop_seam_mm=float(clip.loop_seam_mm),
                      meta={**clip.meta, "character": character.name, "mesh": source.name})
