"""A compact blend-shape basis for a breath loop's offsets.

Blend shapes add weighted offsets to the rest shape, so the basis is a PCA of the offsets WITHOUT
subtracting their mean: reconstruction = weights @ basis, and a zero offset (the loop's frame 0,
the rest shape) has zero weights and reconstructs to exactly zero. The offsets (n, V, 3) are
flattened to an (n, 3V) matrix X; its right singular vectors are the basis and the weights are the
projections X @ basis^T, the least-squares weights for an orthonormal basis.

Units: offsets, basis times weights and errors in metres [m]. The basis vectors are unit length
(dimensionless); the weights carry the metres. Shapes: n frames, V vertices, K basis vectors.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from tidal.core import validate as val
from tidal.core.errors import caller_error, invalid
from tidal.core.kernel_cache import drop_stale_kernels

drop_stale_kernels(__name__)   # numba's cache misses edits to other files (core.kernel_cache)

#: [m] Default bound on the largest per-vertex reconstruction error: 0.1 mm is below what a
#: viewer sees on a torso a metre or two away, and well above float32 export rounding (~1e-8 m).
DEFAULT_MAX_ERROR_M = 1e-4


def _offsets_array(offsets: np.ndarray) -> np.ndarray:
    offsets = np.asarray(offsets, dtype=np.float64)
    if offsets.ndim != 3 or offsets.shape[2] != 3 or offsets.shape[0] < 1 or offsets.shape[1] < 1:
        raise invalid("offsets", "have shape (n, V, 3) with n, V >= 1", offsets.shape)
    if not np.all(np.isfinite(offsets)):
        raise invalid("offsets", "be finite", float(offsets[~np.isfinite(offsets)][0]))
    return offsets


def _canonical_signs(right_vectors: np.ndarray) -> np.ndarray:
    """Flip each row so its largest-magnitude component is positive (the first one on a tie).

    Singular vectors are defined up to sign; fixing it makes the same input give the same bytes,
    and the input -X give the same basis with negated weights.
    """
    largest = np.argmax(np.abs(right_vectors), axis=1)
    signs = np.sign(right_vectors[np.arange(right_vectors.shape[0]), largest])
    signs[signs == 0.0] = 1.0  # an all-zero row (cannot come out of the SVD) keeps its sign
    return right_vectors * signs[:, None]


def _largest_vertex_error(residual: np.ndarray) -> float:
    """max over frames and vertices of the Euclidean norm of residual (n, 3V) [m]."""
    per_vertex = residual.reshape(residual.shape[0], -1, 3)
    return float(np.sqrt(np.max(np.sum(per_vertex * per_vertex, axis=2))))


@njit(cache=True, fastmath=False, error_model="numpy")
def _first_count_within(residual: np.ndarray, weights: np.ndarray, vectors: np.ndarray, bound: float) -> int:
    """The smallest K whose residual, ``residual - weights[:, :K] @ vectors[:K]`` peeled one
    component at a time (``residual`` (n, 3V) is overwritten), has its largest per-vertex norm
    within ``bound``; ``len(vectors)`` when none does. Each step's update and its largest norm are
    one pass over the residual (what ``np.outer`` and :func:`_largest_vertex_error` compute, the
    same products and sums, without their temporaries: a shot's thousands of frames take dozens of
    steps)."""
    frames, width = residual.shape
    for j in range(vectors.shape[0]):
        largest = 0.0
        for f in range(frames):
            w = weights[f, j]
            for i in range(0, width, 3):
                x = residual[f, i] - w * vectors[j, i]
                y = residual[f, i + 1] - w * vectors[j, i + 1]
                z = residual[f, i + 2] - w * vectors[j, i + 2]
                residual[f, i], residual[f, i + 1], residual[f, i + 2] = x, y, z
                norm2 = x * x + y * y + z * z
                if norm2 > largest:
                    largest = norm2
        if np.sqrt(largest) <= bound:
            return j + 1
    return vectors.shape[0]


#: from this many frames on (a shot's clip, not a loop's), the right singular vectors come from the
#: frames' Gram matrix: its eigendecomposition is several times cheaper than the SVD of the offsets
#: (1,900 frames x 7,800 coordinates: 2 s against 7 s), and exact enough for every component a
#: basis within a tenth of a millimetre uses (their singular values stay above GRAM_RELATIVE_CUTOFF
#: of the largest); the scan below measures the real error either way
GRAM_MIN_FRAMES = 512
GRAM_RELATIVE_CUTOFF = 1e-6


def _gram_right_vectors(matrix: np.ndarray) -> np.ndarray | None:
    """(R, 3V) orthonormal right singular vectors of ``matrix`` (n, 3V), by decreasing singular value,
    from the eigenvectors of ``matrix @ matrix.T``: those whose singular value is above
    ``GRAM_RELATIVE_CUTOFF`` of the largest (None when the matrix is zero)."""
    gram = matrix @ matrix.T
    values, vectors = np.linalg.eigh(gram)
    order = np.argsort(values)[::-1]
    values, vectors = values[order], vectors[:, order]
    if not values.size or values[0] <= 0.0:
        return None
    singular = np.sqrt(np.maximum(values, 0.0))
    kept = singular > GRAM_RELATIVE_CUTOFF * singular[0]
    right = (vectors[:, kept].T @ matrix) / singular[kept][:, None]
    # one Gram-Schmidt pass (QR) cleans the rounding the division leaves in the small components
    q, r = np.linalg.qr(right.T)
    return (q * np.sign(np.diag(r))).T


def pca_basis(offsets: np.ndarray, max_error_m: float = DEFAULT_MAX_ERROR_M, k: int | None = None
              ) -> tuple[np.ndarray, np.ndarray, float]:
    """Uncentred PCA basis of ``offsets``.

    With ``k`` None, K is the smallest count (>= 1) whose largest per-vertex reconstruction error,
    the Euclidean norm over all frames and vertices, is <= ``max_error_m``; K <= min(n, 3V), and
    K = min(n, 3V) reproduces the offsets to rounding. With ``k`` given, K = k and ``max_error_m``
    is not used for the choice. A bound below floating-point rounding cannot be met; then
    K = min(n, 3V) and the achieved error shows by how much it was missed.

    Parameters
    ----------
    offsets : (n, V, 3) float64 [m]
    max_error_m : float [m]
        Bound on the largest per-vertex reconstruction error; positive and finite.
    k : int, optional
        A fixed basis size, in [1, min(n, 3V)] (n for any real mesh, where 3V > n).

    Returns
    -------
    basis : (K, V, 3) float64
        Orthonormal rows (as flattened 3V vectors) ordered by decreasing singular value, each signed
        so its largest-magnitude component is positive.
    weights : (n, K) float64 [m]
    max_error_m_achieved : float [m]
        The largest per-vertex error of :func:`reconstruct` (basis, weights) against the offsets.

    Raises
    ------
    ValueError
        ``offsets`` is not a finite (n, V, 3) array, ``max_error_m`` is not a positive finite
        number, or ``k`` is not an integer in [1, min(n, 3V)].
    """
    offsets = _offsets_array(offsets)
    frame_count, vertex_count, _ = offsets.shape
    rank_limit = min(frame_count, 3 * vertex_count)
    with caller_error():
        max_error_m = val.positive("max_error_m", max_error_m)
        if k is not None:
            k = val.check_integer("k", k, lo=1, hi=rank_limit)

    matrix = offsets.reshape(frame_count, 3 * vertex_count)

    def vectors_and_weights(gram: bool) -> tuple[np.ndarray, np.ndarray]:
        right = _gram_right_vectors(matrix) if gram else None
        if right is None:
            right = np.linalg.svd(matrix, full_matrices=False)[2]
        right = _canonical_signs(right[:rank_limit])
        # Projections rather than U S: a zero frame gets exactly zero weights, and the weights are
        # the least-squares ones for the (orthonormal) basis as rounded.
        return right, matrix @ right.T

    def first_count(right: np.ndarray, weights: np.ndarray) -> int:
        # Peel one component at a time off the residual; the per-vertex maximum need not fall
        # monotonically with K, so scan upward and stop at the first K within the bound.
        return _first_count_within(matrix.copy(), np.ascontiguousarray(weights), np.ascontiguousarray(right),
                                   float(max_error_m))

    right_vectors, all_weights = vectors_and_weights(k is None and frame_count >= GRAM_MIN_FRAMES)
    if k is None:
        count = first_count(right_vectors, all_weights)
        if count == len(right_vectors) < rank_limit:   # the Gram vectors ran out first: the exact SVD's
            right_vectors, all_weights = vectors_and_weights(False)
            count = first_count(right_vectors, all_weights)
    else:
        count = int(k)

    basis = np.ascontiguousarray(right_vectors[:count].reshape(count, vertex_count, 3))
    weights = np.ascontiguousarray(all_weights[:, :count])
    achieved = _largest_vertex_error((offsets - reconstruct(basis, weights)).reshape(frame_count, -1))
    return basis, weights, achieved


def reconstruct(basis: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Offsets = weights @ basis.

    Parameters
    ----------
    basis : (K, V, 3) float64
    weights : (n, K) float64 [m]

    Returns
    -------
    (n, V, 3) float64 [m]

    Raises
    ------
    ValueError
        The shapes do not match.
    """
    basis = np.asarray(basis, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    if basis.ndim != 3 or basis.shape[2] != 3:
        raise invalid("basis", "have shape (K, V, 3)", basis.shape)
    if weights.ndim != 2 or weights.shape[1] != basis.shape[0]:
        raise invalid("weights", f"have shape (n, {basis.shape[0]})", weights.shape)
    count, vertex_count, _ = basis.shape
    flat = weights @ basis.reshape(count, 3 * vertex_count)
    return flat.reshape(weights.shape[0], vertex_count, 3)


def as_blend_shapes(basis: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Turn a basis into blend shapes whose weights run from 0 to 1.

    Blender's shape-key sliders run from 0 to 1 and its glTF importer clamps imported weights to
    them (glTF-Blender-IO issue 1364), so a basis vector whose weights change sign becomes two shapes:
    its positive half (the offset at the largest positive weight, weighted max(w, 0) / max(w)) and
    its negative half (the offset at the most negative weight, weighted min(w, 0) / min(w)). A vector
    of one sign stays one shape. weights @ shapes is unchanged, every shape's weights lie in [0, 1]
    and peak at exactly 1, and zero weights are the rest shape. Playback that interpolates weights
    linearly between frames gives the same offsets too: between two frames on either side of zero,
    the halves' ramps add up to the original straight line.

    Parameters
    ----------
    basis : (K, V, 3) float64
    weights : (n, K) float64 [m]

    Returns
    -------
    shapes : (K', V, 3) float64 [m]
        K <= K' <= 2K, in the basis's order with a positive half before its negative half.
    weights : (n, K') float64
        Dimensionless, in [0, 1].
    """
    basis = np.asarray(basis, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    shapes, curves = [], []
    for vector, w in zip(basis, weights.T):
        high, low = w.max(initial=0.0), w.min(initial=0.0)
        for peak in (high, low):
            if peak != 0.0:
                half = np.maximum(w / peak, 0.0)   # exactly 1 at the peak (x / x)
                shapes.append(vector * peak)
                curves.append(half)
    if not shapes:   # nothing moves: one all-zero shape, never weighted
        return np.zeros_like(basis[:1]), np.zeros((weights.shape[0], 1))
    return np.stack(shapes), np.stack(curves, axis=1)


def shape_normal_offsets(weights: np.ndarray, normal_offsets: np.ndarray) -> np.ndarray:
    """Per-shape normal offsets: the least-squares solution N of ``weights @ N = normal_offsets``.

    A renderer adds ``sum_k w_k N_k`` to the rest normal and renormalises (USD ``normalOffsets``,
    glTF NORMAL morph-target deltas). Directions the weights never excite get the minimum-norm
    (zero) solution.

    Parameters
    ----------
    weights : (F, K) float64
        Blend-shape weights (each shape's weights peak at 1).
    normal_offsets : (F, V, 3) float64
        Per frame, the unit normal minus the rest normal.

    Returns
    -------
    (K, V, 3) float64
    """
    weights = np.asarray(weights, dtype=np.float64)
    frames, vertices, _ = normal_offsets.shape
    # lstsq's solution as the weights' pseudo-inverse (lstsq against the F x F identity: the same
    # cut-off of small singular values, and quiet for extreme weights), then one matrix product:
    # LAPACK's least squares is slow for the thousands of right-hand sides a shot's clip has
    inverse = np.linalg.lstsq(weights, np.eye(frames), rcond=None)[0] if weights.size else weights.T
    right = np.asarray(normal_offsets, dtype=np.float64).reshape(frames, -1)
    with np.errstate(over="ignore", invalid="ignore"):
        solution = inverse @ right
    if not np.all(np.isfinite(solution)):   # weights near the smallest floats: lstsq itself, as before
        solution = np.linalg.lstsq(weights, right, rcond=None)[0]
    return solution.reshape(weights.shape[1], vertices, 3)
