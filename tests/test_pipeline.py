"""The ``fit`` command end to end on a synthetic capture of a realistic body (conftest
``library_capture``: the held-out library body dev_teen, 16 turntable + 7 pose frames),
through ``depth_pose.cli.main``.

Layout of the results folder as CAPTURE_FORMAT.md says, the completed bodies being the
rig in the fitted poses, no accidental overwrite, bad frames kept with an "error",
and issue 6's quality bars against the true joints (numbers: bench/bench_fit.py).
"""
import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import LIBRARY_POSES

from depth_pose import cli
from depth_pose.core import pipeline
from depth_pose.core import skeleton as sk
from depth_pose.core.errors import Cancelled
from depth_pose.core.results import read_mesh_ply

FRAME_KEYS = {"frame", "depth", "joints", "init_joints", "rmse_init_m", "rmse_m", "iterations",
              "converged", "seconds"}
OPTIONAL_KEYS = {"notes", "energies_m2", "unseen_joints"}   # results.FrameResult: what the user should know
#: Bars on each frame's RMSE (m) of the default fit: measured 18.7-45.1 mm at the start
#: and 6.8-14.3 mm after the fit (held-out dev_teen, 7 poses); a third of margin.
RMSE_INIT_MAX = 0.060
RMSE_MAX = 0.020
CORRUPT, EMPTY = 4, 6               # pose frames broken in the second capture (not 0-2:
                                    # those also give the background planes)


def _fit(argv):
    """cli.main(["fit", *argv]) -> (exit code, the PipelineReport of the run or None)."""
    reports = []
    real = pipeline.run_pipeline

    def recording(*args, **kwargs):
        reports.append(real(*args, **kwargs))
        return reports[-1]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pipeline, "run_pipeline", recording)
        code = cli.main(["fit", *map(str, argv), "--quiet"])
    return code, (reports[0] if reports else None)


