"""evaluate: OUT/report/ from a results folder; the tables hold results.json's numbers,
the pictures are written at their sizes and are not blank, failed frames are listed
and marked."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from PIL import Image


@pytest.fixture(scope="session")
def fitted(three_frames, tmp_path_factory):
    """(capture, truth, results) of a copy of conftest's ``three_frames`` capture (16
    turntable + 3 pose frames) fitted once, pose frame 1 blanked (all zeros) so it fails
    (about 12 s)."""
    import shutil

    from depth_pose import cli
    from depth_pose.core.capture import open_capture, write_depth_png

    root = tmp_path_factory.mktemp("report")
    cap, truth = root / "cap", three_frames[1]
    shutil.copytree(three_frames[0], cap)
    c = open_capture(cap)
    write_depth_png(c.poses[1].depth, np.zeros((c.intrinsics.height, c.intrinsics.width)),
                    c.intrinsics)
    out = root / "out"
    assert cli.main(["fit", str(cap), "--out", str(out), "--no-scene", "--quiet"]) == cli.EXIT_FRAMES_FAILED   # pose 1 fails
    return cap, truth, out


@pytest.fixture(scope="session")
def report(fitted):
    from depth_pose.core.report import write_report

    cap, truth, out = fitted
    return write_report(out, truth, plots="pillow")


def _csv_rows(path):
    with open(path, newline="") as fh:
        return {r[0]: r[1:] for r in csv.reader(fh) if r}


def test_tables_hold_results_json(report, fitted):
    out = fitted[2]
    frames = json.loads((out / "results.json").read_text())["frames"]
    assert [f["frame"] for f in frames] == [0, 1, 2]
    rows = _csv_rows(report.csv)
    header = rows["row"]
    assert header == ["Pose1", "Pose2", "Pose3", "Mean"]
    assert rows["status"][:3] == ["ok", "failed", "ok"]
    start = next(k for k in rows if k.startswith("Start") and "RMSE" in k)
    for k, f in enumerate(frames):
        if "error" in f:
            assert rows["Fitted: RMSE mm"][k] == "" and rows[start][k] == ""
            continue
        assert float(rows["Fitted: RMSE mm"][k]) == pytest.approx(1000 * f["rmse_m"], abs=6e-4)
        assert float(rows[start][k]) == pytest.approx(1000 * f["rmse_init_m"], abs=6e-4)
        assert int(float(rows["Iterations"][k])) == f["iterations"]
    ok = [f for f in frames if "error" not in f]
    assert float(rows["Fitted: RMSE mm"][3]) == pytest.approx(
        1000 * np.mean([f["rmse_m"] for f in ok]), abs=6e-4)
    md = report.markdown.read_text()
    assert "**1 failed**" in md and "## Failed frames" in md and "Pose2" in md
    assert f"{1000 * ok[0]['rmse_m']:.1f}" in md


def test_truth_columns_match_the_truth(report, fitted):
    """MPJPE and PCK from the truth's joints, recomputed here from results.json."""
    from depth_pose.core.results import read_results
    from depth_pose.core.synth import read_truth

    truth = read_truth(fitted[1])
    res = read_results(fitted[2])
    rows = _csv_rows(report.csv)
    for k, f in enumerate(res.frames):
        if f.error is not None:
            assert rows["Fitted: MPJPE mm"][k] == ""
            continue
        e = np.linalg.norm(f.joints - truth.pose_joints[f.frame], axis=1)
        assert float(rows["Fitted: MPJPE mm"][k]) == pytest.approx(1000 * e.mean(), abs=6e-4)
        assert float(rows["Fitted: PCK@10cm %"][k]) == pytest.approx(100 * np.mean(e < 0.1),
                                                                     abs=6e-4)
        # a fit worth its name: the fitted joints are within a hand's breadth of the truth
        assert 1000 * e.mean() < 80
    assert "ShoulderCenter" in rows          # the per-joint block


def _png(path):
    a = np.asarray(Image.open(path).convert("RGB"))
    return a


def test_pictures_have_their_sizes_and_are_not_blank(report, fitted):
    root = report.root
    expect = {"rmse_per_pose.png": (720, 360), "joint_error.png": (720, 360),
              "energy.png": (720, 360)}
    for name, size in expect.items():
        assert Image.open(root / name).size == size, name
    frames = sorted((root / "frames").glob("pose_*.png"))
    assert [p.name for p in frames] == ["pose_0000.png", "pose_0001.png", "pose_0002.png"]
    cap_w, cap_h = 512, 424                                   # Kinect v2 synthetic capture
    for p in frames:
        assert Image.open(p).size == (int(round(300 * cap_w / cap_h)) + 600, 336), p.name
    pngs = list(root.rglob("*.png"))
    assert len(pngs) >= 8
    for p in pngs:
        a = _png(p)
        # not blank: real variation and many colours (a flat or two-colour image fails)
        assert a.std() > 15, p.name
        assert len(np.unique(a.reshape(-1, 3)[::7], axis=0)) > 20, p.name


