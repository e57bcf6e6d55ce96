"""``tidal inspect FILE``: what a file tidal wrote is, in a few lines (kind, shapes, frames, rate, style).

Knows the recording, secondary, skin and clip .npz files, USD stages, the EXR vertex textures, glTF binaries and
the JSON files (metrics, manifests, vat.json). Anything else is reported as not a tidal file.
"""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from core.errors import InputError


def describe(path: str | Path) -> list[str]:
    """Lines describing ``path``; InputError when it is missing or not a file tidal writes."""
    path = Path(path)
    if not path.is_file():
        raise InputError("FILE", "be an existing file", str(path))
    suffix = path.suffix.lower()
    try:
        if suffix == ".npz":
            return _npz(path)
        if suffix in (".usda", ".usdc", ".usd"):
            return _usd(path)
        if suffix == ".exr":
            return _exr(path)
        if suffix == ".glb":
            return _glb(path)
        if suffix == ".json":
            return _json(path)
    except InputError:
        raise
    except Exception as err:  # a damaged file of a known kind
        raise InputError("FILE", f"be a readable {suffix} file ({type(err).__name__}: {err})", str(path)) from None
    raise InputError("FILE", "be a file tidal writes (.npz, .usda/.usdc, .exr, .glb, .json)", str(path))


def _npz(path: Path) -> list[str]:
    with np.load(path, allow_pickle=False) as data:
        fmt = str(data["format"]) if "format" in data else "?"
        shapes = {k: data[k].shape for k in data.files}
        meta = json.loads(str(data["meta_json"])) if "meta_json" in data else {}
        fps = float(data["fps"]) if "fps" in data else None
    style = meta.get("style", {})
    style_name = style.get("name") if isinstance(style, dict) else style
    lines = [f"{path.name}: {fmt}"]
    if fmt.startswith("tidal.recording"):
        f = shapes["time"][0]
        lines += [f"  simulation recording, style {style_name}, {f} frames at {fps:g} fps "
                  f"({f / fps:.2f} s after a {meta.get('warmup_s', 0):g} s warm-up)",
                  f"  thorax mesh {shapes['thorax_vertices'][1]} vertices, gut mesh {shapes['gut_vertices'][1]} "
                  f"vertices, {shapes['rib_angles_deg'][1]} rib angles, step {meta.get('timestep', 0) * 1e3:.3f} ms"]
    elif fmt.startswith("tidal.clip"):
        f, v = shapes["offsets"][:2]
        lines += [f"  looping breath clip, style {style_name}, {f} frames at {fps:g} fps, {v} vertices, "
                  f"{shapes['faces'][0]} triangles", f"  {shapes['basis'][0]} blend shapes"]
    elif fmt.startswith("tidal.skin"):
        f, v = shapes["frames"][:2]
        lines += [f"  skin over a recording, style {style_name}, {f} frames at {meta.get('fps', 0):g} fps, "
                  f"{v} vertices, {shapes['faces'][0]} triangles"]
    elif fmt.startswith("tidal.secondary"):
        bodies = [k[len("mesh_"):-len("_vertices")] for k in shapes
                  if k.startswith("mesh_") and k.endswith("_vertices")]
        lines += [f"  secondary layer, {shapes['time'][0]} frames, {shapes['arm_positions'][1]} arm bodies, "
                  "soft bodies " + ", ".join(f"{b} ({shapes[f'mesh_{b}_vertices'][1]} vertices)"
                                             for b in sorted(bodies))]
    else:
        raise InputError("FILE", "be a recording, secondary, skin or clip .npz of tidal", f"format {fmt!r}")
    lines += ["  arrays: " + ", ".join(f"{k} {tuple(s)}" for k, s in sorted(shapes.items()))]
    return lines


def _usd(path: Path) -> list[str]:
    from pxr import Usd, UsdGeom, UsdSkel

    stage = Usd.Stage.Open(str(path))
    root = stage.GetDefaultPrim()
    data = root.GetCustomData() if root else {}
    fps = stage.GetTimeCodesPerSecond()
    lines = [f"{path.name}: USD stage, default prim {root.GetPath() if root else '-'}, up axis "
             f"{UsdGeom.GetStageUpAxis(stage)}, {UsdGeom.GetStageMetersPerUnit(stage):g} m per unit"]
    if stage.HasAuthoredTimeCodeRange():
        n = int(round(stage.GetEndTimeCode() - stage.GetStartTimeCode())) + 1
        lines.append(f"  {n} time codes at {fps:g} per second")
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(prim)
            pts = mesh.GetPointsAttr()
            count = len(pts.Get(Usd.TimeCode.EarliestTime()) or [])
            shapes = len(UsdSkel.BindingAPI(prim).GetBlendShapesAttr().Get() or [])
            lines.append(f"  mesh {prim.GetPath()}: {count} points"
                         + (f", {shapes} blend shapes" if shapes else "")
                         + (", time-sampled points" if pts.GetNumTimeSamples() > 1 else ""))
    if data:
        lines.append("  " + ", ".join(f"{k} {data[k]}" for k in sorted(data)))
    return lines


