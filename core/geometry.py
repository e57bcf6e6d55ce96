"""Mesh geometry in numpy: signed volume and normals.

Meshes are ``points (P, 3) float64 [m]`` and ``faces (F, 3) int`` wound counter-clockwise seen
from outside. (The simulation's hot loop has its own numba kernel for the volume,
``sim.soft.mesh_volume_indexed``, checked against :func:`signed_volume` in the tests.)
"""
from __future__ import annotations

import numpy as np


def signed_volume(points: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed triangle mesh: the sum of signed tetrahedra from the origin.

    Parameters
    ----------
    points : (P, 3) float64 [m]
        Vertex positions.
    faces : (F, 3) int
        Vertex indices. Outward (counter-clockwise seen from outside) winding gives a positive volume.

    Returns
    -------
    float [m^3]
        The signed volume.
    """
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def unit_vectors(vectors: np.ndarray) -> np.ndarray:
    """Vectors scaled to unit length; a zero vector (no direction to keep) stays zero.

    Parameters
    ----------
    vectors : (..., 3) float64
        Any lengths.

    Returns
    -------
    (..., 3) float64
    """
    length = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.divide(vectors, length, out=np.zeros_like(vectors), where=length > 0.0)


def vertex_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals of a triangle mesh.

    Parameters
    ----------
    points : (V, 3) float64 [m]
    faces : (M, 3) int
        Counter-clockwise seen from outside.

    Returns
    -------
    (V, 3) float64
        A vertex no face touches (or whose faces cancel) gets +Y, so every normal is a unit vector.
    """
    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces)
    a = points[faces[:, 0]]
    area_normals = np.cross(points[faces[:, 1]] - a, points[faces[:, 2]] - a)   # 2 x area x unit normal
    normals = np.zeros_like(points)
    for corner in range(3):
        for axis in range(3):
            normals[:, axis] += np.bincount(faces[:, corner], weights=area_normals[:, axis], minlength=len(points))
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.where(length > 1e-300, normals / np.maximum(length, 1e-300), np.array([0.0, 1.0, 0.0]))


def face_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit normals of the faces.

    Parameters
    ----------
    points : (P, 3) float64 [m]
        Vertex positions.
    faces : (F, 3) int
        Vertex indices.

    Returns
    -------
    (F, 3) float64
        ``(b - a) x (c - a)`` normalised; a degenerate face gets a zero normal.
    """
    a = points[faces[:, 0]]
    return unit_vectors(np.cross(points[faces[:, 1]] - a, points[faces[:, 2]] - a))


def icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere (an icosahedron subdivided), its vertices in a fixed order.

    Parameters
    ----------
    subdivisions : int
        Each splits every face into four (0: the icosahedron's 20 faces).

    Returns
    -------
    vertices : (N, 3) float64
        Unit length.
    faces : (M, 3) int64
        Outward winding.
    """
    t = (1.0 + 5 ** 0.5) / 2.0
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
             (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
             (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5),
             (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    v = [np.array(p, dtype=float) / np.linalg.norm(p) for p in verts]
    for _ in range(subdivisions):
        cache: dict[tuple[int, int], int] = {}

        def mid(i: int, j: int, cache: dict[tuple[int, int], int] = cache) -> int:
            key = (min(i, j), max(i, j))
            if key not in cache:
                m = v[i] + v[j]
                v.append(m / np.linalg.norm(m))
                cache[key] = len(v) - 1
            return cache[key]

        faces = [f for a, b, c in faces for f in ((a, mid(a, b), mid(a, c)), (b, mid(b, c), mid(a, b)),
                                                  (c, mid(a, c), mid(b, c)), (mid(a, b), mid(b, c), mid(a, c)))]
    return np.array(v), np.array(faces, dtype=np.int64)


def rotate_each(frames: np.ndarray, vectors: np.ndarray, transpose: bool = False) -> np.ndarray:
    """``frames[v] @ vectors[..., v, :]`` for every vertex v (or with each frame transposed).

    Nine whole-array products, summed in the order an einsum sums them: a shot's clip holds
    millions of vectors, and einsum's loop over them is several times slower.

    Parameters
    ----------
    frames : (V, 3, 3) float64
    vectors : (..., V, 3) float64
    transpose : bool

    Returns
    -------
    (..., V, 3) float64
    """
    out = np.empty(np.broadcast_shapes(vectors.shape, vectors.shape[:-2] + (frames.shape[0], 3)))
    for i in range(3):
        row = [frames[:, j, i] if transpose else frames[:, i, j] for j in range(3)]
        out[..., i] = row[0] * vectors[..., 0] + row[1] * vectors[..., 1] + row[2] * vectors[..., 2]
    return out
