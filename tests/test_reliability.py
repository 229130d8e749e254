"""Reliability and security of unattended runs (issue 14).

* No reader evaluates or unpickles anything: every ``np.load`` of the shipped code passes
  ``allow_pickle=False``, nothing imports pickle/marshal/shelve or calls eval/exec (an
  AST scan, like test_packaging's bpy scan).
* A path inside a capture or dataset file (a TUM ``depth.txt`` listing) cannot point
  outside its folder.
* The manifest asks only for the permission the add-on uses (files; no network).
* Each bad input of the issue's list through ``fit``: the line the user sees, the exit
  code, and whether the earlier results in OUT survived. ``python
  tests/test_reliability.py`` prints that table (each case in its own ``python -m
  depth_pose fit``); the test runs the same cases in this process.
"""
from __future__ import annotations

import ast
import json
import shutil
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
NOT_SHIPPED = ("tests", "bench", "scripts", ".venv", "dist", "build", "example", ".git")


def _shipped_sources():
    for p in sorted(ROOT.rglob("*.py")):
        rel = p.relative_to(ROOT)
        if rel.parts[0] not in NOT_SHIPPED and not rel.parts[0].startswith("."):
            yield p                               # hidden folders (.venv-numpy2) never ship


def _call_name(node: ast.Call) -> str:
    f = node.func
    if isinstance(f, ast.Attribute):
        base = f.value.id if isinstance(f.value, ast.Name) else \
            (f.value.attr if isinstance(f.value, ast.Attribute) else "")
        return f"{base}.{f.attr}"
    return f.id if isinstance(f, ast.Name) else ""


def unsafe_calls(path: Path) -> list[str]:
    """Where a file could unpickle or evaluate data: np.load without allow_pickle=False,
    pickle-like imports, eval/exec."""
    bad = []
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    for node in ast.walk(tree):
        where = f"{path.name}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Import):
            names = [a.name.split(".")[0] for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module.split(".")[0]]
        else:
            names = []
        for n in names:
            if n in ("pickle", "cPickle", "dill", "marshal", "shelve", "joblib", "cloudpickle"):
                bad.append(f"{where}: imports {n}")
        if isinstance(node, ast.Call):
            name = _call_name(node)
            if name in ("eval", "exec"):
                bad.append(f"{where}: calls {name}")
            if name.endswith(".load") and name.split(".")[0] in ("np", "numpy"):
                kw = {k.arg: k.value for k in node.keywords}
                v = kw.get("allow_pickle")
                if not (isinstance(v, ast.Constant) and v.value is False):
                    bad.append(f"{where}: {name} without allow_pickle=False")
    return bad


def test_the_scan_finds_what_it_looks_for(tmp_path):
    """The scan itself: a file with each unsafe call is caught (the test can fail)."""
    f = tmp_path / "probe.py"
    f.write_text("import pickle\nimport numpy as np\nnp.load('x')\n"
                 "np.load('y', allow_pickle=True)\nnp.load('z', allow_pickle=False)\n"
                 "eval('1')\n", encoding="utf-8")
    found = unsafe_calls(f)
    assert [m.split(": ", 1)[1] for m in found] == [
        "imports pickle", "np.load without allow_pickle=False",
        "np.load without allow_pickle=False", "calls eval"]


def test_no_reader_unpickles_or_evaluates():
    sources = list(_shipped_sources())
    assert any(p.name == "capture.py" for p in sources) and len(sources) > 40
    bad = [m for p in sources for m in unsafe_calls(p)]
    assert bad == []


@pytest.mark.parametrize("entry", ["../outside.png", "/etc/passwd", "depth/../../x.png",
                                   "link/0.png"])