def test_failed_frame_is_marked_not_left_out(report):
    from depth_pose.core import draw

    a = _png(report.root / "frames" / "pose_0001.png")
    assert (a[:3] == draw.FAIL).all() and (a[-3:] == draw.FAIL).all()
    good = _png(report.root / "frames" / "pose_0000.png")
    assert not (good[:3] == draw.FAIL).all()
    assert "frames/pose_0001.png" in report.markdown.read_text()
    s = _png(report.root / "summary.png")
    assert (s[:2] == draw.FAIL).all()                          # the summary shows it too


def test_fitted_overlay_draws_the_body_and_the_data(report):
    """The side/camera views of a fitted frame hold the shaded body (grey) and data
    points coloured by their distance (mostly green for a good fit)."""
    a = _png(report.root / "frames" / "pose_0000.png").astype(int)
    right = a[36:, -600:-300]
    r, g, b = right[..., 0], right[..., 1], right[..., 2]
    greenish = (g > 150) & (r < 120)
    grey = (abs(r - g) < 12) & (abs(g - b) < 12) & (r > 60)
    assert greenish.sum() > 1500 and grey.sum() > 300


def test_evaluate_command(fitted, tmp_path, capsys):
    from depth_pose import cli

    cap, truth, out = fitted
    dest = tmp_path / "rep"
    assert cli.main(["evaluate", str(out), "--truth", str(truth), "--report", str(dest),
                     "--quiet", "--plots", "pillow"]) == 0
    said = capsys.readouterr().out
    assert "2 of 3 frames fitted" in said and "Pose2 failed" in said
    assert (dest / "report.md").is_file() and (dest / "report.csv").is_file()
    assert (dest / "summary.png").is_file() and (dest / "contact_sheet.png").is_file()


def test_operators_in_blender(bpy, scene, fitted, tmp_path):
    """Inspect Capture and Evaluate from the panels, inside Blender (Pillow plots where
    matplotlib is absent), on the fitted capture; the failed frame is marked."""
    import shutil

    cap, truth, out = fitted
    mine = tmp_path / "out"
    shutil.copytree(out, mine, ignore=shutil.ignore_patterns("report"))
    s = scene.depth_pose
    s.capture_dir = str(cap)
    s.output_dir = str(mine)
    assert bpy.ops.depth_pose.evaluate() == {'FINISHED'}
    md = (mine / "report" / "report.md").read_text()
    assert "**1 failed**" in md
    assert "summary.png" in bpy.data.images
    assert bpy.ops.depth_pose.inspect_capture() == {'FINISHED'}
    assert (cap / "inspect" / "contact_sheet_poses.png").is_file()
    shutil.rmtree(cap / "inspect")


def test_energies_and_reconstruction_are_used_when_present(fitted, tmp_path):
    """results.json's per-frame "energies_m2" (when the fit writes them) become the
    convergence curves; OUT/reconstruction.json's turn coverage goes into report.md."""
    import shutil

    from depth_pose.core.report import energy_curves, write_report

    out = tmp_path / "out"
    shutil.copytree(fitted[2], out, ignore=shutil.ignore_patterns("report"))
    data = json.loads((out / "results.json").read_text())
    for f in data["frames"]:
        if "rmse_m" in f:
            f["energies_m2"] = [f["rmse_init_m"] ** 2, 2e-4, f["rmse_m"] ** 2]
    (out / "results.json").write_text(json.dumps(data))
    (out / "reconstruction.json").write_text(json.dumps(
        {"turn_deg": 351.5, "frames_registered": 16, "frames_total": 16, "loop_closed": True}))
    rep = write_report(out, fitted[1], plots="pillow", overlays=False)
    xs, ys, full = energy_curves(rep.evaluation)
    assert full and len(ys) == 2 and all(len(y) == 3 for y in ys)
    assert ys[0][-1] == pytest.approx((rep.evaluation.fitted[0].rmse_fit_mm / 1000) ** 2)
    md = rep.markdown.read_text()
    assert "turn covered 351.5 degrees" in md
    assert not any("energies" in n for n in rep.notes)
