"""``batch ROOT --out OUT``: every capture under ROOT fitted, a failing one reported while
the others go on, a second run skipping finished captures and continuing half-done ones,
Ctrl-C stopping cleanly (exit 1) and the run after it finishing the job.

Captures: one small synthetic capture (seed 11, 3 pose frames) copied under several
names; the rig is the capture's true body (core/synth truth) written as a rig folder, so
no reconstruction is needed and each frame takes well under a second.
"""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import SMALL_POSES, make_rig_folder  # noqa: F401  (test_reliability's table)

from depth_pose import cli
from depth_pose.core import batch

POSES = SMALL_POSES


def lengthen(capture: Path, frames: int, out: Path) -> Path:
    """A copy of capture whose poses/ cycles its frames up to ``frames`` frames."""
    src = sorted((capture / "poses").glob("depth_*.png"))
    (out / "poses").mkdir(parents=True)
    shutil.copy(capture / "intrinsics.json", out / "intrinsics.json")
    for k in range(frames):
        s = src[k % len(src)]
        shutil.copy(s, out / "poses" / f"depth_{k:04d}.png")
        skel = s.with_name(s.name.replace("depth_", "skeleton_").replace(".png", ".json"))
        if skel.is_file():
            shutil.copy(skel, out / "poses" / f"skeleton_{k:04d}.json")
    return out


@pytest.fixture(scope="session")
def small(small_capture):
    """(capture folder, rig folder): conftest's small capture (1 turntable + 3 pose
    frames) and its true rig."""
    return small_capture[0], small_capture[2]


@pytest.fixture(scope="session")
def tree(small, tmp_path_factory):
    """ROOT with a/ (uses --rig), b/c/ (its own rig/), bad/ (a broken intrinsics.json)
    and notes/ (no capture: a text file), and OUT after a first ``batch`` (in this
    process: pytest loads depth_pose from outside sys.path, so workers could not import
    it; --jobs 2 is run through ``python -m`` in the Ctrl-C test)."""
    cap, rig = small
    base = tmp_path_factory.mktemp("batch")
    root = base / "root"
    shutil.copytree(cap, root / "a")
    shutil.copytree(cap, root / "b" / "c")
    shutil.copytree(rig, root / "b" / "c" / "rig")
    shutil.copytree(cap, root / "bad")
    (root / "bad" / "intrinsics.json").write_text("{ not json", encoding="utf-8")
    (root / "notes").mkdir()
    (root / "notes" / "readme.txt").write_text("not a capture", encoding="utf-8")
    out = base / "out"
    code = cli.main(["batch", str(root), "--out", str(out), "--rig", str(rig), "--quiet"])
    return root, out, rig, code


def _csv(out):
    import csv

    with open(out / "batch.csv", encoding="utf-8") as f:
        return {r["capture"]: r for r in csv.DictReader(f)}


def test_find_captures_stops_at_capture_folders(tree):
    root = tree[0]
    found = [p.relative_to(root).as_posix() for p in batch.find_captures(root)]
    assert found == ["a", "b/c", "bad"]          # not b/c/rig, poses/, notes/
    jobs = {j.name: j for j in batch.plan(root, tree[1], tree[2])}
    assert jobs["b/c"].rig == root / "b" / "c" / "rig"      # its own rig wins
    assert jobs["a"].rig == tree[2]


def test_first_run_fits_the_good_captures_and_reports_the_bad_one(tree, capsys):
    root, out, rig, code = tree
    assert code == cli.EXIT_FRAMES_FAILED          # one capture failed
    rows = _csv(out)
    assert list(rows) == ["a", "b/c", "bad"]
    assert set(rows["a"]) == set(batch.CSV_COLUMNS)
    for name in ("a", "b/c"):
        r = rows[name]
        assert (r["status"], r["frames"], r["fitted"], r["failed"]) == ("fitted", "3", "3", "0")
        # the true body as rig on its own capture: RMSE of a few mm (synthetic noise)
        assert 1.0 < float(r["rmse_mm"]) < 20.0, r
        frames = json.loads((out / name / "results.json").read_text())["frames"]
        assert [f["frame"] for f in frames] == list(range(POSES))
    assert rows["bad"]["status"] == "failed" and "intrinsics.json" in rows["bad"]["why"]
    src_b = json.loads((out / "b" / "c" / "rig.json").read_text())["source"]
    src_a = json.loads((out / "a" / "rig.json").read_text())["source"]
    assert Path(src_b) == (root / "b" / "c" / "rig").resolve()
    assert Path(src_a) == rig.resolve()


def test_second_run_skips_finished_and_continues_half_done(tree, capsys):
    root, out, rig, _ = tree
    # make b/c half done: its last frame never happened (results.json and fit_state.json)
    res_path, state_path = out / "b" / "c" / "results.json", out / "b" / "c" / "fit_state.json"
    res = json.loads(res_path.read_text())
    kept = res["frames"][:-1]
    res["frames"] = kept
    res_path.write_text(json.dumps(res))
    state = json.loads(state_path.read_text())
    state["poses"].pop(str(POSES - 1))
    state_path.write_text(json.dumps(state))
    a_before = (out / "a" / "results.json").stat().st_mtime_ns
    capsys.readouterr()
    code = cli.main(["batch", str(root), "--out", str(out), "--rig", str(rig), "--quiet"])
    text = capsys.readouterr().out
    assert code == cli.EXIT_FRAMES_FAILED
    rows = _csv(out)
    assert rows["a"]["status"] == batch.SKIPPED and rows["a"]["fitted"] == "3"
    assert (out / "a" / "results.json").stat().st_mtime_ns == a_before     # not touched
    assert rows["b/c"]["status"] == "fitted" and rows["b/c"]["fitted"] == "3"
    after = json.loads(res_path.read_text())["frames"]
    assert [f["frame"] for f in after] == list(range(POSES))
    for f in kept:                                   # frames fitted before: kept as they were
        assert after[f["frame"]]["joints"] == f["joints"]
    assert "skipped (done before)" in text and "batch.csv" in text


