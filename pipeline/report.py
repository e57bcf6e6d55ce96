"""The run report: ``out/<style>/report.html``, self-contained (every picture inline), and its PNGs.

Pictures: lung volume over time (the paper's Fig. 6, every style of the run on one plot), rib
rotations (Fig. 9), skin cross-sections (Fig. 8), and the torso at full exhale and full inhale
coloured by offset magnitude (Fig. 2). Then the metrics against the physiology targets.
"""
from __future__ import annotations

import base64
import html
import json
from pathlib import Path
from typing import Mapping

import matplotlib
import matplotlib.style
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from .plots import FIGURE_DPI, PNG_METADATA

VIEW_ELEVATION, VIEW_AZIMUTH = 10.0, -60.0   #: deg: from the front-left, slightly above


def plot_torso(clip, path: str | Path) -> None:
    """The skin at full exhale (the rest shape) and at full inhale, coloured by offset magnitude [mm]."""
    inhale = int(np.argmax(clip.lung_volume_l))
    top = float(np.linalg.norm(clip.offsets, axis=2).max() * 1e3) or 1.0
    plot_breath_pair(clip.rest_points, clip.faces, clip.offsets[0], clip.offsets[inhale], top, path)


def plot_breath_pair(rest_points: np.ndarray, faces: np.ndarray, exhale: np.ndarray, inhale: np.ndarray, top_mm: float,
                     path: str | Path) -> None:
    """A mesh at full exhale and at full inhale side by side, coloured by offset magnitude (Fig. 2).

    Parameters
    ----------
    rest_points : (V, 3) float64 [m]
        Y up, +Z forward.
    faces : (M, 3) int
    exhale, inhale : (V, 3) float64 [m]
        Offsets from rest at the two instants.
    top_mm : float [mm]
        The colour scale's top.
    path : str or Path
        The PNG to write.
    """
    faces = np.asarray(faces)
    with matplotlib.style.context("default"):
        figure = Figure(figsize=(10.0, 5.2), dpi=FIGURE_DPI, layout="constrained")
        FigureCanvasAgg(figure)
        cmap = matplotlib.colormaps["magma"]
        for k, (offsets, title) in enumerate(((exhale, "full exhale (rest)"), (inhale, "full inhale"))):
            ax = figure.add_subplot(1, 2, k + 1, projection="3d")
            points = rest_points + offsets
            magnitude = np.linalg.norm(offsets, axis=1) * 1e3
            # plot as (x, z, y) so the torso stands up in matplotlib's z-up axes
            tris = points[faces][:, :, [0, 2, 1]]
            colour = cmap(magnitude[faces].mean(axis=1) / top_mm)
            ax.add_collection3d(Poly3DCollection(tris, facecolors=colour, edgecolors="none"))
            lo, hi = rest_points.min(axis=0), rest_points.max(axis=0)
            half = 0.5 * float((hi - lo).max())
            centre = 0.5 * (lo + hi)
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[2] - half, centre[2] + half)
            ax.set_zlim(centre[1] - half, centre[1] + half)
            ax.view_init(elev=VIEW_ELEVATION, azim=VIEW_AZIMUTH)
            ax.set_axis_off()
            ax.set_title(title)
        mappable = matplotlib.cm.ScalarMappable(norm=matplotlib.colors.Normalize(0.0, top_mm), cmap=cmap)
        figure.colorbar(mappable, ax=figure.axes, shrink=0.6, label="offset from rest [mm]")
        figure.savefig(path, format="png", dpi=FIGURE_DPI, metadata=PNG_METADATA)


def _image(path: Path, alt: str, kind: str = "png") -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<figure><img alt="{html.escape(alt)}" src="data:image/{kind};base64,{data}">'
            f'<figcaption>{html.escape(alt)}</figcaption></figure>')


def write_report(images: Mapping[str, Path], metrics: dict, skin_metrics: dict, path: str | Path,
                 animations: Mapping[str, Path] | None = None) -> None:
    """A self-contained HTML page: the animations (caption → GIF), the pictures (caption → PNG) and
    the metrics tables, every picture inline."""
    rows = "".join(
        f"<tr><td>{html.escape(t['quantity'])}</td><td>{html.escape(str(t['measured']))}</td>"
        f"<td>{html.escape(t['target'])}</td><td class=\"{'met' if t['met'] else 'not' if t['met'] is False else ''}\">"
        f"{'met' if t['met'] else 'NOT met' if t['met'] is False else '–'}</td></tr>"
        for t in metrics.get("targets", []))
    skin_rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(_fmt(v))}</td></tr>"
                        for k, v in sorted(skin_metrics.items()))
    style = html.escape(str(metrics.get("style", "")))
    nan = float("nan")
    summary = (f"{metrics.get('sim_seconds', 0):.1f} s simulated;\ntidal volume "
               f"{metrics.get('tidal_volume_l', nan):.3f} L at {metrics.get('breath_rate_bpm', nan):.2f} "
               "breaths per minute.")
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>tidal: {style}</title>
<style>
body {{ font-family: sans-serif; max-width: 1100px; margin: 2em auto; color: #222; }}
img {{ max-width: 100%; }} figure {{ margin: 1.5em 0; }} figcaption {{ color: #555; font-size: 0.9em; }}
table {{ border-collapse: collapse; margin: 1em 0; }} td, th {{ border: 1px solid #ccc; padding: 0.3em 0.6em; }}
td.met {{ color: #060; font-weight: bold; }} td.not {{ color: #a00; font-weight: bold; }}
</style></head><body>
<h1>tidal: {style} breath</h1>
<p>{summary}</p>
<h2>Physiology</h2>
<table><tr><th>quantity</th><th>measured</th><th>target</th><th>verdict</th></tr>{rows}</table>
<h2>Pictures</h2>
{''.join(_image(p, caption, "gif") for caption, p in (animations or {}).items())}
{''.join(_image(p, caption) for caption, p in images.items())}
<h2>Skin and clip</h2>
<table><tr><th>metric</th><th>value</th></tr>{skin_rows}</table>
</body></html>
"""
    Path(path).write_text(page, encoding="utf-8")


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict):
        return json.dumps(value, sort_keys=True)
    return str(value)
