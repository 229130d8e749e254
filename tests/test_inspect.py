"""inspect: one picture per frame of what cleaning kept and removed, drawn from the same
cleaning the pipeline does; failed frames drawn and marked, never skipped."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image


@pytest.fixture(scope="session")
def capture_with_empty_frame(three_frames, tmp_path_factory):
    """A copy of conftest's ``three_frames`` capture (16 turntable + 3 pose frames) whose
    pose frame 1 shows the room without the person: where the truth labels frame 1's
    body, the reading of frame 0 or 2 where their body is not (the room behind a subject
    who moves; 0 where every frame has the body), the other pixels as they were.
    Returns (capture, truth folder, body mask of pose 0)."""
    import shutil

    from depth_pose.core import synth
    from depth_pose.core.capture import open_capture, write_depth_png

    cap = tmp_path_factory.mktemp("inspect") / "cap"
    shutil.copytree(three_frames[0], cap)
    truth_dir = three_frames[1]
    truth = synth.read_truth(truth_dir)
    c = open_capture(cap)
    depths = np.stack([c.depth(f) for f in c.poses])
    body = truth.info["labels"]["body"]
    labs = [truth.label("poses", i) == body for i in range(3)]
    room = np.where(~labs[0], depths[0], np.where(~labs[2], depths[2], 0))
    empty = np.where(labs[1], room, depths[1])
    write_depth_png(c.poses[1].depth, empty, c.intrinsics)
    return cap, truth_dir, truth.label("poses", 0) == body


@pytest.fixture(scope="session")
def inspected(capture_with_empty_frame):
    from depth_pose.core.inspect import clean_capture

    cap = capture_with_empty_frame[0]
    return list(clean_capture(cap, ("poses",)))


def test_clean_capture_yields_every_pose_frame_with_its_background(inspected):
    assert [f.index for f in inspected] == [0, 1, 2]
    for f in inspected:
        assert f.sequence == "poses"
        assert f.depth.shape == (f.intrinsics.height, f.intrinsics.width)
        assert f.background.floor is not None        # the synthetic room has a floor
    assert inspected[0].tracker is not None and inspected[0].tracker.shape == (18, 3)


def test_kept_mask_is_the_person(inspected, capture_with_empty_frame):
    """Cleaning's mask of pose 0 against the truth's body label: measured precision
    0.998, IoU 0.96 on this capture (body pixels without a reading and the soles in the
    floor band are the difference); 0.9 leaves room for the generator's noise."""
    f = inspected[0]
    assert not f.failed, f.error
    truth_body = capture_with_empty_frame[2]
    m = f.cleaned.mask
    iou = (m & truth_body).sum() / (m | truth_body).sum()
    assert (m & truth_body).sum() / m.sum() > 0.98
    assert iou > 0.9, iou


def test_picture_draws_the_kept_mask_where_the_person_is(inspected, tmp_path):
    """In the depth panel, the kept pixels are green-tinted, and pixels far from the
    person are not (drawn without the tracker skeleton, which lies over the person)."""
    from dataclasses import replace

    from depth_pose.core import draw
    from depth_pose.core.inspect import frame_picture

    f = replace(inspected[0], tracker=None)
    pic = frame_picture(f)
    h, w = f.depth.shape
    assert pic.shape[0] == h + 40 and pic.shape[1] == w + 2 * h
    panel = pic[40:, :w].astype(int)
    r, g, b = panel[..., 0], panel[..., 1], panel[..., 2]
    green = (g > r + 25) & (g > b + 25)
    m = f.cleaned.mask
    assert green[m].mean() > 0.95, green[m].mean()
    from scipy import ndimage
    far = ~ndimage.binary_dilation(m, iterations=15)
    assert green[far].mean() < 0.01, green[far].mean()
    # the floor is drawn in its colour under the person
    floor = panel[h - 5, w // 2]
    assert floor[2] > floor[0] + 30, floor
    draw.save_png(pic, tmp_path / "p.png")
    assert Image.open(tmp_path / "p.png").size == (w + 2 * h, h + 40)


def test_frame_without_person_is_drawn_and_says_so(inspected, capture_with_empty_frame):
    """Pose frame 1 shows the room alone: it fails with the pipeline's reason, and its
    picture is drawn (not blank), framed in red."""
    from depth_pose.core import draw
    from depth_pose.core.inspect import frame_picture

    f = inspected[1]
    assert f.failed
    assert f.error.startswith("no person in view"), f.error
    pic = frame_picture(f)
    assert (pic[:4] == draw.FAIL).all() and (pic[:, :4] == draw.FAIL).all()
    h, w = f.depth.shape
    assert pic[40:, :w].std() > 20                # the room's depth is drawn
    # the reason is written in the picture: red text boxes over the depth panel
    red = (pic[40:, :w] == draw.FAIL).all(axis=2)
    assert red.sum() > 2000


def test_inspect_agrees_with_the_fit_on_failed_frames(capture_with_empty_frame, tmp_path):
    """The fit marks exactly the frames inspect marks: one source of truth."""
    from depth_pose import cli
    from depth_pose.core.inspect import clean_capture
    from depth_pose.core.results import read_results

    cap = capture_with_empty_frame[0]
    out = tmp_path / "fit"
    assert cli.main(["fit", str(cap), "--out", str(out), "--no-scene", "--quiet"]) == cli.EXIT_FRAMES_FAILED
    res = read_results(out)
    failed_fit = {f.frame for f in res.frames if f.error is not None}
    frames = list(clean_capture(cap, ("poses",), results=res))
    assert failed_fit == {f.index for f in frames if f.failed} == {1}
    err = next(f.error for f in res.frames if f.frame == 1)
    assert err == next(f.error for f in frames if f.index == 1)


def test_inspect_command_writes_pictures_and_sheets(capture_with_empty_frame, tmp_path, capsys):
    from depth_pose import cli

    cap = capture_with_empty_frame[0]
    out = tmp_path / "ins"
    assert cli.main(["inspect", str(cap), "--out", str(out), "--quiet"]) == 0
    said = capsys.readouterr().out
    assert "poses frame 1 failed" in said
    names = sorted(p.name for p in out.iterdir())
    assert "contact_sheet_poses.png" in names and "contact_sheet_turntable.png" in names
    assert sum(n.startswith("turntable_") for n in names) == 16
    assert sum(n.startswith("poses_") for n in names) == 3
    for p in out.iterdir():
        a = np.asarray(Image.open(p).convert("RGB"))
        assert a.std() > 10, p.name


def test_implausible_person_is_marked(inspected):
    """A kept "person" that is a flat slab (a wall piece, 1.6 x 0.9 m, 2 mm noise) is
    marked implausible and framed in orange."""
    from dataclasses import replace

    from depth_pose.core import draw
    from depth_pose.core.inspect import frame_picture

    f = inspected[0]
    rng = np.random.default_rng(0)
    x, y = np.meshgrid(np.linspace(-0.45, 0.45, 60), np.linspace(-0.8, 0.8, 100))
    wall = np.column_stack([x.ravel(), y.ravel(), 3.0 + 0.002 * rng.standard_normal(x.size)])
    fake = replace(f, cleaned=replace(f.cleaned, points=wall))
    assert fake.implausible and "planar" in fake.implausible
    assert inspected[0].implausible is None
    pic = frame_picture(fake)
    assert (pic[:4] == draw.DROPPED).all()