def test_all_fitted_exits_0_and_no_capture_exits_1(small, tmp_path, capsys):
    cap, rig = small
    shutil.copytree(cap, tmp_path / "root" / "only")
    code = cli.main(["batch", str(tmp_path / "root"), "--out", str(tmp_path / "out"),
                     "--rig", str(rig), "--quiet"])
    assert code == cli.EXIT_OK
    (tmp_path / "empty").mkdir()
    capsys.readouterr()
    code = cli.main(["batch", str(tmp_path / "empty"), "--out", str(tmp_path / "o2")])
    assert code == cli.EXIT_STOPPED
    assert "no capture folder found" in capsys.readouterr().err


def test_ctrl_c_stops_cleanly_and_the_next_run_finishes(small, tmp_path):
    """SIGINT to the whole process group (as a terminal's Ctrl-C) during ``--jobs 2``:
    exit 1, batch.csv written with the stopped captures, results.json whole; the same
    command again fits every frame (exit 0)."""
    cap, rig = small
    frames = 12
    root = tmp_path / "root"
    for name in ("p", "q"):
        lengthen(cap, frames, root / name)
    src = tmp_path / "src"
    src.mkdir()
    (src / "depth_pose").symlink_to(Path(__file__).resolve().parents[1], target_is_directory=True)
    env = dict(os.environ, PYTHONPATH=str(src))
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "depth_pose", "batch", str(root), "--out", str(out),
            "--rig", str(rig), "--jobs", "2", "--quiet"]
    proc = subprocess.Popen(argv, env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            n = len(json.loads((out / "p" / "results.json").read_text())["frames"])
        except (OSError, ValueError):
            n = 0
        if n >= 2:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == cli.EXIT_STOPPED, err
    assert "stopped" in err and "Traceback" not in err
    rows = _csv(out)
    assert rows["p"]["status"] == batch.STOPPED
    fitted_before = json.loads((out / "p" / "results.json").read_text())["frames"]
    assert 2 <= len(fitted_before) < frames
    again = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == cli.EXIT_OK, again.stderr
    rows = _csv(out)
    assert all(rows[n]["fitted"] == str(frames) for n in ("p", "q")), rows
    after = json.loads((out / "p" / "results.json").read_text())["frames"]
    for f in fitted_before:
        assert after[f["frame"]]["joints"] == f["joints"]


def test_inside_blender_jobs_run_in_this_process(small, tmp_path, monkeypatch):
    """In Blender (``blender -b -c depth_pose batch ... --jobs 2``) no worker is started:
    the captures run in Blender's process, and the report says so."""
    from depth_pose.core.pipeline import PipelineSettings

    cap, rig = small
    shutil.copytree(cap, tmp_path / "root" / "one")
    monkeypatch.setattr(batch, "in_blender", lambda: True)
    monkeypatch.setattr(batch, "ProcessPoolExecutor", None)      # would fail if used
    rep = batch.run_batch(tmp_path / "root", tmp_path / "out", PipelineSettings(), jobs=2,
                          rig=rig)
    assert rep.jobs == 1 and any("inside Blender" in n for n in rep.notes)
    assert [(r.capture, r.status, r.fitted) for r in rep.rows] == [("one", batch.DONE, POSES)]


def test_blender_command_batch(bpy, addon, small, tmp_path, capsys, monkeypatch):
    """``blender -b -c depth_pose batch ROOT --out OUT --jobs 2``: the bpy wheel has no
    blender binary, so the command the enabled add-on registered (bpy.utils.
    register_cli_command, handle kept in cli._handle) is called as Blender calls it
    (BLENDER_NOTES.md section 3: the args after the command id; SystemExit is the exit
    code: 1 for bad arguments, as every command), with the add-on's own core.batch told
    it runs in the Blender program. Two
    captures and a broken one: exit 2, the broken one reported, the jobs run in this
    process (a note says so); run again, both finished captures are skipped."""
    import importlib

    cli = importlib.import_module(addon.__name__ + ".cli")
    assert cli._handle is not None
    addon_batch = importlib.import_module(addon.__name__ + ".core.batch")
    monkeypatch.setattr(addon_batch, "in_blender", lambda: True)
    cap, rig = small
    root = tmp_path / "root"
    for name in ("one", "two", "broken"):
        shutil.copytree(cap, root / name)
    (root / "broken" / "intrinsics.json").write_text("{ torn", encoding="utf-8")
    out = tmp_path / "out"
    argv = ["batch", str(root), "--out", str(out), "--rig", str(rig), "--jobs", "2"]
    capsys.readouterr()
    assert cli.execute(argv) == cli.EXIT_FRAMES_FAILED
    text = capsys.readouterr()
    assert "inside Blender the captures run one after another" in text.out + text.err
    rows = _csv(out)
    assert [rows[n]["status"] for n in ("one", "two")] == [addon_batch.DONE] * 2
    assert rows["broken"]["status"] != "fitted" and "intrinsics.json" in rows["broken"]["why"]
    assert all(int(rows[n]["fitted"]) == POSES for n in ("one", "two"))
    assert cli.execute(argv) == cli.EXIT_FRAMES_FAILED
    capsys.readouterr()
    rows = _csv(out)
    assert [rows[n]["status"] for n in ("one", "two")] == [addon_batch.SKIPPED] * 2
    with pytest.raises(SystemExit) as exc:          # Blender turns this into the exit code
        cli.execute(["batch", str(root)])           # --out is required
    assert exc.value.code == cli.EXIT_STOPPED
