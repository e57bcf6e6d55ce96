"""Animated previews: a mesh playing over time, shaded and lit, front and side, as a GIF.

A small software renderer (orthographic views, a z-buffer, Gouraud-shaded Lambert light from the
upper front-left plus ambient) in a numba kernel, so a few seconds of a 15,000-vertex character
render in well under a second; Pillow (already installed with matplotlib) writes the GIF. Frames are
deterministic: same input, same bytes.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from numba import njit

from core.geometry import vertex_normals
from core.kernel_cache import drop_stale_kernels

drop_stale_kernels(__name__)   # numba's cache misses edits to other files (core.kernel_cache)

VIEW_SIZE = (200, 280)     #: (width, height) pixels of one view
LIGHT = np.array([0.35, 0.55, 0.75])   #: towards the light (upper front-left), normalised below
AMBIENT = 0.25
BACKGROUND = 255
GREY_STEP = 8   #: grey levels are multiples of this: 32 shades keep the GIF small (LZW) and smooth enough


@njit(cache=True)
def _rasterize(screen, depth, shade, faces, zbuffer, image):
    """Fill ``image`` (H, W) with the shade of the nearest triangle at each pixel (larger depth = nearer)."""
    height, width = image.shape
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay, bx, by, cx, cy = screen[a, 0], screen[a, 1], screen[b, 0], screen[b, 1], screen[c, 0], screen[c, 1]
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if abs(area) < 1e-12:
            continue
        x0 = max(int(np.floor(min(ax, bx, cx))), 0)
        x1 = min(int(np.ceil(max(ax, bx, cx))), width - 1)
        y0 = max(int(np.floor(min(ay, by, cy))), 0)
        y1 = min(int(np.ceil(max(ay, by, cy))), height - 1)
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                px, py = x + 0.5, y + 0.5
                w0 = ((bx - px) * (cy - py) - (by - py) * (cx - px)) / area
                w1 = ((cx - px) * (ay - py) - (cy - py) * (ax - px)) / area
                w2 = 1.0 - w0 - w1
                if w0 < 0.0 or w1 < 0.0 or w2 < 0.0:
                    continue
                z = w0 * depth[a] + w1 * depth[b] + w2 * depth[c]
                if z > zbuffer[y, x]:
                    zbuffer[y, x] = z
                    image[y, x] = w0 * shade[a] + w1 * shade[b] + w2 * shade[c]


def render_view(points: np.ndarray, faces: np.ndarray, view: str, centre: np.ndarray, extent_m: float,
                size: tuple[int, int] = VIEW_SIZE) -> np.ndarray:
    """One orthographic view of a mesh, grey levels.

    Parameters
    ----------
    points : (V, 3) float64 [m]
        Y up, +Z the front.
    faces : (M, 3) int
    view : str
        ``front`` (looking along -Z) or ``side`` (from the left, looking along -X).
    centre : (3,) float64 [m]
        The point at the middle of the picture (the camera follows a walking character).
    extent_m : float [m]
        The height the picture spans (fixed over an animation, so it does not zoom).
    size : (int, int)
        (width, height) [pixels].

    Returns
    -------
    (height, width) uint8
    """
    width, height = size
    if view == "front":
        horizontal, forward = 0, 2
        sign = 1.0
    elif view == "side":
        horizontal, forward = 2, 0
        sign = -1.0
    else:
        raise ValueError(f"view must be front or side, got {view!r}")
    scale = height / extent_m
    screen = np.empty((len(points), 2))
    screen[:, 0] = width / 2 + sign * (points[:, horizontal] - centre[horizontal]) * scale
    screen[:, 1] = height / 2 - (points[:, 1] - centre[1]) * scale
    light = LIGHT / np.linalg.norm(LIGHT)
    if view == "side":
        light = np.array([light[2], light[1], -light[0]])
    lambert = np.clip(vertex_normals(points, faces) @ light, 0.0, 1.0)
    shade = 255.0 * (AMBIENT + (1.0 - AMBIENT) * lambert) * 0.85
    image = np.full((height, width), float(BACKGROUND))
    zbuffer = np.full((height, width), -np.inf)
    _rasterize(screen, points[:, forward] * (1.0 if view == "front" else 1.0), shade,
               np.ascontiguousarray(faces, dtype=np.int64), zbuffer, image)
    return np.clip(image, 0, 255).astype(np.uint8)


def write_preview_gif(frames: np.ndarray, faces: np.ndarray, path: str | Path, fps: float, caption: str) -> Path:
    """A GIF of a mesh over time, front and side side by side, with a caption.

    Parameters
    ----------
    frames : (T, V, 3) float64 [m]
        The mesh's points per frame (Y up, +Z the front).
    faces : (M, 3) int
    path : str or Path
    fps : float [frames/s]
        Playback rate of the GIF.
    caption : str
        Written on every frame (say any exaggeration there).

    Returns
    -------
    Path
    """
    from PIL import Image, ImageDraw

    frames = np.asarray(frames, dtype=np.float64)
    lo, hi = frames.min(axis=1), frames.max(axis=1)                  # (T, 3) each frame's box
    width, height = VIEW_SIZE
    extent = 1.05 * max(float(np.max(hi[:, 1] - lo[:, 1])),
                        float(np.max(np.maximum(hi[:, 0] - lo[:, 0], hi[:, 2] - lo[:, 2]))) * height / width)
    centre = 0.5 * (lo + hi)
    centre[:, 1] = 0.5 * (lo[:, 1].min() + hi[:, 1].max())          # the floor stays put; x and z follow
    images = []
    for points, middle in zip(frames, centre):
        both = np.concatenate([render_view(points, faces, "front", middle, extent),
                               render_view(points, faces, "side", middle, extent)], axis=1)
        picture = Image.fromarray((both // GREY_STEP) * GREY_STEP, mode="L")
        ImageDraw.Draw(picture).text((4, 4), caption, fill=0)
        images.append(picture.convert("P"))
    duration = int(round(1000.0 / fps))
    images[0].save(path, save_all=True, append_images=images[1:], duration=duration, loop=0, optimize=False)
    return Path(path)