def _snapshot(folder):
    return {p.relative_to(folder).as_posix(): (hashlib.sha1(p.read_bytes()).hexdigest(),
                                              p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _mpjpe_mm(a, b):
    return 1000 * np.linalg.norm(np.asarray(a) - np.asarray(b), axis=1).mean()


@pytest.fixture(scope="session")
def fitted(library_capture, tmp_path_factory):
    """(out folder, PipelineReport) of ``fit CAPTURE --out OUT`` (defaults: articulated, cpd)."""
    out = tmp_path_factory.mktemp("fit") / "out"
    code, report = _fit([library_capture[0], "--out", out])
    assert code == 0
    return out, report


@pytest.fixture(scope="session")
def results_json(fitted):
    return json.loads((fitted[0] / "results.json").read_text(encoding="utf-8"))


def test_results_json_has_the_contracts_layout(fitted, results_json):
    data = results_json
    assert set(data) == {"skeleton", "model", "frames"}
    assert data["skeleton"] == "ShoulderCenter-18"
    assert set(data["model"]) == {"vertices", "rest_joints"}
    assert list(data["model"]["rest_joints"]) == list(sk.JOINT_NAMES)
    assert all(len(p) == 3 and all(np.isfinite(p)) for p in data["model"]["rest_joints"].values())
    assert 8000 <= data["model"]["vertices"] <= 12000          # working resolution ~10k
    assert [f["frame"] for f in data["frames"]] == list(range(LIBRARY_POSES))
    for k, f in enumerate(data["frames"]):
        assert FRAME_KEYS <= set(f) <= FRAME_KEYS | OPTIONAL_KEYS, set(f) ^ FRAME_KEYS
        assert f["depth"] == f"poses/depth_{k:04d}.png"
        for key in ("joints", "init_joints"):
            assert list(f[key]) == list(sk.JOINT_NAMES)
            assert all(p is not None and len(p) == 3 for p in f[key].values())
        # measured on held-out dev_teen: start 18.7-45.1 mm, fit 6.8-14.3 mm (mean 10.0)
        assert 0 < f["rmse_m"] <= f["rmse_init_m"] < RMSE_INIT_MAX
        assert f["rmse_m"] < RMSE_MAX
        assert isinstance(f["iterations"], int) and f["iterations"] >= 1
        assert isinstance(f["converged"], bool)
        assert 0 < f["seconds"] < fitted[1].seconds


def test_meshes_readable_and_completed_body_is_the_rig_in_the_fitted_pose(fitted, results_json,
                                                                         library_truth):
    out, report = fitted
    rig = report.rig
    v, f = read_mesh_ply(out / "model.ply")
    assert len(v) == results_json["model"]["vertices"] == len(rig.rest_vertices)
    assert np.abs(v - rig.rest_vertices).max() < 1e-5 and np.array_equal(f, rig.faces)
    rest = np.array(list(results_json["model"]["rest_joints"].values()))
    assert np.abs(rest - rig.rest_joints).max() <= 5e-7
    completed = []
    # the rig is the subject: rest joints on the reconstruction within 18 mm of the true
    # anatomical centres (measured 13.5; issue 10's bar on unseen bodies: 20)
    assert _mpjpe_mm(rig.rest_joints, library_truth.rest_joints) < 18
    for entry, fit in zip(results_json["frames"], report.fits):
        k = entry["frame"]
        cv, cf = read_mesh_ply(out / "completed" / f"frame_{k:04d}.ply")
        assert len(cv) == len(v) and np.array_equal(cf, f)
        assert np.abs(cv - rig.posed_vertices(fit.pose)).max() < 1e-5, k   # float32 PLY
        joints, _ = sk.forward_kinematics(rig.rest_joints, fit.pose)
        written = np.array(list(entry["joints"].values()))
        assert np.abs(written - joints).max() <= 5e-7, k
        # and it lies on the subject in that frame's camera space: mean distance from the
        # true posed mesh's vertices to the completed body
        from scipy.spatial import cKDTree
        d, _ = cKDTree(cv).query(library_truth.pose_mesh(k)[0])
        completed.append(d.mean())
    # measured 7.5-10.3 mm, and 24.3 in walk_step, whose far leg (hidden behind the near
    # one) is placed 10-13 cm off: the completed body is then wrong where no camera looked
    assert np.median(completed) < 0.012 and max(completed) < 0.03, np.round(completed, 4)


def test_quality_bars_of_issue_6(results_json, library_truth, capsys):
    """Against the true joints (held-out dev_teen, articulated solver, cpd). Measured: start
    41.5 mm -> fit 19.9 mm mean, worst frame 24.8 (walk_step), every frame better than its
    start, median rmse ratio 0.32. Issue 10's bar on unseen bodies: 20 mm, and every frame
    better than the tracker; the bars here keep a small margin over the measurement."""
    start, end, ratio = [], [], []
    for f in results_json["frames"]:
        truth = library_truth.pose_joints[f["frame"]]
        start.append(_mpjpe_mm(list(f["init_joints"].values()), truth))
        end.append(_mpjpe_mm(list(f["joints"].values()), truth))
        ratio.append(f["rmse_m"] / f["rmse_init_m"])
    start, end = np.array(start), np.array(end)
    with capsys.disabled():
        print(f"\n  fit vs truth: start {start.mean():.1f} mm -> fit {end.mean():.1f} mm mean, "
              f"max {end.max():.1f}; median rmse ratio {np.median(ratio):.2f}")
    assert end.mean() <= 22, end.round(1)                   # issue 10: 20 mm
    assert end.max() <= 32, end.round(1)
    assert end.mean() <= 0.6 * start.mean()
    assert np.all(end < start), (start.round(1), end.round(1))
    assert np.median(ratio) <= 0.5                          # issue: 0.6


def test_existing_results_are_not_overwritten(fitted, library_capture, capsys):
    out = fitted[0]
    before = _snapshot(out)
    capsys.readouterr()
    code, _ = _fit([library_capture[0], "--out", out])
    err = capsys.readouterr().err
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("depth_pose: error: ") and "--overwrite" in err
    assert _snapshot(out) == before, "refusing must leave the folder as it was"


def test_overwrite_with_a_corrupt_and_an_empty_frame(fitted, library_capture, tmp_path):
    """--overwrite replaces an earlier run; a truncated PNG and an all-zero frame get an
    entry with "error", every other frame is fitted."""
    cap = tmp_path / "cap"
    shutil.copytree(library_capture[0], cap)
    png = cap / "poses" / f"depth_{CORRUPT:04d}.png"
    png.write_bytes(png.read_bytes()[: png.stat().st_size // 2])
    empty = cap / "poses" / f"depth_{EMPTY:04d}.png"
    from PIL import Image
    with Image.open(empty) as img:
        size, mode = img.size, img.mode
    Image.fromarray(np.zeros(size[::-1], np.uint16)).save(empty)
    assert mode.startswith("I")
    out = tmp_path / "out"
    shutil.copytree(fitted[0], out)
    (out / "my_notes.txt").write_text("keep me")
    code, report = _fit([cap, "--out", out, "--overwrite"])
    assert code == cli.EXIT_FRAMES_FAILED                      # went through, 2 frames failed
    data = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert [f["frame"] for f in data["frames"]] == list(range(LIBRARY_POSES))
    for f in data["frames"]:
        k = f["frame"]
        if k in (CORRUPT, EMPTY):
            assert set(f) <= {"frame", "depth", "error", "seconds"}, set(f)
            assert f["error"] and "\n" not in f["error"]
            assert not (out / "completed" / f"frame_{k:04d}.ply").exists()
        else:
            assert "error" not in f and FRAME_KEYS <= set(f), (k, f.get("error"))
            assert (out / "completed" / f"frame_{k:04d}.ply").is_file()
    assert "depth_0004.png" in data["frames"][CORRUPT]["error"]
    assert report.fitted == LIBRARY_POSES - 2 and report.failed == 2
    assert (out / "my_notes.txt").read_text() == "keep me"   # only our own files replaced


def test_bad_command_lines_exit_codes(library_capture, tmp_path, capsys):
    assert cli.main(["fit", str(tmp_path / "missing"), "--out", str(tmp_path / "o"),
                     "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "capture folder not found" in err[0]
    assert not (tmp_path / "o" / "results.json").exists()
    with pytest.raises(SystemExit) as exc:
        cli.main(["fit", str(library_capture[0]), "--out", str(tmp_path / "o"),
                  "--solver", "nonsense"])
    assert exc.value.code == cli.EXIT_STOPPED                  # a bad command line


def test_a_frame_without_the_person_is_an_error_never_a_fitted_wall(fitted, library_capture,
                                                                     library_truth, tmp_path):
    """Pose frame 1 with the subject's pixels blanked (only the room is left: floor,
    wall, box, chair) gets an "error" entry saying no person is in view; the run goes
    on with the other frames and exits with EXIT_FRAMES_FAILED."""
    from PIL import Image

    cap = tmp_path / "cap"
    shutil.copytree(library_capture[0], cap)
    png = cap / "poses" / "depth_0001.png"
    with Image.open(png) as img:
        depth = np.asarray(img).copy()
    body = library_truth.label("poses", 1) == 1
    assert body.sum() > 5000
    depth[body] = 0
    Image.fromarray(depth).save(png)
    code, report = _fit([cap, "--out", tmp_path / "out", "--rig", fitted[0]])
    assert code == cli.EXIT_FRAMES_FAILED
    data = json.loads((tmp_path / "out" / "results.json").read_text(encoding="utf-8"))
    entry = data["frames"][1]
    assert "joints" not in entry and "no person" in entry["error"], entry
    assert report.fitted == LIBRARY_POSES - 1


def test_cancel_stops_between_frames_and_keeps_what_was_done(fitted, library_capture, tmp_path):
    """Cancelling (progress returns True) stops the sequence cleanly; results.json stays
    whole with the frames fitted before the cancel."""
    from depth_pose.core import capture as cap_io
    from depth_pose.core.results import ResultsFolder, read_results

    _, report = fitted
    capture = cap_io.open_capture(library_capture[0])
    results = ResultsFolder(tmp_path / "out")
    calls = []

    def progress(fraction, message):
        calls.append(message)
        return len(calls) > 2              # cancel before the third frame

    with pytest.raises(Cancelled, match="after 2 of"):
        pipeline.fit_sequence(capture, report.rig, pipeline.pose_background(capture),
                              pipeline.PipelineSettings(), results, progress)
    assert [f.frame for f in read_results(tmp_path / "out").frames] == [0, 1]


@pytest.fixture(scope="session")
def refit_with_rig(fitted, library_capture, tmp_path_factory):
    """``fit CAPTURE --rig OUT`` on a copy of the capture without turntable/, reusing the
    first run's results folder as the rig."""
    root = tmp_path_factory.mktemp("rig_reuse")
    capture = root / "poses_only"
    capture.mkdir()
    shutil.copytree(library_capture[0] / "poses", capture / "poses")
    shutil.copy(library_capture[0] / "intrinsics.json", capture)
    out = root / "out"
    code, report = _fit([capture, "--out", out, "--rig", fitted[0]])
    assert code == 0
    return out, report


def test_results_folder_is_a_rig_folder(fitted):
    from depth_pose.core import rigfolder

    out, report = fitted
    folder = rigfolder.read_rig_folder(out)
    assert np.abs(folder.rig.rest_joints - report.rig.rest_joints).max() < 1e-6
    assert abs(folder.rig.weights - report.rig.weights).max() < 1e-6      # float32 on disk
    assert folder.up @ np.array([0.0, -1.0, 0.0]) > 0.95                  # head up in camera


def test_fit_with_a_saved_rig_needs_no_turntable(fitted, refit_with_rig, library_truth):
    """The reused rig fits as well as the rig built in the run itself: measured 10.2 mm
    both ways on this capture (the rig is turned to face the camera, so the starts and
    the prior see it slightly differently: per frame within a few mm)."""
    first, again = fitted[1], refit_with_rig[1]
    assert again.fitted == len(again.frames) == LIBRARY_POSES
    assert len(again.rig.rest_vertices) == len(first.rig.rest_vertices)
    assert any("fitted with the rig in" in m for m in again.messages)
    np.testing.assert_allclose(sk.bone_lengths(again.rig.rest_joints),
                               sk.bone_lengths(first.rig.rest_joints), atol=1e-6)
    before = [_mpjpe_mm(f.joints, library_truth.pose_joints[k]) for k, f in enumerate(first.fits)]
    after = [_mpjpe_mm(f.joints, library_truth.pose_joints[k]) for k, f in enumerate(again.fits)]
    assert np.mean(after) <= np.mean(before) + 2.0, (np.round(before, 1), np.round(after, 1))
    out = refit_with_rig[0]
    assert (out / "rig.json").is_file() and (out / "weights.npz").is_file()


def test_fit_refuses_to_write_into_its_own_rig(fitted, library_capture, capsys):
    before = _snapshot(fitted[0])
    capsys.readouterr()
    code, _ = _fit([library_capture[0], "--out", fitted[0], "--rig", fitted[0], "--overwrite"])
    assert code == 1
    assert "is the rig folder itself" in capsys.readouterr().err
    assert _snapshot(fitted[0]) == before


def test_resume_after_kill_equals_a_run_straight_through(fitted, refit_with_rig, tmp_path):
    """``fit --rig R`` killed with SIGKILL once two frames are written, then ``--resume``:
    every frame's joints equal the run straight through (refit_with_rig) within 1 mm;
    the frames done before the kill are kept as they were."""
    import os
    import signal
    import subprocess
    import sys
    import time

    root = Path(__file__).resolve().parents[1]
    src = tmp_path / "src"
    src.mkdir()
    (src / "depth_pose").symlink_to(root, target_is_directory=True)
    capture = refit_with_rig[0].parent / "poses_only"
    out = tmp_path / "out"
    argv = ["fit", str(capture), "--out", str(out), "--rig", str(fitted[0]), "--no-scene",
            "--quiet"]
    env = dict(os.environ, PYTHONPATH=str(src))
    proc = subprocess.Popen([sys.executable, "-m", "depth_pose", *argv], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                frames = json.loads((out / "results.json").read_text())["frames"]
            except (OSError, ValueError):              # not there yet (never torn)
                frames = []
            if len(frames) >= 2:
                break
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    before = json.loads((out / "results.json").read_text())["frames"]
    assert 2 <= len(before) < LIBRARY_POSES, "the run was not interrupted halfway"
    code, report = _fit(argv[1:] + ["--resume"])
    assert code == 0 and report.fitted == LIBRARY_POSES
    assert any("resumed" in m for m in report.messages)
    after = json.loads((out / "results.json").read_text())["frames"]
    straight = json.loads((refit_with_rig[0] / "results.json").read_text())["frames"]
    assert [f["frame"] for f in after] == list(range(LIBRARY_POSES))
    for a, b in zip(after, straight):
        diff = _mpjpe_mm(list(a["joints"].values()), list(b["joints"].values()))
        assert diff < 1.0, (a["frame"], diff)
    for f in before:                                   # kept, not fitted again
        assert after[f["frame"]]["joints"] == f["joints"]
    assert sorted(p.name for p in (out / "completed").iterdir()) == \
        [f"frame_{k:04d}.ply" for k in range(LIBRARY_POSES)]


def test_resume_refuses_other_settings(fitted, refit_with_rig, capsys):
    capture = refit_with_rig[0].parent / "poses_only"
    capsys.readouterr()
    code, _ = _fit([capture, "--out", refit_with_rig[0], "--rig", fitted[0], "--resume",
                    "--solver", "paper"])
    assert code == 1
    err = capsys.readouterr().err
    assert "other settings" in err and "fit" in err


def test_an_8_bit_frame_is_one_error_entry_not_a_stopped_run(library_capture, tmp_path):
    """Issue 14's case: one pose frame (and one turntable frame) saved as 8-bit PNG. The
    pose frame gets an "error" entry naming its mode, the turntable frame is left out of
    the reconstruction with a note, every other frame is fitted, exit code 2."""
    from PIL import Image

    cap = tmp_path / "cap"
    shutil.copytree(library_capture[0], cap)
    for png in (cap / "poses" / "depth_0002.png", cap / "turntable" / "depth_0003.png"):
        with Image.open(png) as img:
            eight = (np.asarray(img) // 256).astype(np.uint8)
        Image.fromarray(eight, mode="L").save(png)
    code, report = _fit([cap, "--out", tmp_path / "out"])
    assert code == cli.EXIT_FRAMES_FAILED
    data = json.loads((tmp_path / "out" / "results.json").read_text(encoding="utf-8"))
    assert [f["frame"] for f in data["frames"]] == list(range(LIBRARY_POSES))
    assert "16-bit" in data["frames"][2]["error"] and "depth_0002.png" in data["frames"][2]["error"]
    assert report.fitted == LIBRARY_POSES - 1
    recon = json.loads((tmp_path / "out" / "reconstruction.json").read_text(encoding="utf-8"))
    assert "depth_0003.png" in json.dumps(recon)


# ---- the paper solver and --smooth through the pipeline (fit --rig: no reconstruction) ----

#: Pose frames of the short capture the solver and smoothing runs fit (the first three
#: of the library capture: standard, arms_up, reach_forward).
SHORT_POSES = 3
#: The paper solver's worst frame (mean joint error, mm) on them. Measured on held-out
#: dev_teen: start 40.1 / 25.0 / 57.8 -> paper 27.3 / 15.8 / 51.1 (reach_forward: the free
#: transforms stretch a bone by 81 mm), the articulated solver 23.3 / 15.2 / 15.3.
PAPER_MAX_MM = 60.0
#: The paper solver's completed body (free per-bone transforms) against the skeleton's
#: posed body, median over the vertices (m): measured 13-27 mm on these three frames.
PAPER_BODY_OFFSET_M = 0.04


@pytest.fixture(scope="session")
def short_capture(library_capture, tmp_path_factory):
    """The library capture's first SHORT_POSES pose frames, without turntable/."""
    capture = tmp_path_factory.mktemp("short") / "cap"
    (capture / "poses").mkdir(parents=True)
    shutil.copy(library_capture[0] / "intrinsics.json", capture)
    for k in range(SHORT_POSES):
        for name in (f"depth_{k:04d}.png", f"skeleton_{k:04d}.json"):
            if (library_capture[0] / "poses" / name).is_file():
                shutil.copy(library_capture[0] / "poses" / name, capture / "poses" / name)
    return capture


def _frames(out):
    return json.loads((out / "results.json").read_text(encoding="utf-8"))["frames"]


def test_paper_solver_through_the_pipeline(fitted, short_capture, library_truth, tmp_path,
                                           capsys):
    """``--solver paper`` (free per-bone transforms, paper 3.3): every frame fitted and
    better than its start, the completed bodies are the rig under the free transforms
    (not a posed skeleton), and the joints land near the truth."""

    out = tmp_path / "out"
    code, report = _fit([short_capture, "--out", out, "--rig", fitted[0], "--solver", "paper"])
    assert code == 0 and report.fitted == SHORT_POSES
    rig = report.rig
    start, end = [], []
    offsets = []
    for entry, fit in zip(_frames(out), report.fits):
        # the run keeps poses only (core.results.FitTrack); the completed body was skinned
        # by the free transforms when the frame was fitted: it is not the skeleton's
        # posed body, yet lies on it but for the transforms' freedom
        cv, _ = read_mesh_ply(out / "completed" / f"frame_{entry['frame']:04d}.ply")
        offset = np.linalg.norm(cv - rig.posed_vertices(fit.pose), axis=1)
        offsets.append((float(offset.max()), float(np.median(offset))))
        assert offset.max() > 1e-3, entry["frame"]                 # not the skeleton's
        assert np.median(offset) < PAPER_BODY_OFFSET_M, entry["frame"]
        assert 0 < entry["rmse_m"] <= entry["rmse_init_m"]
        truth = library_truth.pose_joints[entry["frame"]]
        start.append(_mpjpe_mm(list(entry["init_joints"].values()), truth))
        end.append(_mpjpe_mm(list(entry["joints"].values()), truth))
    with capsys.disabled():
        print(f"\n  paper solver vs truth: start {np.round(start, 1)} -> {np.round(end, 1)} mm;"
              f" completed body off the skeleton's (max, median m): {np.round(offsets, 4)}")
    assert np.all(np.array(end) < np.array(start)), (np.round(start, 1), np.round(end, 1))
    assert max(end) < PAPER_MAX_MM, np.round(end, 1)


def test_smooth_through_the_pipeline(fitted, short_capture, tmp_path):
    """``--smooth 5`` reaches the fit through the command line: the run's settings record
    it (a resume must use the same), every entry notes the cleaning, and the data guard
    holds. These three frames are three different poses (standard, arms up, reach
    forward), far beyond what a 5 Hz filter at 30 fps lets through: filtering them would
    lose the data, so the guard steps all the way back (measured: "0 of the filter's
    step kept" on each) and the joints are the plain fit's. The filter on a real motion:
    tests/test_temporal.py."""
    plain_out, smooth_out = tmp_path / "plain", tmp_path / "smooth"
    code, _ = _fit([short_capture, "--out", plain_out, "--rig", fitted[0]])
    assert code == 0
    code, smooth = _fit([short_capture, "--out", smooth_out, "--rig", fitted[0], "--smooth",
                         "5"])
    assert code == 0 and smooth.fitted == SHORT_POSES
    state = json.loads((smooth_out / "fit_state.json").read_text(encoding="utf-8"))
    assert state["settings"]["smooth"] == 5.0
    for a, b in zip(_frames(plain_out), _frames(smooth_out)):
        assert FRAME_KEYS <= set(b)
        assert b["notes"][-1] == "motion cleaned (5 Hz), 0 of the filter's step kept " \
                                 "(the data fitted worse)", b["notes"]
        assert b["rmse_m"] <= a["rmse_m"] * (1 + pipeline.SMOOTH_RMSE_SLACK)
        gap = _mpjpe_mm(list(a["joints"].values()), list(b["joints"].values()))
        assert gap < 1e-3, (a["frame"], gap)                  # results.json keeps 1 um