def _exr(path: Path) -> list[str]:
    import OpenEXR

    with OpenEXR.File(str(path)) as exr:
        header = dict(exr.header())  # the binding clears its dict when the file closes
        part = exr.parts[0]
        width, height = part.width(), part.height()
    lines = [f"{path.name}: OpenEXR, {width} x {height} texels, {header.get('compression')}"]
    if "tidal.layout" in header:
        lines.append(f"  tidal vertex-animation texture ({header.get('tidal.content', '')}), space "
                     f"{header.get('tidal.space')}, {header.get('tidal.frameCount')} frames at "
                     f"{header.get('tidal.fps')} fps, layout {header.get('tidal.layout')}")
    return lines


def _glb(path: Path) -> list[str]:
    data = path.read_bytes()
    if data[:4] != b"glTF":
        raise InputError("FILE", "be a binary glTF (magic 'glTF')", str(path))
    length = struct.unpack("<I", data[12:16])[0]
    gltf = json.loads(data[20:20 + length])
    asset = gltf.get("asset", {})
    lines = [f"{path.name}: glTF {asset.get('version')} by {asset.get('generator', '?')}"]
    for mesh in gltf.get("meshes", []):
        prim = mesh["primitives"][0]
        count = gltf["accessors"][prim["attributes"]["POSITION"]]["count"]
        lines.append(f"  mesh {mesh.get('name', '')}: {count} vertices, {len(prim.get('targets', []))} morph targets, "
                     f"attributes {', '.join(sorted(prim['attributes']))}")
    for anim in gltf.get("animations", []):
        times = gltf["accessors"][anim["samplers"][0]["input"]]
        lines.append(f"  animation {anim.get('name', '')}: {times['count']} keys, {times.get('max', ['?'])[0]} s")
    extras = asset.get("extras", {})
    if extras:
        lines.append("  " + ", ".join(f"{k} {extras[k]}" for k in sorted(extras)))
    return lines


def _json(path: Path) -> list[str]:
    data = json.loads(path.read_text())
    if isinstance(data, dict) and "format" in data and str(data["format"]).startswith("tidal.manifest"):
        return [f"{path.name}: tidal run manifest, stages {', '.join(sorted(data.get('stages', {})))}"]
    if isinstance(data, dict) and "tidal_volume_l" in data:
        return [f"{path.name}: simulation metrics, style {data.get('style')}, tidal volume "
                f"{data['tidal_volume_l']:.3f} L, {data.get('breath_rate_bpm', float('nan')):.2f} b/min"]
    if isinstance(data, dict) and "Frame Count" in data:
        return [f"{path.name}: vertex-animation texture metadata, {data['Frame Count']} frames, "
                f"space {data.get('space')}, layout {data.get('layout')}"]
    if isinstance(data, dict) and "files" in data:
        return [f"{path.name}: export manifest, {len(data['files'])} files ({', '.join(data.get('formats', []))})"]
    if isinstance(data, dict) and "basis_shapes" in data:
        return [f"{path.name}: skin metrics, {data['frames']} frames, {data['basis_shapes']} shapes, "
                f"upper chest {data.get('upper_chest_motion_mm', float('nan')):.2f} mm"]
    if isinstance(data, dict) and "scenario" in data:
        return [f"{path.name}: {data['scenario']} scenario, "
                f"gut volume error {100 * data['gut_volume_error_max']:.2f} %"]
    if isinstance(data, dict) and str(data.get("format", "")).startswith("tidal.breath_schedule"):
        styles = ", ".join(f"{st['name']} ({st['rate_bpm']:.0f}/min)" for st in data.get("styles", []))
        return [f"{path.name}: breath schedule, {data.get('frame_count')} frames at {data.get('fps')} fps, "
                f"styles {styles}, phase {data.get('phase_mode')}"]
    if isinstance(data, dict) and "joints_matched" in data:
        torso = sum(data.get("torso_vertices", {}).values())
        return [f"{path.name}: tidal apply summary, character {data['character'].get('name')}, "
                f"{data.get('frames')} frames at {data.get('fps')} fps, breath {data['breath'].get('style')}, "
                f"{torso} torso vertices, scale {data.get('scale', float('nan')):.2f}, "
                f"largest offset {data.get('max_offset_mm', float('nan')):.1f} mm"]
    if isinstance(data, dict) and "shape" in data:
        return [f"{path.name}: geomdl NURBS exchange file ({data['shape'].get('type')})"]
    raise InputError("FILE", "be a JSON file tidal writes", str(path))