def test_a_listing_cannot_point_outside_its_folder(tmp_path, entry):
    from PIL import Image

    from depth_pose.core.errors import DepthPoseError
    from depth_pose.core.importers import import_source

    outside = tmp_path / "elsewhere"
    outside.mkdir()
    Image.fromarray(np.full((48, 64), 5000, np.uint16)).save(outside / "0.png")
    Image.fromarray(np.full((48, 64), 5000, np.uint16)).save(tmp_path / "outside.png")
    (tmp_path / "x.png").write_bytes((tmp_path / "outside.png").read_bytes())
    src = tmp_path / "tum"
    (src / "depth").mkdir(parents=True)
    (src / "link").symlink_to(outside, target_is_directory=True)
    Image.fromarray(np.full((48, 64), 5000, np.uint16)).save(src / "depth" / "0.png")
    (src / "depth.txt").write_text(f"# timestamp filename\n1.0 depth/0.png\n2.0 {entry}\n")
    with pytest.raises(DepthPoseError, match="points outside"):
        import_source(src, tmp_path / "cap", sensor="kinect_v1")
    assert not (tmp_path / "cap" / "poses").exists()


def test_manifest_asks_only_for_files():
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text(encoding="utf-8"))
    assert set(manifest.get("permissions", {})) == {"files"}
    # ... and no shipped module can reach the network (the "network" permission)
    for p in _shipped_sources():
        tree = ast.parse(p.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            for m in mods:
                assert m.split(".")[0] not in ("socket", "urllib", "http", "requests",
                                               "ftplib", "smtplib"), f"{p}: imports {m}"


# ---- bad inputs through fit ---------------------------------------------------------------

def _skeleton_files(cap: Path):
    return sorted((cap / "poses").glob("skeleton_*.json"))


def _edit_skeleton(cap: Path, edit) -> None:
    p = _skeleton_files(cap)[1]
    data = json.loads(p.read_text())
    p.write_text(edit(data) if callable(edit) else edit)


def _set(data, value):
    data["joints"]["SpineMid"] = value
    return json.dumps(data)


def _write_png(path: Path, array, mode=None):
    from PIL import Image

    Image.fromarray(array, mode=mode).save(path) if mode else Image.fromarray(array).save(path)


def _depth(cap: Path, k: int = 1):
    from PIL import Image

    return np.asarray(Image.open(cap / "poses" / f"depth_{k:04d}.png")).astype(np.uint16)


def _all_frames(cap: Path, fn):
    for p in sorted((cap / "poses").glob("depth_*.png")):
        from PIL import Image

        a = np.asarray(Image.open(p)).astype(np.uint16)
        Image.fromarray(fn(a)).save(p)


def _mislabel(d):
    """The skeleton's numbers as they are, labelled with the other convention (the
    synthetic tracker writes "kinect")."""
    d["convention"] = {"kinect": "opencv", "opencv": "kinect"}[d.get("convention", "opencv")]
    return json.dumps(d)


def _mislabel_all(cap: Path):
    for p in _skeleton_files(cap):
        p.write_text(_mislabel(json.loads(p.read_text())))


def _behind(d):
    d["joints"] = {k: [v[0], v[1], -v[2]] for k, v in d["joints"].items()}
    return json.dumps(d)


def _edit_json(path: Path, **changes):
    data = json.loads(path.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))


#: rows kept by _cut_bottom: seed 11's subject stands with its hips near row 211 of 424,
#: so its knees, ankles and feet fall below the cut (all three frames)
CUT_ROWS = 250


def _cut_bottom(cap: Path):
    """The same camera with a smaller image: the bottom rows are cut off (an exact
    out-of-view: same fx, fy, cx, cy), the tracker's skeletons left as they are."""
    _edit_json(cap / "intrinsics.json", height=CUT_ROWS)
    _all_frames(cap, lambda a: np.ascontiguousarray(a[:CUT_ROWS]))
    shutil.rmtree(cap / "turntable")           # fitted with --rig: only the poses are cut


