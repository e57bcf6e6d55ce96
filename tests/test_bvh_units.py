"""tidal.characters.bvh units: read from the posed motion, snapped to a standard unit, or given.

The hard case is a file whose rest pose says nothing about the body: position channels on every
joint, every OFFSET along one axis (a bone-axis convention: X in Maya, Y in Blender), the real
pose only in the channels. Such files are synthesized here from a walking humanoid whose size is
known, in centimetres and in other units.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tidal.bench.shot_motion import BODY_CM, END_SITES_CM
from tidal.characters.bvh import (
    LEG_LENGTH_M,
    SNAP_TOLERANCE,
    STANDARD_UNITS,
    UNITS_FIELD,
    read_bvh,
    read_bvh_with_end_sites,
    rest_positions,
    units_scale,
)
from tidal.characters.model import motion_world_transforms
from tidal.characters.read import read_motion
from tidal.core.errors import InputError

CMU = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mocap" / "cmu"

# A standing adult in centimetres, Y up, facing +Z, left = +X, arms hanging (the shot benchmark's).
# Hip joint to knee 43 cm, knee to ankle 42 cm: a leg of 85 cm, an adult's.
LEG_CM = 85.0
FPS = 60
FRAMES = 150            # 1 s standing, then a walk at 1.2 m/s, a stride every 1.1 s


def walk_channels(frames: int = FRAMES) -> dict[str, np.ndarray]:
    """Per joint (frames, 2) Euler angles [deg]: Z (abduction) then X (swing), standing then walking."""
    t = np.arange(frames) / FPS
    gait = np.clip(t - 1.0, 0.0, 0.3) / 0.3                       # 0 standing, ramping to 1 walking
    phase = 2 * np.pi * t / 1.1
    swing = 25.0 * gait * np.sin(phase)
    out = {name: np.zeros((frames, 2)) for name, _, _ in BODY_CM}
    out["LeftUpLeg"][:, 1], out["RightUpLeg"][:, 1] = -swing, swing
    out["LeftLeg"][:, 1] = 35.0 * gait * np.clip(np.sin(phase + 1.2), 0, None)
    out["RightLeg"][:, 1] = 35.0 * gait * np.clip(np.sin(phase + 1.2 + np.pi), 0, None)
    out["LeftArm"][:, 0], out["RightArm"][:, 0] = 6.0, -6.0       # arms a little away from the body
    out["LeftArm"][:, 1], out["RightArm"][:, 1] = 0.6 * swing, -0.6 * swing
    out["LeftForeArm"][:, 1] = out["RightForeArm"][:, 1] = -15.0
    out["Spine"][:, 0] = 3.0 * gait * np.sin(phase)
    return out


def root_path_cm(frames: int = FRAMES) -> np.ndarray:
    t = np.arange(frames) / FPS
    walked = 120.0 * np.clip(t - 1.0, 0.0, None)
    bob = 2.0 * np.cos(4 * np.pi * t / 1.1) * (t > 1.0)
    return np.c_[np.zeros(frames), 95.0 + bob, walked]


def six_channel_bvh(scale: float = 1.0, rest_axis: int | None = 0, names: dict[str, str] | None = None,
                    frames: int = FRAMES, lying: bool = False) -> str:
    """The walking humanoid as BVH text: 6 channels on every joint, lengths in centimetres times ``scale``.

    ``rest_axis`` 0, 1 or 2: every OFFSET along that axis with its bone's length; None: the real offsets.
    ``names`` renames joints; ``lying``: the whole take turned 90 degrees about X (the root's rotation).
    """
    names = names or {}
    children: dict[str | None, list[tuple[str, tuple]]] = {}
    for name, parent, offset in BODY_CM:
        children.setdefault(parent, []).append((name, offset))
    angles = walk_channels(frames)
    path = root_path_cm(frames) * scale
    lines, columns = ["HIERARCHY"], []

    def block(name: str, offset: tuple, depth: int, root: bool) -> None:
        pad = "  " * depth
        true = np.asarray(offset) * scale
        rest = true if rest_axis is None else np.eye(3)[rest_axis] * np.linalg.norm(true)
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {names.get(name, name)}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {rest[0]:.6f} {rest[1]:.6f} {rest[2]:.6f}")
        lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
        position = path if root else np.broadcast_to(true, (frames, 3))
        rotation = angles[name] + (np.array([0.0, -90.0]) if root and lying else 0.0)
        columns.append(np.c_[position, rotation, np.zeros(frames)])
        for child, child_offset in children.get(name, []):
            block(child, child_offset, depth + 1, False)
        if name in END_SITES_CM:
            tip = np.asarray(END_SITES_CM[name]) * scale
            tip = tip if rest_axis is None else np.eye(3)[rest_axis] * np.linalg.norm(tip)
            lines.extend([f"{pad}  End Site", pad + "  {",
                          f"{pad}    OFFSET {tip[0]:.6f} {tip[1]:.6f} {tip[2]:.6f}", pad + "  }"])
        lines.append(pad + "}")

    block("Hips", BODY_CM[0][2], 0, True)
    data = np.concatenate(columns, axis=1)
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {1 / FPS:.6f}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in data]
    return "\n".join(lines) + "\n"


def write(tmp_path: Path, text: str, name: str = "walk.bvh") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def leg_length_m(motion) -> float:
    """Left hip joint to knee to ankle of the first frame [m], by names."""
    positions = motion_world_transforms(motion)[0, :, :3, 3]
    hip, knee, ankle = (positions[motion.joint_names.index(n)] for n in ("LeftUpLeg", "LeftLeg", "LeftFoot"))
    return float(np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee))


# ---------------------------------------------------------------------------------------------- inferred


@pytest.mark.parametrize("rest_axis", [0, 1, 2], ids=["offsets along X", "along Y", "along Z"])
def test_six_channels_offsets_along_one_axis_in_centimetres_read_as_centimetres(tmp_path, rest_axis):
    motion, end_sites = read_bvh_with_end_sites(write(tmp_path, six_channel_bvh(rest_axis=rest_axis)))
    assert motion.translations is not None          # every joint's posed translation replaces its offset
    assert motion.notes[0].startswith("units inferred: centimetres, snapped from"), motion.notes[0]
    assert "leg length (hip-knee-ankle, both sides) 85 units" in motion.notes[0]
    assert motion.offsets[1] == pytest.approx(0.01 * np.linalg.norm(BODY_CM[1][2]) * np.eye(3)[rest_axis])
    assert leg_length_m(motion) == pytest.approx(LEG_CM / 100, rel=1e-6)
    positions = motion_world_transforms(motion)[..., :3, 3]
    assert positions[0, 0] == pytest.approx([0.0, 0.95, 0.0], abs=1e-6)          # hips 95 cm up
    assert positions[-1, 0, 2] == pytest.approx(1.2 * (FRAMES - 1 - FPS) / FPS, rel=1e-4)   # walked at 1.2 m/s
    # the rest pose (every offset along one axis) is no standing body: the feet are as far from the
    # hips as the head, on the same side, and along X or Z it has no height at all
    rest = rest_positions(motion)
    hips, foot, head = (rest[motion.joint_names.index(n)] for n in ("Hips", "LeftFoot", "Head"))
    axis = np.eye(3)[rest_axis]
    assert (foot - hips) @ axis > 0.8 and (head - hips) @ axis > 0.4
    assert np.ptp(rest_positions(motion, end_sites)[:, 1]) == (0.0 if rest_axis != 1 else pytest.approx(1.355, 1e-3))


def test_the_same_take_in_other_units_reads_as_those_units(tmp_path):
    for key in ("m", "mm", "in", "ft"):
        metres_per_unit = STANDARD_UNITS[key][0]
        text = six_channel_bvh(scale=0.01 / metres_per_unit)
        motion = read_bvh(write(tmp_path, text, f"{key}.bvh"))
        assert motion.notes[0].startswith(f"units inferred: {STANDARD_UNITS[key][1]}, snapped"), motion.notes[0]
        assert leg_length_m(motion) == pytest.approx(LEG_CM / 100, rel=1e-5), key


def test_a_unit_far_from_every_standard_one_is_kept_as_measured(tmp_path):
    # 1 unit = 1.8 cm: 28 % above a centimetre's reading of this body, 29 % below an inch's
    motion = read_bvh(write(tmp_path, six_channel_bvh(scale=1 / 1.8)))
    computed = LEG_LENGTH_M / (LEG_CM / 1.8)
    assert motion.notes[0].startswith(f"units inferred: {computed:.4g} m per unit, no standard unit within 25%")
    assert "nearest: inches" in motion.notes[0] or "nearest: centimetres" in motion.notes[0]
    assert leg_length_m(motion) == pytest.approx(LEG_LENGTH_M, rel=1e-4)     # scaled to an adult's leg


def test_snapping_stops_at_the_tolerance(tmp_path):
    """A body whose measure puts the unit 20 % off a centimetre snaps to it; 30 % off does not."""
    for off, snapped in ((1.2, True), (0.8, True), (1.3, False), (0.7, False)):
        # leg of 85 units read as 0.84 m gives 0.00988 m per unit; scale the file so the computed unit
        # is ``off`` times a centimetre
        scale = (LEG_LENGTH_M / LEG_CM / 0.01) / off
        motion = read_bvh(write(tmp_path, six_channel_bvh(scale=scale), f"{off}.bvh"))
        assert motion.notes[0].startswith("units inferred: centimetres, snapped") is snapped, (off, motion.notes[0])
    assert SNAP_TOLERANCE == 0.25


def test_the_leg_measure_holds_for_a_body_lying_down(tmp_path):
    """Standing height would read a lying body as tiny; leg length does not change with the pose."""
    motion = read_bvh(write(tmp_path, six_channel_bvh(lying=True)))
    positions = motion_world_transforms(motion)[..., :3, 3]
    assert np.ptp(positions[0, :, 1]) < 0.4                      # lying: the joints span under 40 cm in Y
    assert motion.notes[0].startswith("units inferred: centimetres"), motion.notes[0]
    assert any("looks Z-up" in note for note in motion.notes)    # head to toe along Z, said, not rotated


def test_unknown_names_find_the_legs_by_topology_in_the_posed_frame(tmp_path):
    names = {name: f"b{k:02d}" for k, (name, _, _) in enumerate(BODY_CM)}
    motion = read_bvh(write(tmp_path, six_channel_bvh(rest_axis=0, names=names)))
    assert motion.joint_names[1] == "b01"
    assert motion.notes[0].startswith("units inferred: centimetres") and "leg length" in motion.notes[0]


def test_without_legs_the_standing_height_is_used(tmp_path):
    """A three-joint chain 170 units tall, standing still: no legs, so its posed height (centimetres)."""
    text = """HIERARCHY
ROOT Base
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Mid
  {
    OFFSET 0 0 80
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 75 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
0 15 0 0 0 0 0 80 0 0 0 0
0 15 0 0 0 0 0 80 0 0 0 0
"""
    motion = read_bvh(write(tmp_path, text))
    assert motion.notes[0].startswith("units inferred: centimetres"), motion.notes[0]
    assert "standing height (joints and End Sites along Y; no legs recognised) 155 units" in motion.notes[0]


# ---------------------------------------------------------------------------------------------- given


@pytest.mark.parametrize("units, metres", [("cm", 0.01), ("CM", 0.01), (" mm ", 0.001), ("in", 0.0254),
                                           ("ft", 0.3048), ("m", 1.0), ("cmu", 0.0254 / 0.45),
                                           ("0.0254", 0.0254), ("2.5e-2", 0.025), (0.02, 0.02), (1, 1.0)])
def test_units_given_override_the_measure(tmp_path, units, metres):
    path = write(tmp_path, six_channel_bvh())
    assert units_scale(units) == pytest.approx(metres, rel=1e-15)
    motion = read_motion(path, units=units)          # a command line passes the string as typed
    assert motion.notes[0].startswith("units given: ") and repr(units) in motion.notes[0]
    assert "leg length (hip-knee-ankle, both sides) 85 units" in motion.notes[0]
    assert leg_length_m(motion) == pytest.approx(LEG_CM * metres, rel=1e-6)


@pytest.mark.parametrize("units", ["furlong", "", "-0.01", "0", "nan", "inf", "1e400", "0x10", True, -2.0, 0.0,
                                   float("inf"), [0.01]])
def test_bad_units_are_one_line_input_errors_naming_the_field(tmp_path, units):
    path = write(tmp_path, six_channel_bvh(frames=2))
    with pytest.raises(InputError) as caught:
        read_motion(path, units=units)
    err = caught.value
    assert err.field == UNITS_FIELD == "motion_units"
    assert str(err).startswith("motion_units must be m, cm, mm, in, ft, cmu or a positive number of metres")
    assert "\n" not in str(err) and err.renamed("--motion-units").field == "--motion-units"


# ---------------------------------------------------------------------------------------------- real CMU files

needs_cmu = pytest.mark.skipif(not CMU.is_dir(), reason=f"the CMU BVH files are absent (no folder {CMU})")


@needs_cmu
@pytest.mark.parametrize("stem", ["02_01", "131_01", "16_35"])
def test_cmu_files_keep_the_cmu_unit_from_their_posed_legs(stem):
    path = CMU / f"{stem}.bvh"
    if not path.is_file():
        pytest.skip(f"{path.name} is absent from the CMU folder")
    motion = read_bvh(path)
    assert motion.notes[0].startswith("units inferred: CMU ASF units (1/0.45 inch), snapped from"), motion.notes[0]
    assert "leg length (hip-knee-ankle, both sides)" in motion.notes[0]
    computed = float(motion.notes[0].split("snapped from ")[1].split(" m per unit")[0])
    assert abs(computed / STANDARD_UNITS["cmu"][0] - 1) < 0.06          # 0.0567-0.0592: well inside 25 %
    positions = motion_world_transforms(motion)[..., :3, 3]
    height = np.median(np.ptp(positions[..., 1], axis=1))
    assert 1.2 < height < 1.8                                        # a standing adult's joints
