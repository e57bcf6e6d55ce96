"""A synthesized motion capture of a shot: standing, running, standing (for ``make bench`` and the tests).

A humanoid of adult size (legs of 85 cm) in centimetres, Y up, facing +Z, with the joint names of
the CMU captures (``Hips``, ``LeftUpLeg``, ...) so tidal recognises it without a joint map. Standing
it sways slightly in place; running, its root moves forward at :data:`RUN_SPEED_M_S` with a
stride every :data:`RUN_STRIDE_S` and its legs and arms swing. The change between the two takes
:data:`RAMP_S`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

#: (name, parent, offset [cm]): a standing adult, arms hanging
BODY_CM = (
    ("Hips", None, (0.0, 95.0, 0.0)),
    ("LeftUpLeg", "Hips", (9.0, -5.0, 0.0)), ("LeftLeg", "LeftUpLeg", (0.0, -43.0, 0.0)),
    ("LeftFoot", "LeftLeg", (0.0, -42.0, 0.0)), ("LeftToeBase", "LeftFoot", (0.0, -6.0, 13.0)),
    ("RightUpLeg", "Hips", (-9.0, -5.0, 0.0)), ("RightLeg", "RightUpLeg", (0.0, -43.0, 0.0)),
    ("RightFoot", "RightLeg", (0.0, -42.0, 0.0)), ("RightToeBase", "RightFoot", (0.0, -6.0, 13.0)),
    ("LowerBack", "Hips", (0.0, 10.0, 0.0)), ("Spine", "LowerBack", (0.0, 15.0, 0.0)),
    ("Spine1", "Spine", (0.0, 15.0, 0.0)), ("Neck", "Spine1", (0.0, 12.0, 0.0)), ("Head", "Neck", (0.0, 10.0, 0.0)),
    ("LeftShoulder", "Spine1", (3.0, 8.0, 0.0)), ("LeftArm", "LeftShoulder", (14.0, 0.0, 0.0)),
    ("LeftForeArm", "LeftArm", (0.0, -29.0, 0.0)), ("LeftHand", "LeftForeArm", (0.0, -26.0, 0.0)),
    ("RightShoulder", "Spine1", (-3.0, 8.0, 0.0)), ("RightArm", "RightShoulder", (-14.0, 0.0, 0.0)),
    ("RightForeArm", "RightArm", (0.0, -29.0, 0.0)), ("RightHand", "RightForeArm", (0.0, -26.0, 0.0)),
)
END_SITES_CM = {"LeftToeBase": (0.0, 0.0, 5.0), "RightToeBase": (0.0, 0.0, 5.0), "Head": (0.0, 18.0, 0.0),
                "LeftHand": (0.0, -18.0, 0.0), "RightHand": (0.0, -18.0, 0.0)}
RUN_SPEED_M_S = 3.2     #: a jog: activity level 2 (``characters.schedule.ROOT_SPEED_POINTS``)
RUN_STRIDE_S = 0.7      #: one stride (two steps)
RAMP_S = 1.0            #: from standing to running and back
FPS = 60


def stand_run_stand(segments: Sequence[tuple[str, float]] = (("stand", 20.0), ("run", 30.0), ("stand", 30.0)),
                    fps: int = FPS) -> str:
    """The BVH text of ``segments`` ((``"stand"`` or ``"run"``, seconds), in order) at ``fps``."""
    durations = [float(s) for _, s in segments]
    frames = int(round(sum(durations) * fps))
    t = np.arange(frames) / fps
    running = np.zeros(frames)
    start = 0.0
    for (kind, _), length in zip(segments, durations):
        if kind == "run":
            rise = np.clip((t - start) / RAMP_S, 0.0, 1.0)
            fall = np.clip((start + length - t) / RAMP_S, 0.0, 1.0)
            running = np.maximum(running, np.minimum(rise, fall))
        elif kind != "stand":
            raise ValueError(f"a segment is stand or run, got {kind!r}")
        start += length
    phase = 2 * np.pi * np.cumsum(running) / (fps * RUN_STRIDE_S)
    forward_cm = 100.0 * RUN_SPEED_M_S * np.cumsum(running) / fps
    sway = 0.8 * np.sin(2 * np.pi * t / 4.0) * (1.0 - running)   # standing: a slight sway in place
    root = np.c_[sway, 95.0 - 4.0 * running + 3.0 * running * np.abs(np.sin(phase)), forward_cm]

    angles = {name: np.zeros((frames, 3)) for name, _, _ in BODY_CM}   # Z, X, Y [deg]
    swing = 40.0 * running * np.sin(phase)
    angles["LeftUpLeg"][:, 1], angles["RightUpLeg"][:, 1] = -swing, swing
    angles["LeftLeg"][:, 1] = 70.0 * running * np.clip(np.sin(phase + 1.2), 0, None)
    angles["RightLeg"][:, 1] = 70.0 * running * np.clip(np.sin(phase + 1.2 + np.pi), 0, None)
    angles["LeftArm"][:, 0], angles["RightArm"][:, 0] = 6.0, -6.0
    angles["LeftArm"][:, 1], angles["RightArm"][:, 1] = 0.9 * swing, -0.9 * swing
    angles["LeftForeArm"][:, 1] = angles["RightForeArm"][:, 1] = -15.0 - 60.0 * running
    angles["Spine"][:, 1] = 8.0 * running                                # leaning into the run

    children: dict[str | None, list[tuple[str, tuple]]] = {}
    for name, parent, offset in BODY_CM:
        children.setdefault(parent, []).append((name, offset))
    lines, columns = ["HIERARCHY"], []

    def block(name: str, offset: tuple, depth: int, is_root: bool) -> None:
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if is_root else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {offset[0]:.6f} {offset[1]:.6f} {offset[2]:.6f}")
        if is_root:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
            columns.append(root)
        else:
            lines.append(f"{pad}  CHANNELS 3 Zrotation Xrotation Yrotation")
        columns.append(angles[name])
        for child, child_offset in children.get(name, []):
            block(child, child_offset, depth + 1, False)
        if name in END_SITES_CM:
            tip = END_SITES_CM[name]
            lines.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET {tip[0]:.6f} {tip[1]:.6f} {tip[2]:.6f}",
                          pad + "  }"])
        lines.append(pad + "}")

    block("Hips", BODY_CM[0][2], 0, True)
    data = np.concatenate(columns, axis=1)
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {1 / fps:.6f}"]
    lines += [" ".join(f"{v:.4f}" for v in row) for row in data]
    return "\n".join(lines) + "\n"


def write_stand_run_stand(path: str | Path, segments: Sequence[tuple[str, float]] = (("stand", 20.0), ("run", 30.0),
                                                                                    ("stand", 30.0)),
                          fps: int = FPS) -> Path:
    """:func:`stand_run_stand` written to ``path``."""
    path = Path(path)
    path.write_text(stand_run_stand(segments, fps), encoding="utf-8")
    return path