#: (name, how the capture is broken: fn(capture) or None, extra fit arguments or a tag)
CASES = [
    ("missing capture", "missing", []),
    ("no turntable and no --rig", lambda c: shutil.rmtree(c / "turntable"), ["norig"]),
    ("corrupt PNG (frame 1)", lambda c: (c / "poses" / "depth_0001.png").write_bytes(
        (c / "poses" / "depth_0001.png").read_bytes()[:300]), []),
    ("8-bit PNG (frame 1)", lambda c: _write_png(c / "poses" / "depth_0001.png",
                                                  (_depth(c) // 256).astype(np.uint8)), []),
    ("RGB PNG (frame 1)", lambda c: _write_png(c / "poses" / "depth_0001.png", np.repeat(
        (_depth(c) // 256).astype(np.uint8)[..., None], 3, axis=2)), []),
    ("other size (frame 1, 320x240)", lambda c: _write_png(
        c / "poses" / "depth_0001.png", _depth(c)[:240, :320].copy()), []),
    ("all zero (frame 1)", lambda c: _write_png(c / "poses" / "depth_0001.png",
                                                 np.zeros_like(_depth(c))), []),
    ("other unit (all frames in 0.1 mm, intrinsics say mm)",
     lambda c: _all_frames(c, lambda a: np.minimum(a.astype(np.uint32) * 10, 65535)
                           .astype(np.uint16)), []),
    ("other unit (frame 1 only, 0.1 mm)", lambda c: _write_png(
        c / "poses" / "depth_0001.png", np.minimum(_depth(c).astype(np.uint32) * 10, 65535)
        .astype(np.uint16)), []),
    ("metres as integers (all frames, a float map saved to 16 bits)",
     lambda c: _all_frames(c, lambda a: np.rint(a / 1000.0).astype(np.uint16)), []),
    ("intrinsics say depth_scale 1 (m), frames hold mm",
     lambda c: _edit_json(c / "intrinsics.json", depth_scale=1.0), []),
    ("subject half out of view (bottom of the image cut)", _cut_bottom, []),
    ("truncated skeleton (frame 1)", lambda c: _edit_skeleton(c, '{"convention": "opencv", "jo'), []),
    ("NaN joint (frame 1)", lambda c: _edit_skeleton(c, lambda d: _set(d, [float("nan")] * 3)
                                                      .replace("NaN", "NaN")), []),
    ("inf joint (frame 1)", lambda c: _edit_skeleton(c, lambda d: json.dumps(d).replace(
        json.dumps(d["joints"]["SpineMid"][0]), "Infinity", 1)), []),
    ("unknown joint names (frame 1)", lambda c: _edit_skeleton(
        c, lambda d: json.dumps({**d, "joints": {f"J{k}": v for k, v in
                                                 enumerate(d["joints"].values())}})), []),
    ("skeleton behind the camera (frame 1)", lambda c: _edit_skeleton(c, _behind), []),
    ("kinect-convention skeleton labelled opencv (frame 1)",
     lambda c: _edit_skeleton(c, _mislabel), []),
    ("every skeleton labelled with the other convention", _mislabel_all, []),
    ("existing OUT without --overwrite", None, ["nooverwrite"]),
    ("kill -9 then --resume", None, ["kill"]),
]


def prepare(case, base: Path, cap: Path, rig: Path, earlier: Path):
    """(argv for fit, OUT): a broken copy of the capture, OUT holding an earlier run's
    results (copied from ``earlier``) and a user file, the fit command to run."""
    name, breaker, tags = case
    import re

    work = base / re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")
    c = work / "cap"
    shutil.copytree(cap, c)
    out = work / "out"
    shutil.copytree(earlier, out)
    (out / "my_notes.txt").write_text("the user's own file")
    argv = ["fit", str(c), "--out", str(out), "--no-scene", "--quiet"]
    if "norig" not in tags:
        argv += ["--rig", str(rig)]
    if breaker == "missing":
        argv[1] = str(work / "no_such_capture")
    elif callable(breaker):
        breaker(c)
    if "nooverwrite" not in tags and "kill" not in tags:
        argv.append("--overwrite")
    return argv, out


def _fingerprint(folder: Path) -> dict:
    import hashlib

    return {p.relative_to(folder).as_posix(): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def outcome(before: dict, out: Path) -> str:
    """What became of OUT's earlier files."""
    after = _fingerprint(out) if out.is_dir() else {}
    if "my_notes.txt" not in after:
        return "LOST: the user's file"
    same = [k for k in before if after.get(k) == before[k]]
    if len(same) == len(before):
        return "kept, unchanged"
    if "results.json" in after:
        return "replaced by the new run (--overwrite); user's file kept"
    return f"LOST: {sorted(set(before) - set(same))[:3]}"


@pytest.fixture(scope="session")
def bad_setup(small_capture, tmp_path_factory):
    """(capture, rig, an earlier results folder) from conftest's small capture (the
    cases break copies of it)."""
    from depth_pose import cli

    base = tmp_path_factory.mktemp("badsrc")
    cap, _, rig = small_capture
    earlier = base / "earlier"
    assert cli.main(["fit", str(cap), "--out", str(earlier), "--rig", str(rig), "--no-scene",
                     "--quiet"]) == 0
    return cap, rig, earlier


#: the exit code each case must give (README "Command line"): 1 the job cannot be done,
#: 2 a pose frame failed and the others were fitted, 0 every frame fitted
EXPECTED = {
    "missing capture": 1, "no turntable and no --rig": 1, "corrupt PNG (frame 1)": 2,
    "8-bit PNG (frame 1)": 2, "RGB PNG (frame 1)": 2, "other size (frame 1, 320x240)": 2,
    "all zero (frame 1)": 2, "truncated skeleton (frame 1)": 0, "NaN joint (frame 1)": 0,
    "inf joint (frame 1)": 0, "unknown joint names (frame 1)": 0,
    "existing OUT without --overwrite": 1,
    "skeleton behind the camera (frame 1)": 0,   # was a crash (NaN in results.json)
    # a unit the intrinsics do not declare: one error for the capture, or the frame's own
    "other unit (all frames in 0.1 mm, intrinsics say mm)": 1,
    "other unit (frame 1 only, 0.1 mm)": 2,
    "metres as integers (all frames, a float map saved to 16 bits)": 1,
    "intrinsics say depth_scale 1 (m), frames hold mm": 1,
    # read in the convention the depth and the floor agree with, with a note (was a 113 mm
    # RMSE fit from a start upside down)
    "kinect-convention skeleton labelled opencv (frame 1)": 0,
    "every skeleton labelled with the other convention": 0,
    "subject half out of view (bottom of the image cut)": 0,
}

#: what the one line of a refused capture, or the failed frame's error, must say
SAYS = {
    "other unit (all frames in 0.1 mm, intrinsics say mm)": ('"depth_scale": 0.0001', "0.1 mm"),
    "other unit (frame 1 only, 0.1 mm)": ("depth_0001.png", "another unit", "0.1 mm"),
    "metres as integers (all frames, a float map saved to 16 bits)": ("whole metres",
                                                                       "nearer than"),
    "intrinsics say depth_scale 1 (m), frames hold mm": ('"depth_scale": 0.001 in '
                                                          "intrinsics.json", "farther than"),
}


@pytest.mark.parametrize("case", [c for c in CASES if c[0] in EXPECTED], ids=lambda c: c[0])
def test_bad_input(case, bad_setup, tmp_path, capsys):
    """Exit code as README says, one line naming the problem, no traceback, and OUT's
    earlier results never lost by a run that could not start."""
    from depth_pose import cli

    cap, rig, earlier = bad_setup
    argv, out = prepare(case, tmp_path, cap, rig, earlier)
    before = _fingerprint(out)
    capsys.readouterr()
    code = cli.main(argv)
    captured = capsys.readouterr()
    assert code == EXPECTED[case[0]], (captured.out, captured.err)
    assert "Traceback" not in captured.err
    fate = outcome(before, out)
    assert not fate.startswith("LOST"), fate
    if code == 1:
        assert fate == "kept, unchanged"
        assert captured.err.count("\n") == 1 and captured.err.startswith("depth_pose: error: ")
        for words in SAYS.get(case[0], ()):
            assert words in captured.err, (words, captured.err)
    if code == 2:
        entries = json.loads((out / "results.json").read_text())["frames"]
        assert [("error" in e) for e in entries] == [False, True, False]
        for words in SAYS.get(case[0], ()):
            assert words in entries[1]["error"], (words, entries[1]["error"])


# ---- the table (python tests/test_reliability.py) -----------------------------------------

def _run(argv, env):
    import subprocess

    p = subprocess.run([sys.executable, "-m", "depth_pose", *argv], env=env,
                       capture_output=True, text=True, timeout=600)
    lines = [l for l in (p.stderr + p.stdout).splitlines() if l.strip()]
    errs = [l for l in lines if "error" in l or "failed" in l or "warning" in l]
    return p.returncode, (errs or lines[-1:] or [""]), lines


#: notes of a fitted frame worth showing in the table (what the user reads in results.json)
_NOTE_WORDS = ("convention", "unseen", "tracker skeleton ignored", "lies mostly outside",
               "tracker skeleton lacks")


def _entry_detail(out: Path, code: int) -> list[str]:
    """What results.json tells the user about the broken frame: a failed frame's error, or
    the note of frame 1 (or of any frame) about its skeleton or unseen joints."""
    try:
        frames = json.loads((out / "results.json").read_text())["frames"]
    except (OSError, ValueError, KeyError):
        return []
    if code == 2:
        return [f"results.json frame {f['frame']}: \"error\": {f['error']}"
                for f in frames if "error" in f][:1]
    if code == 0:
        for w in _NOTE_WORDS:
            for f in sorted(frames, key=lambda f: f["frame"] != 1):
                for n in f.get("notes", []):
                    if w in n:
                        return [f"results.json frame {f['frame']} note: {n}"]
    return []


def print_table() -> None:
    import os
    import signal
    import subprocess
    import tempfile
    import time

    sys.path.insert(0, str(Path(__file__).parent))
    from test_batch import make_rig_folder

    from depth_pose.core import synth

    base = Path(tempfile.mkdtemp(prefix="bad_inputs_"))
    src = base / "src"
    src.mkdir()
    (src / "depth_pose").symlink_to(ROOT, target_is_directory=True)
    env = dict(os.environ, PYTHONPATH=str(src))
    cap, truth = synth.write_synthetic_capture(base / "cap", seed=11, turntable_frames=1,
                                               pose_frames=3)
    rig = make_rig_folder(truth, base / "rig")
    earlier = base / "earlier"
    _run(["fit", str(cap), "--out", str(earlier), "--rig", str(rig), "--no-scene", "--quiet"],
         env)
    print("| bad input | what the user sees | exit | OUT's earlier files |")
    print("|---|---|---|---|")
    for case in CASES:
        argv, out = prepare(case, base / "cases", cap, rig, earlier)
        before = _fingerprint(out)
        if "kill" in case[2]:
            shutil.rmtree(out)
            long = base / "cases" / "long"
            from test_batch import lengthen
            lengthen(cap, 12, long)
            argv = ["fit", str(long), "--out", str(out), "--rig", str(rig), "--no-scene",
                    "--quiet"]
            proc = subprocess.Popen([sys.executable, "-m", "depth_pose", *argv], env=env,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            while proc.poll() is None:
                try:
                    if len(json.loads((out / "results.json").read_text())["frames"]) >= 3:
                        break
                except (OSError, ValueError):
                    pass
                time.sleep(0.05)
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            kept = json.loads((out / "results.json").read_text())["frames"]
            code, shown, lines = _run(argv + ["--resume"], env)
            after = json.loads((out / "results.json").read_text())["frames"]
            same = all(after[f["frame"]]["joints"] == f["joints"] for f in kept)
            shown = [l for l in lines if "resumed" in l or "fitted" in l][-2:]
            fate = (f"{len(kept)} frames fitted before the kill kept as they were: {same}; "
                    f"{len(after)} of 12 after")
        else:
            code, shown, _ = _run(argv, env)
            fate = outcome(before, out)
            shown = shown[:1] + _entry_detail(out, code)
        line = " / ".join(s.replace(str(base), "…").replace("|", "\\|") for s in shown[:2])
        print(f"| {case[0]} | `{line}` | {code} | {fate} |", flush=True)
    shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    print_table()


# ---- inside Blender: a failing operator leaves the scene as it was ------------------------

def _scene_snapshot(bpy):
    """Names of every data-block kind the operators make, the frame range and each
    object's action: what a failed operator must leave alone."""
    data = bpy.data
    snap = {kind: sorted(x.name for x in getattr(data, kind))
            for kind in ("objects", "meshes", "collections", "actions", "armatures",
                         "materials", "node_groups", "pointclouds")
            if hasattr(data, kind)}
    sc = bpy.context.scene
    snap["frames"] = (sc.frame_start, sc.frame_end, sc.frame_current)
    snap["actions_of"] = sorted((o.name, o.animation_data.action.name if o.animation_data
                                 and o.animation_data.action else None) for o in data.objects)
    return snap


def _addon_files():
    skip = {"__pycache__", ".pytest_cache", ".git", ".venv"}
    return sorted(p.relative_to(ROOT).as_posix() for p in ROOT.rglob("*")
                  if p.is_file() and not skip & set(p.relative_to(ROOT).parts))


def test_failing_operators_leave_the_scene_and_the_addon_folder_alone(bpy, scene, addon,
                                                                        bad_setup, tmp_path,
                                                                        capsys):
    """A good import and a rig (with the user's own cube), then each stage failing on a
    broken capture: every operator returns CANCELLED with one error and the scene's
    data, frame range and animation are as before; the add-on folder gets no file."""
    import importlib

    from conftest import RIG_FLOOR  # noqa: F401  (conftest's rig is in camera space)
    from depth_pose.core import world

    blend = importlib.import_module(addon.__name__ + ".blend")
    cap = bad_setup[0]
    files_before = _addon_files()
    s = scene.depth_pose
    s.capture_dir = str(cap)
    s.import_stride = 8
    assert bpy.ops.depth_pose.import_capture() == {'FINISHED'}
    bpy.ops.mesh.primitive_cube_add()
    bpy.context.active_object.name = "users_cube"
    # a rig of the capture's true body (no reconstruction needed)
    from depth_pose.core.rigfolder import read_rig_folder
    rig = read_rig_folder(bad_setup[1]).rig
    blend.rig.build_rig(bpy.context, rig, world.camera_to_world(
        (np.array([0.0, -1.0, 0.0]), 1.0)))
    before = _scene_snapshot(bpy)
    assert "users_cube" in before["objects"]

    broken = tmp_path / "broken"
    shutil.copytree(cap, broken)
    (broken / "intrinsics.json").write_text("{ torn")
    zero = tmp_path / "zero"            # readable but empty pose frames: nothing to fit
    shutil.copytree(cap, zero)
    for p in (zero / "poses").glob("depth_*.png"):
        _write_png(p, np.zeros_like(_depth(zero, 0)))
    for p in (zero / "poses").glob("skeleton_*.json"):
        p.unlink()
    s.output_dir = str(tmp_path / "out")
    for folder, op, why in ((broken, bpy.ops.depth_pose.import_capture, "intrinsics.json"),
                            (broken, bpy.ops.depth_pose.reconstruct_body, "intrinsics.json"),
                            (broken, bpy.ops.depth_pose.fit_poses, "intrinsics.json"),
                            (zero, bpy.ops.depth_pose.fit_poses, "could be fitted")):
        s.capture_dir = str(folder)
        # an operator that reports an ERROR raises RuntimeError through bpy.ops
        with pytest.raises(RuntimeError) as exc:
            op()
        assert why in str(exc.value), (op, str(exc.value))
        assert _scene_snapshot(bpy) == before, op
    assert _addon_files() == files_before


def test_joints_behind_the_camera_are_dropped(tmp_path):
    from depth_pose.core.capture import read_skeleton
    from depth_pose.core.errors import DepthPoseError

    p = tmp_path / "skeleton_0000.json"
    p.write_text(json.dumps({"convention": "opencv", "joints": {
        "SpineBase": [0.0, 0.0, 2.0], "Head": [0.0, -0.7, -2.0], "Neck": [0.0, -0.6, 0.0]}}))
    skel = read_skeleton(p)
    assert skel.dropped == ("Head", "Neck") and set(skel.kinect_joints) == {"SpineBase"}
    p.write_text(json.dumps({"convention": "opencv", "joints": {"Head": [0.0, -0.7, -2.0]}}))
    with pytest.raises(DepthPoseError, match="behind the camera"):
        read_skeleton(p)


# ---- a subject partly out of view, a skeleton in the other convention, another unit ------

def _fit(argv):
    from depth_pose import cli

    return cli.main(argv + ["--no-scene", "--quiet"])


@pytest.fixture(scope="session")
def cut_fit(bad_setup, tmp_path_factory):
    """The small capture with the bottom of every pose frame cut off (CUT_ROWS of 424
    rows kept), fitted with the true rig: (results.json, intrinsics, truth, the report)."""
    from depth_pose.core import synth
    from depth_pose.core.capture import read_intrinsics

    cap, rig, _ = bad_setup
    base = tmp_path_factory.mktemp("cut")
    c = base / "cap"
    shutil.copytree(cap, c)
    _cut_bottom(c)
    from depth_pose.core.pipeline import run_pipeline

    report = run_pipeline(c, base / "out", rig_dir=rig)
    assert report.failed == 0
    return (json.loads((base / "out" / "results.json").read_text()),
            read_intrinsics(c / "intrinsics.json"), synth.read_truth(cap.with_name("cap.truth")),
            report)


def test_a_subject_half_out_of_view_is_fitted_where_seen_and_says_what_is_unseen(cut_fit,
                                                                               bad_setup):
    """Every frame is fitted; its unseen joints are exactly those the truth puts outside
    the image (knees, ankles, feet: 6 per frame); the seen joints stay on the truth
    (measured: at most 16 mm, median 4 mm; the same frames seen whole: 2-7 mm); the note
    names them. The whole view of the same frames has no unseen joint."""
    from depth_pose.core import skeleton as sk

    results, intr, truth, report = cut_fit
    assert any(m.startswith("3 of 3 fitted frames have joints unseen") and "FootRight in 3" in m
               for m in report.messages), report.messages
    assert report.fits.unseen_counts()["AnkleLeft"] == 3
    seen_errors = []
    for f in results["frames"]:
        assert "error" not in f, f["error"]
        t = truth.pose_joints[f["frame"]]
        uv = intr.project(t)
        outside = {n for n, (u, v) in zip(sk.JOINT_NAMES, uv)
                   if not (0 <= u < intr.width and 0 <= v < intr.height)}
        assert len(outside) >= 6                      # the cut takes the legs below the hips
        assert set(f["unseen_joints"]) == outside, (f["frame"], f["unseen_joints"], outside)
        assert any("joints unseen" in n and "FootLeft" in n for n in f["notes"])
        j = np.array([f["joints"][n] for n in sk.JOINT_NAMES])
        seen = [k for k, n in enumerate(sk.JOINT_NAMES) if n not in outside]
        seen_errors += list(np.linalg.norm(j[seen] - t[seen], axis=1) * 1000)
    assert max(seen_errors) < 25 and np.median(seen_errors) < 8, seen_errors
    whole = json.loads((bad_setup[2] / "results.json").read_text())["frames"]
    assert [f["unseen_joints"] for f in whole] == [[], [], []]


def test_a_skeleton_in_the_other_convention_is_read_in_the_right_one(bad_setup, tmp_path):
    """Frame 1's skeleton labelled with the other convention (its numbers unchanged): the
    entry says which convention to declare, and the fit is the straight run's (within
    1 mm: it started from the same joints; read as declared it was 113 mm RMSE)."""
    from depth_pose.core import skeleton as sk

    cap, rig, earlier = bad_setup
    c = tmp_path / "cap"
    shutil.copytree(cap, c)
    p = _skeleton_files(c)[1]
    declared = json.loads(p.read_text())["convention"]
    p.write_text(_mislabel(json.loads(p.read_text())))
    assert _fit(["fit", str(c), "--out", str(tmp_path / "out"), "--rig", str(rig)]) == 0
    got = json.loads((tmp_path / "out" / "results.json").read_text())["frames"][1]
    want = json.loads((earlier / "results.json").read_text())["frames"][1]
    assert any(f'set "convention": "{declared}"' in n and "head is below its feet" in n
               for n in got["notes"]), got["notes"]
    a = np.array([got["joints"][n] for n in sk.JOINT_NAMES])
    b = np.array([want["joints"][n] for n in sk.JOINT_NAMES])
    assert np.abs(a - b).max() < 1e-3 and got["rmse_m"] < 0.01


def test_the_convention_check_leaves_right_skeletons_alone(bad_setup):
    """Each synthetic frame's skeleton (both conventions occur) read as declared is kept;
    read the other way it is flipped back, against the floor and the depth."""
    from depth_pose import core  # noqa: F401
    from depth_pose.core import checks
    from depth_pose.core.capture import open_capture
    from depth_pose.core.pipeline import pose_background

    capture = open_capture(bad_setup[0])
    background = pose_background(capture)
    assert background.floor_plane is not None
    for frame in capture.poses:
        skel = capture.skeleton(frame)
        depth = capture.depth(frame)
        kept, note = checks.skeleton_convention(skel.joints, skel.convention, depth,
                                                capture.intrinsics, background.floor_plane)
        assert note is None and np.array_equal(kept, skel.joints, equal_nan=True)
        wrong = skel.joints * np.array([-1.0, -1.0, 1.0])
        other = "kinect" if skel.convention == "opencv" else "opencv"
        back, note = checks.skeleton_convention(wrong, other, depth, capture.intrinsics,
                                                background.floor_plane)
        assert note and np.allclose(back, skel.joints, equal_nan=True)


def test_depth_unit_on_a_real_frame():
    """The real Kinect v1 frame (tests/data/five_people, millimetres) passes in its own
    unit; stored as 0.1 mm, or read with a 0.1 mm or 1 m depth_scale, it is refused with
    the unit that fits named."""
    from PIL import Image

    from depth_pose.core.checks import depth_unit_problem

    raw = np.asarray(Image.open(ROOT / "tests/data/five_people/depth_mm.png")).astype(np.uint16)
    assert depth_unit_problem(raw, 0.001) is None
    tenth = np.minimum(raw.astype(np.uint32) * 10, 65535).astype(np.uint16)
    assert "0.1 mm (depth_scale 0.0001)" in depth_unit_problem(tenth, 0.001)
    assert "farther than" in depth_unit_problem(tenth, 0.001)
    assert "millimetres (depth_scale 0.001)" in depth_unit_problem(raw, 0.0001)
    assert "millimetres (depth_scale 0.001)" in depth_unit_problem(raw, 1.0)
    # a no-reading marker filling much of the frame is not taken for its depth
    marked = raw.copy()
    marked[: raw.shape[0] // 3] = 65000
    assert depth_unit_problem(marked, 0.001) is None
