"""The ``apply`` stage: a user's character breathing tidal's clip while its motion plays.

Inputs: ``clip.npz`` (the breath), ``character`` (and ``rig``, ``weights`` for a MakeHuman OBJ),
optionally ``motion`` (a BVH, retargeted onto the character) and ``joint_map`` (a TOML naming the
joints' roles). Without a motion the character's own animation plays, or, without one, its bind
pose. Outputs: ``character.usda`` / ``.usdc``, ``character.glb`` and ``apply.json``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from tidal.characters.animate import animate
from tidal.characters.breathing import breath_on_character, torso_joints_from_roles
from tidal.characters.model import ALL_ANIMATIONS
from tidal.characters.read import read_character, read_motion
from tidal.characters.retarget import retarget
from tidal.characters.skeletons import joint_roles_summary, recognise_motion, recognise_skeleton
from tidal.exporters.common import check_clip
from tidal.pipeline.files import (
    APPLY_FILE,
    BREATH_SCHEDULE_FILE,
    BREATH_SCORE_FILE,
    CHARACTER_GLTF_FILE,
    CHARACTER_PLOT_FILE,
    CHARACTER_USD_BINARY_FILE,
    CHARACTER_USD_FILE,
    CHARACTER_USDZ_FILE,
    CLIP_FILE,
    PREVIEW_FILE,
    SCHEDULE_PLOT_FILE,
)
from tidal.pipeline.logs import stage_logger
from tidal.pipeline.outputs import OutputDir
from tidal.pipeline.stage_graph import RunConfig
from tidal.pipeline.steps import load_input
from tidal.pipeline.steps.character_pictures import (
    describe_schedule,
    plot_breath,
    plot_schedule,
    plot_shot,
    write_preview,
)
from tidal.skinning.basis import reconstruct
from tidal.skinning.clip import BreathClip

log = stage_logger("apply")
BREATH_SUFFIX = "_breath"   #: a breathing animation replaying the file's animation NAME is NAME_breath


def run(config: RunConfig, inputs: Mapping[str, Path], out: OutputDir, progress: bool) -> None:
    """Read, recognise, retarget, map the breath, write the formats of ``config.apply``."""
    options = config.apply
    joint_map = inputs.get("joint_map")
    character = read_character(inputs["character"], inputs.get("rig"), inputs.get("weights"),
                               animation=options.animation)
    for note in character.notes:   # what a reader had to guess, where the user sees it
        if note.startswith("warning") or note.startswith("units") or note.startswith("animation "):
            log.warning(f"{Path(inputs['character']).name}: {note}")
    target = recognise_skeleton(character.skeleton, joint_map)
    joints = torso_joints_from_roles(character, target)
    clips = [load_input(BreathClip, inputs[f"breath:{name}"], "breath", CLIP_FILE) for name, _ in options.breath]
    levels = [level for _, level in options.breath]
    plays, source_summary, performed = _motions(character, target, inputs, options)
    if options.shot:   # the frames of the shot that play (the simulation ran a margin past them)
        motion = plays[0][2]
        clips = [clips[0].head(int(np.ceil(motion.duration_s * clips[0].fps)) + 2)]
    # the export's checks too: nothing the writers cannot hold reaches them (checked once, kept)
    clips = [check_clip(clip) for clip in clips]
    clip = clips[0]
    breaths = [breath_on_character(character, joints, clip) for clip in clips]   # one mapping for every animation
    # a shot's clip plays once over its motion; a loop's motion plays over whole breaths
    applies = [animate(character, joints, clips, motion=motion, fps=options.fps, levels=levels, name=name,
                       source_animation=index, loop=index is not None and not options.shot, breaths=breaths)
               for name, index, motion in plays]
    primary = next((k for k, (_, index, _) in enumerate(plays) if index == character.animation_index), 0)
    applied = applies[primary]
    animated = applied.animated
    everything = [a.animated for a in applies]
    if "usd" in options.formats:
        from tidal.exporters.character_usd import write_character_usd

        write_character_usd(everything, out.path(CHARACTER_USD_BINARY_FILE if options.usd_binary else
                                                 CHARACTER_USD_FILE), binary=options.usd_binary,
                            flatten=options.usd_flatten, final_folder=out.folder)
    if "usdz" in options.formats:
        from tidal.exporters.character_usd import write_character_usdz

        write_character_usdz(everything, out.path(CHARACTER_USDZ_FILE))
    if "gltf" in options.formats:
        from tidal.exporters.character_gltf import write_character_gltf

        write_character_gltf(everything, out.path(CHARACTER_GLTF_FILE))
    if "vat" in options.formats:
        _vat(applied, breaths, clips, options, out)
    largest = max(float(np.linalg.norm(reconstruct(b.offsets, animated.weights), axis=2).max())
                  for b in animated.breath)
    # the style that plays most of the (primary) animation, not merely the first clip's; the
    # schedule's styles are the clips', in order
    main_style = int(np.argmax(np.asarray(applied.schedule.weights).sum(axis=0)))
    summary = {
        "character": {"file": Path(inputs["character"]).name, "name": character.name,
                      "meshes": [m.name for m in character.meshes], "joints": character.skeleton.joint_count,
                      "height_m": character.height_m, "notes": list(character.notes)},
        "joints_matched": joint_roles_summary(target),
        "motion": source_summary,
        "breath": {"style": applied.schedule.style_names[main_style], "period_s": clips[main_style].period_s,
                   "styles": [{"name": n, "level": lv, "period_s": c.period_s}
                              for (n, lv), c in zip(options.breath, clips)],
                   "shapes": len(animated.shape_names),
                   "schedule": _schedule_summary(applied.schedule)},
        "torso_vertices": {character.meshes[b.mesh].name: int(len(b.vertices)) for b in animated.breath},
        "scale": applied.breath.scale,
        "frames": animated.frame_count, "fps": animated.fps,
        "max_offset_mm": largest * 1e3,
        "animations": [{"name": a.animated.name, "source_animation": a.animated.source_animation,
                        "cycles": a.animated.cycles, "frames": a.animated.frame_count,
                        "schedule": _schedule_summary(a.schedule)} for a in applies],
    }
    shot = _shot(inputs, options, clip, performed, animated.frame_count) if options.shot else None
    if shot is not None:
        summary["breath"] = {"style": "shot", "period_s": clip.period_s, "shapes": len(animated.shape_names),
                             "score": shot["summary"]}
        summary["animations"][0]["schedule"] = shot["summary"]
        summary["checks"] = shot["checks"]
        out.write_json(BREATH_SCORE_FILE, shot["file"])
        for row in shot["checks"]:
            if row["met"] is False:
                log.warning(f"shot check not met: {row['check']}: {row['measured']} (target {row['target']})")
    out.write_json(APPLY_FILE, summary)
    shown = plot_breath(applied, out.path(CHARACTER_PLOT_FILE))
    write_preview(applied, out.path(PREVIEW_FILE), scale=options.preview_scale)
    if shot is not None:
        plot_shot(shot["score"], clip, shot["levels"], shot["demand"], options.fps, shot["events"], shot["cues"],
                  out.path(SCHEDULE_PLOT_FILE), shown=shown / options.fps)
    else:
        plot_schedule(applied.schedule, out.path(SCHEDULE_PLOT_FILE), shown=shown)
    described = (describe_schedule(applied.schedule) if shot is None else
                 f"the shot's own ({shot['summary']['breaths']} breaths, {shot['summary']['rate_bpm']['min']:.1f}-"
                 f"{shot['summary']['rate_bpm']['max']:.1f} /min, {len(animated.shape_names)} shapes)")
    log.info(f"apply: {character.name}, {animated.frame_count} frames at {animated.fps:g} fps, breath "
             f"{described} on {sum(summary['torso_vertices'].values())} torso vertices "
             f"(scale {applied.breath.scale:.2f}, largest offset {largest * 1e3:.1f} mm)")


def _shot(inputs: Mapping[str, Path], options, clip, performed, frame_count: int) -> dict:
    """A shot's score read back, its events and cues, the activity and demand it was made from, its
    checks (``characters.shot_checks``) and what ``apply.json`` and ``breath_score.json`` say of it."""
    import json

    from tidal.characters.schedule import AUTO_STYLES, ventilation_demand
    from tidal.characters.score import motion_activity, read_events, read_speech
    from tidal.characters.shot_checks import shot_checks
    from tidal.pipeline.config import load_style
    from tidal.sim.score import BreathScore

    score = BreathScore.from_mapping(json.loads(Path(inputs["score"]).read_text()), "score")
    metrics = json.loads(Path(inputs["shot_metrics"]).read_text())
    shot_s = frame_count / options.fps
    events = read_events(inputs["events"], shot_s) if "events" in inputs else ()
    cues = read_speech(inputs["speech"], shot_s) if "speech" in inputs else ()
    levels = motion_activity(*performed, options.fps)
    presets = [(name, float(level), load_style(name).rate_bpm) for name, level in AUTO_STYLES]
    checks = shot_checks(score, clip, cues, presets, gut_volume_error_max=metrics.get("gut_volume_error_max"),
                         events=events, activity_level=levels, fps=options.fps)
    kinds = {k: sum(1 for b in score.breaths if b.kind == k) for k in ("breath", "sigh", "gasp", "speech")}
    rates = [b.rate_bpm for b in score.breaths]
    summary = {"breaths": len(score.breaths), "kinds": kinds, "holds": sum(1 for b in score.breaths if b.hold_s > 0),
               "duration_s": score.duration_s, "shot_s": shot_s, "rate_bpm": {"min": min(rates), "max": max(rates)},
               "events": len(events), "cues": len(cues), "bind_s": clip.meta.get("bind_s"),
               "checks_met": sum(1 for r in checks if r["met"] is True),
               "checks_not_met": sum(1 for r in checks if r["met"] is False)}
    file = {**score.to_mapping(), "shot_s": shot_s,
            "events": [{k: v for k, v in vars(e).items() if v is not None} for e in events],
            "cues": [vars(c) for c in cues]}
    return {"score": score, "events": events, "cues": cues, "levels": levels,
            "demand": ventilation_demand(levels, options.fps), "checks": checks, "summary": summary, "file": file}


def _motions(character, target, inputs: Mapping[str, Path], options) -> tuple[list, dict | None, tuple]:
    """What plays: ``[(animation name, index of the file's animation or None, Motion or None)]``
    and the motion's summary for apply.json. A BVH (retargeted) replaces the character's own
    animations; else the chosen one plays, or every one (``--animation all``), each breathing on its
    own; without any, the bind pose."""
    if "motion" in inputs:
        source = read_motion(inputs["motion"], units=options.motion_units)
        for note in source.notes:
            if "unit" in note:
                log.warning(f"{Path(inputs['motion']).name}: {note}")
        source_map = recognise_motion(source, inputs.get("joint_map"))
        motion = retarget(source, source_map, character, target)
        return [("breath", None, motion)], {"file": Path(inputs["motion"]).name, "frames": source.frame_count,
                                            "fps": source.fps, "joints": joint_roles_summary(source_map),
                                            "notes": list(source.notes)}, (source, source_map)
    if character.animation is None:
        return [("breath", None, None)], None, (None, None)
    if options.animation == ALL_ANIMATIONS:
        from tidal.characters.read import read_character_animations

        plays = []
        for info, motion in zip(character.animations, read_character_animations(character)):
            if motion is None:
                log.warning(f"{Path(inputs['character']).name}: animation {info.name!r} drives no joint: "
                            "it gets no breath")
                continue
            plays.append((_breath_name(info), info.index, motion))
    else:
        info = character.animations[character.animation_index]
        plays = [(_breath_name(info), info.index, character.animation)]
    return plays, {"file": "the character's own animation" + ("s" if len(plays) > 1 else ""),
                   "animations": [name for name, _, _ in plays], "frames": character.animation.frame_count,
                   "fps": character.animation.fps}, (character.animation, target)


def _breath_name(info) -> str:
    """The breathing animation replaying the file's animation ``NAME`` is ``NAME_breath``."""
    return f"{info.name or f'animation_{info.index}'}{BREATH_SUFFIX}"


def _vat(applied, breaths, clips, options, out: OutputDir) -> None:
    """``vat/``: each style's breath loop on the mesh with most torso vertices as tangent-space vertex
    textures (added after skinning), with its mesh and lookup UVs (``vat/`` for one style,
    ``vat/<style>/`` for several), and ``vat/breath_schedule.json``: per frame of the animation, each
    style's phase and weight, for an engine to drive the textures from gameplay."""
    import shutil
    import tempfile

    from tidal.characters.breathing import clip_on_mesh
    from tidal.exporters.vat import write_vat

    animated = applied.animated
    largest = max(animated.breath, key=lambda b: len(b.vertices))
    for clip, breath, folder in zip(clips, breaths, options.vat_folders()):
        with tempfile.TemporaryDirectory(dir=out.root) as tmp:
            write_vat(clip_on_mesh(animated.character, breath, clip, largest.mesh), tmp, space="tangent")
            target = out.root / folder
            target.mkdir(parents=True, exist_ok=True)
            for item in (Path(tmp) / "vat").iterdir():
                shutil.move(str(item), target / item.name)
    out.write_json(BREATH_SCHEDULE_FILE, {**applied.schedule.to_json(),
                                          "mesh": animated.character.meshes[largest.mesh].name,
                                          "textures": dict(zip((n for n, _ in options.breath), options.vat_folders()))})


def _schedule_summary(plan) -> dict:
    """Rate and depth over the motion: first, last, lowest and highest (for apply.json)."""
    rate, volume = np.asarray(plan.rate_bpm), np.asarray(plan.tidal_volume_l)
    return {"rate_bpm": {"first": float(rate[0]), "last": float(rate[-1]), "min": float(rate.min()),
                         "max": float(rate.max())},
            "tidal_volume_l": {"first": float(volume[0]), "last": float(volume[-1]), "min": float(volume.min()),
                               "max": float(volume.max())},
            "styles": list(plan.style_names)}
