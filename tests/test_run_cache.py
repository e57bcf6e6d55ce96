"""``tidal run``'s stage cache: unchanged stages are skipped, a skin option reruns skin and export
only, --force reruns all, and a run killed in the middle of a stage finishes correctly when started
again (its files equal those of a run never interrupted)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

from pipeline.cli import main

SHORT = ["--seconds", "10", "--fps", "30", "--quiet"]
STAGE_FILES = {"simulate": "recording.npz", "skin": "clip.npz", "export": "breath.glb"}


def mtimes(folder):
    return {stage: (folder / name).stat().st_mtime_ns for stage, name in STAGE_FILES.items()}


def test_cache_rules(tmp_path):
    out = tmp_path / "casual"
    assert main(["run", "--out", str(out), *SHORT]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["stages"]) == {"simulate", "skin", "export", "report"}
    first = mtimes(out)

    assert main(["run", "--out", str(out), *SHORT]) == 0          # nothing changed: all skipped
    assert mtimes(out) == first

    assert main(["run", "--out", str(out), *SHORT, "--set", "skin.fat.thickness=6"]) == 0
    after = mtimes(out)
    assert after["simulate"] == first["simulate"]                  # the simulation is kept
    assert after["skin"] != first["skin"] and after["export"] != first["export"]

    assert main(["run", "--out", str(out), *SHORT, "--set", "skin.fat.thickness=6", "--force"]) == 0
    forced = mtimes(out)
    assert all(forced[s] != after[s] for s in STAGE_FILES)


def test_an_altered_output_reruns_its_stage(tmp_path):
    out = tmp_path / "casual"
    assert main(["run", "--out", str(out), *SHORT]) == 0
    (out / "breath.glb").write_bytes(b"damaged")
    before = mtimes(out)
    assert main(["run", "--out", str(out), *SHORT]) == 0
    after = mtimes(out)
    assert after["simulate"] == before["simulate"] and after["skin"] == before["skin"]
    assert (out / "breath.glb").read_bytes()[:4] == b"glTF"


def test_a_killed_run_resumes_and_ends_with_the_same_files(tmp_path):
    reference, killed = tmp_path / "reference", tmp_path / "killed"
    assert main(["run", "--out", str(reference), *SHORT]) == 0
    cmd = [sys.executable, "-m", "pipeline.cli", "run", "--out", str(killed), *SHORT]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 240
    manifest = killed / "manifest.json"
    # wait until the simulation is recorded, then kill the run while it skins
    while time.monotonic() < deadline and proc.poll() is None:
        if manifest.is_file() and "simulate" in manifest.read_text():
            break
        time.sleep(0.05)
    if proc.poll() is None:
        time.sleep(0.5)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    stages = json.loads(manifest.read_text())["stages"] if manifest.is_file() else {}
    assert "export" not in stages, "the run should have been killed before it finished"
    # nothing half-written looks whole: every file present is complete (staging folders are hidden)
    assert main(["run", "--out", str(killed), *SHORT]) == 0
    names = ["recording.npz", "clip.npz", "skin.npz", "breath.usda", "breath_points.usdc", "breath.glb",
             "vat/offsets.exr", "vat/normals.exr", "vat/mesh.glb"]
    for name in names:
        assert (killed / name).read_bytes() == (reference / name).read_bytes(), name


def test_the_default_relative_out_folder(tmp_path, monkeypatch):
    """``tidal run`` with no --out writes out/casual/ below the working folder (what make run does)."""
    monkeypatch.chdir(tmp_path)
    assert main(["run", *SHORT]) == 0
    assert (tmp_path / "out" / "casual" / "report.html").is_file()
    assert main(["run", *SHORT]) == 0   # and finds its own manifest again
