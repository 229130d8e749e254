"""The command line: ``python -m depth_pose <command>`` (and later ``blender -b -c depth_pose``).

One argument parser for every entry point. Each command is a ``_cmd_*`` function
taking the parsed arguments and returning an exit code; a DepthPoseError becomes a
one-line message on stderr and exit code 1, never a traceback.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

PROG = "depth_pose"

#: Exit codes, the same for every command (README "Command line"):
EXIT_OK = 0            # everything done (fit: every pose frame fitted)
EXIT_STOPPED = 1       # the run stopped: a bad command line, or input that makes the job
                       # impossible (no capture, no usable turntable or rig, ...)
EXIT_FRAMES_FAILED = 2  # fit went through but some pose frames failed (their entries in
                        # results.json say why)


class _Parser(argparse.ArgumentParser):
    """argparse with a bad command line exiting EXIT_STOPPED (argparse's own is 2, which
    here means "some frames failed")."""

    def error(self, message):
        self.print_usage(sys.stderr)
        self.exit(EXIT_STOPPED, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog=PROG,
        description="Depth Pose: personalized rigged human from depth captures. The "
                    "capture, results and rig folders, the import sources and the skeleton "
                    "mappings are documented in docs/formats.md.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    check = sub.add_parser("check", help="check a capture folder and summarise it",
                           description="Read every frame and skeleton of a capture folder "
                                       "and report what is there or what is wrong.")
    check.add_argument("capture", type=Path, help="capture folder (intrinsics.json, turntable/, poses/)")
    check.add_argument("--sensor", default=None, metavar="NAME",
                       help="sensor preset to assume where the capture has no intrinsics.json "
                            "(core/sensors.py; docs/formats.md lists them)")
    check.set_defaults(run=_cmd_check)

    _add_import_parser(sub)

    _add_synth_parser(sub)
    _add_fit_parser(sub)
    _add_reconstruct_parser(sub)
    _add_rig_parser(sub)
    _add_inspect_parser(sub)
    _add_evaluate_parser(sub)
    _add_batch_parser(sub)
    return parser


def add_fit_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``fit`` (shared by python -m depth_pose and blender -c depth_pose)."""
    parser.add_argument("capture", type=Path, help="capture folder (docs/formats.md)")
    parser.add_argument("--out", type=Path, required=True, help="results folder to write")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the results of an earlier run in --out")
    parser.add_argument("--resume", action="store_true",
                        help="continue an interrupted run in --out: keep its rig and the frames "
                             "it fitted, fit the rest (same options as the first run)")
    parser.add_argument("--rig", type=Path, default=None, metavar="DIR",
                        help="fit with this rig (a folder from 'rig MESH --out DIR' or an "
                             "earlier fit's results folder) instead of reconstructing one from "
                             "turntable/, which the capture may then lack")
    parser.add_argument("--solver", choices=("articulated", "paper"), default="articulated",
                        help="articulated: joint rotations, fixed bone lengths (default); "
                             "paper: free per-joint Procrustes, as the paper")
    parser.add_argument("--correspondences", choices=("cpd", "nearest"), default="cpd",
                        help="truncated Coherent Point Drift (default) or nearest neighbours")
    parser.add_argument("--max-iterations", type=int, default=None, metavar="N",
                        help="iterations per frame at most")
    parser.add_argument("--weights", choices=("bone_heat", "joint_contour"), default="bone_heat",
                        help="skinning weights of the rig (default bone_heat)")
    parser.add_argument("--smooth", type=float, default=0.0, metavar="HZ",
                        help="clean the motion of a sequence: remove jitter above this "
                             "frequency (Hz, at the capture's fps; 5 recommended; 0 = off, "
                             "default); a cleaned pose never fits the depth more than 3%% worse")
    parser.add_argument("--feet", action="store_true",
                        help="feet on the floor: a foot that stands on the floor found in the "
                             "pose frames (sole within 5 cm, nearly still) is held still on it "
                             "by leg IK, bone lengths kept; contact spans go to results.json")
    parser.add_argument("--no-scene", action="store_true",
                        help="do not write OUT/scene.blend (written where bpy is importable)")
    parser.add_argument("--rest-pose", choices=REST_POSE_CHOICES, default="captured",
                        help="rest pose of the armature in OUT/scene.blend: as captured "
                             "(default), t (arms level) or a (arms 45 degrees down); the "
                             "animation is the same (every joint where it was fitted)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


#: --rest-pose of rig and fit (core/restpose.py).
REST_POSE_CHOICES = ("captured", "t", "a")


def pipeline_settings(args):
    """PipelineSettings from parsed ``fit`` arguments."""
    from dataclasses import replace

    from .core.fit import FitSettings
    from .core.pipeline import PipelineSettings

    fit = FitSettings(solver=args.solver, correspondences=args.correspondences)
    if args.max_iterations is not None:
        if args.max_iterations < 1:
            raise SystemExit(f"{PROG} fit: --max-iterations must be at least 1")
        fit = replace(fit, max_iterations=args.max_iterations)
    return PipelineSettings(fit=fit, weights=args.weights, smooth=args.smooth,
                            feet=bool(getattr(args, "feet", False)))


def _add_fit_parser(sub) -> None:
    fit = sub.add_parser("fit", help="reconstruct, rig and fit every pose frame of a capture",
                         description="Run every stage end to end (reconstruct the body from "
                                     "turntable/, build the rig, fit each poses/ frame) and "
                                     "write the results folder of docs/formats.md.")
    add_fit_arguments(fit)
    fit.set_defaults(run=_cmd_fit)


def _progress_printer(quiet: bool):
    """Progress as lines a log can follow: 'depth_pose: [ 42%] message'."""
    last = [None]

    def report(fraction: float, message: str) -> bool:
        if not quiet and message != last[0]:
            print(f"{PROG}: [{100 * fraction:3.0f}%] {message}", flush=True)
            last[0] = message
        return False
    return report


def _cmd_fit(args) -> int:
    from .core.pipeline import run_pipeline

    if args.resume and args.overwrite:
        raise SystemExit(f"{PROG} fit: --resume keeps what --out holds, --overwrite replaces "
                         "it: give one of them")
    report = run_pipeline(args.capture, args.out, pipeline_settings(args),
                          overwrite=args.overwrite, progress=_progress_printer(args.quiet),
                          rig_dir=args.rig, resume=args.resume)
    for message in report.messages:
        print(f"{PROG}: note: {message}")
    print(f"{PROG}: fitted {report.fitted} of {len(report.frames)} frames, mean RMSE "
          f"{1000 * report.mean_rmse:.1f} mm, {report.seconds:.1f} s; results in {args.out}")
    if report.failed:
        failed = [k for k, fit in zip(report.frames, report.fits) if fit is None]
        shown = ", ".join(str(k) for k in failed[:10]) + (" ..." if len(failed) > 10 else "")
        print(f"{PROG}: {report.failed} pose frame(s) failed ({shown}): their entries in "
              f"{args.out / 'results.json'} say why", file=sys.stderr)
    if not args.no_scene:
        if getattr(args, "rest_pose", "captured") != "captured":
            from .core import restpose
            report = restpose.repose_report(report, args.rest_pose)
        _write_scene_blend(args, report)
    return EXIT_OK if report.failed == 0 else EXIT_FRAMES_FAILED


def _write_scene_blend(args, report) -> None:
    """OUT/scene.blend (rig, skinned body, one key per fitted frame) where bpy imports."""
    from .core.results import SCENE_BLEND

    try:
        import bpy  # noqa: F401  (the Blender module, or inside blender -c)
    except ImportError:
        print(f"{PROG}: {SCENE_BLEND} skipped: bpy is not importable in this Python "
              f"(run 'blender -b -c {PROG} fit ...' or install the bpy module)", flush=True)
        return
    if report.rig is None:
        return
    from . import blend

    from .core import blendfile

    path = blend.scenefile.save_fit_scene(args.out / SCENE_BLEND, report, args.capture, args.out)
    try:  # a 5.0 file opens in 4.5+ only: say so (older Blenders: run the fit there)
        opens = "; " + blendfile.describe(blendfile.read_versions(path))
    except (ImportError, OSError, ValueError):
        opens = ""
    print(f"{PROG}: wrote {path} (armature, skinned body, {report.fitted} keyed frames"
          f"{opens})", flush=True)


def _add_reconstruct_parser(sub) -> None:
    """The ``reconstruct`` sub-command: the complete body from turntable/ alone."""
    rec = sub.add_parser("reconstruct", help="build the complete body mesh from the turntable",
                         description="Clean, register and fuse the 360-degree turntable "
                                     "frames of CAPTURE into one closed body mesh; write "
                                     "OUT/model.ply (camera space of turntable frame 0) and "
                                     "OUT/reconstruction.json (frames used and rejected, "
                                     "watertightness, counts, seconds).")
    rec.add_argument("capture", type=Path, help="capture folder (docs/formats.md)")
    rec.add_argument("--out", type=Path, required=True, help="folder to write model.ply into")
    rec.add_argument("--overwrite", action="store_true", help="replace an existing model.ply")
    rec.add_argument("--max-frames", type=int, default=90, metavar="N",
                     help="use at most N frames, evenly spaced over the turn (0 = all; "
                          "default 90)")
    rec.add_argument("--vertices", type=int, default=10000, metavar="N",
                     help="working resolution of the mesh (0 = no decimation; default 10000)")
    rec.add_argument("--voxel-mm", type=float, default=5.0, metavar="MM",
                     help="TSDF voxel size in millimetres (default 5)")
    rec.add_argument("--sample-fraction", type=float, default=0.05, metavar="F",
                     help="share of points kept by the curvature-adaptive sampling (default 0.05)")
    rec.add_argument("--rest-pose", choices=("auto", "measure", "on", "off"), default="auto",
                     help="a subject who moves while turning: auto (default) measures how far "
                          "each limb drifted over the turn (reconstruction.json drift_mm) and, "
                          "when the head or an arm drifted over 12 mm, fuses the frames in the "
                          "subject's rest pose (a rig fitted to the frames, their points warped "
                          "back by inverse skinning); measure: only measure; on: always; off: "
                          "neither (rigid fusion, no fits)")
    rec.add_argument("--quiet", action="store_true", help="no progress lines")
    rec.set_defaults(run=_cmd_reconstruct)


def _cmd_reconstruct(args) -> int:
    from dataclasses import replace

    from .core.capture import open_capture
    from .core.clean import CleanSettings
    from .core.errors import DepthPoseError
    from .core.reconstruct import ReconstructSettings, reconstruct_body
    from .core.results import MODEL_PLY, write_mesh_ply

    model = args.out / MODEL_PLY
    if model.exists() and not args.overwrite:
        raise DepthPoseError(f"{model}: already exists; pass --overwrite to replace it or "
                             "choose another --out")
    if args.max_frames < 0 or args.vertices < 0 or args.voxel_mm <= 0 \
            or not 0 < args.sample_fraction <= 1:
        raise SystemExit(f"{PROG} reconstruct: --max-frames and --vertices must be >= 0, "
                         "--voxel-mm > 0 and --sample-fraction in (0, 1]")
    settings = ReconstructSettings(
        clean=replace(CleanSettings(), sample_fraction=args.sample_fraction),
        max_frames=args.max_frames or None, target_vertices=args.vertices or None,
        voxel_size=args.voxel_mm / 1000.0)
    settings = replace(settings, canonical=replace(settings.canonical, mode=args.rest_pose))
    capture = open_capture(args.capture, require_poses=False)
    body = reconstruct_body(capture, settings, progress=_progress_printer(args.quiet))
    from .core.pipeline import write_reconstruction_report

    rep = body.report
    write_mesh_ply(model, body.vertices, body.faces)
    write_reconstruction_report(args.out, body, capture)
    for frame, reason in rep.frames_rejected:
        print(f"{PROG}: note: frame {frame} left out: {reason}")
    for message in rep.warnings:
        print(f"{PROG}: warning: {message}")
    print(f"{PROG}: {model}: {rep.vertices} vertices, {rep.faces} faces, "
          f"{'watertight' if rep.watertight else 'NOT watertight'}, {rep.components} "
          f"component(s); {len(rep.frames_used)} of {rep.frames_total} frames registered "
          f"(turn {rep.turn_deg:.0f} deg), {rep.seconds['total']:.1f} s")
    return 0


def _add_rig_parser(sub) -> None:
    """The ``rig`` sub-command: a personal rig from any body mesh (docs/formats.md, "Rig folder")."""
    rig = sub.add_parser("rig", help="build a personal rig from a body mesh",
                         description="Embed the 18-joint skeleton in a body mesh in a standing "
                                     "A- or T-pose (a PLY or OBJ from this project, "
                                     "photogrammetry or a body scanner), weight it, and write "
                                     "the rig folder OUT (rig.json, model.ply, weights.npz, "
                                     "scene.blend where bpy imports) that 'fit CAPTURE --rig "
                                     "OUT' reuses.")
    rig.add_argument("mesh", type=Path, help="body mesh: PLY, OBJ, STL, OFF or glTF")
    rig.add_argument("--out", type=Path, required=True, help="rig folder to write")
    rig.add_argument("--up", default="-y", metavar="AXIS",
                     help="the subject's head direction in the mesh's frame: +x, -x, +y, -y, "
                          "+z or -z (default -y: camera space, as this project writes)")
    rig.add_argument("--front", default="-z", metavar="AXIS",
                     help="the direction the subject faces (default -z: toward the camera)")
    rig.add_argument("--weights", choices=("bone_heat", "joint_contour"), default="bone_heat",
                     help="skinning weights (default bone_heat)")
    rig.add_argument("--max-influences", type=int, default=4, metavar="K",
                     help="bones per vertex at most (default 4)")
    rig.add_argument("--rest-pose", choices=REST_POSE_CHOICES, default="captured",
                     help="rest pose of the rig: as the mesh stands (captured, default), t "
                          "(arms level, legs straight) or a (arms 45 degrees down); the mesh "
                          "is posed into it by its own weights")
    rig.add_argument("--overwrite", action="store_true", help="replace a rig already in OUT")
    rig.add_argument("--no-scene", action="store_true",
                     help="do not write OUT/scene.blend (written where bpy is importable)")
    rig.set_defaults(run=_cmd_rig)


def _cmd_rig(args) -> int:
    from .core import rigfolder, world
    from .core.results import SCENE_BLEND

    if args.max_influences < 1:
        raise SystemExit(f"{PROG} rig: --max-influences must be at least 1")
    t0 = time.perf_counter()
    up, front = rigfolder.parse_axis(args.up), rigfolder.parse_axis(args.front)
    body = rigfolder.load_body_mesh(args.mesh, up)
    rig = rigfolder.rig_from_mesh(body, up, front, args.weights, args.max_influences)
    if args.rest_pose != "captured":
        from .core import restpose
        rig, _ = restpose.repose_rig(rig, args.rest_pose)
    path = rigfolder.write_rig_folder(args.out, rig, rig.up, rig.front, source=args.mesh.resolve(),
                                      overwrite=args.overwrite,
                                      extra={"scale_to_m": body.scale, "weights_kind": args.weights})
    for message in rig.notes:
        print(f"{PROG}: note: {message}")
    print(f"{PROG}: rig of {len(rig.rest_vertices)} vertices, 18 joints, {args.weights} weights "
          f"({time.perf_counter() - t0:.1f} s); wrote {path}")
    if not args.no_scene:
        try:
            import bpy  # noqa: F401
        except ImportError:
            print(f"{PROG}: {SCENE_BLEND} skipped: bpy is not importable in this Python", flush=True)
            return 0
        from . import blend

        scene = blend.scenefile.save_rig_scene(
            args.out / SCENE_BLEND, rig, world.rig_to_world(rig.up, rig.front, rig.rest_vertices),
            source=str(args.mesh.resolve()))
        print(f"{PROG}: wrote {scene} (armature and weight-painted body)", flush=True)
    return 0


def _add_synth_parser(sub) -> None:
    """The ``synth`` sub-command (synthetic captures with ground truth)."""
    from .core.synth.motion import MOTIONS
    from .core.synth.rooms import ROOMS
    from .core.synth.scene import SENSORS

    synth = sub.add_parser("synth", help="write a synthetic capture with ground truth",
                           description="Write a synthetic depth capture folder OUT (Kinect v2, "
                                       "Kinect v1 or Azure Kinect) and its ground truth beside "
                                       "it in OUT.truth/.")
    synth.add_argument("out", type=Path, help="capture folder to create")
    synth.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    synth.add_argument("--turntable-frames", type=int, default=60, metavar="N",
                       help="frames of the 360-degree turn (default 60)")
    synth.add_argument("--pose-frames", type=int, default=10, metavar="N",
                       help="single-view frames in varied poses (default 10)")
    synth.add_argument("--body", type=Path, metavar="PATH.npz",
                       help="a body-library file (faces, vertices, joints, joint_names, "
                            "pose_names) as the subject instead of a generated body")
    synth.add_argument("--height", type=float,
                       help="subject height in m, 1.0-2.2, under 1.5 with a child's trunk "
                            "proportions (default: from the seed)")
    synth.add_argument("--build", type=float, help="0 thin .. 1 heavy (default: from the seed)")
    synth.add_argument("--sex", choices=("male", "female"), help="default: from the seed")
    synth.add_argument("--room", choices=ROOMS, default="default",
                       help="room preset (default: the floor, wall, box and chair room)")
    synth.add_argument("--sensor", choices=tuple(SENSORS), default="kinect_v2",
                       help="depth camera: intrinsics and noise model (default kinect_v2)")
    synth.add_argument("--camera-height", type=float, metavar="M",
                       help="camera height above the floor in m (default: 0.85-1.15 from the seed)")
    synth.add_argument("--camera-tilt", type=float, metavar="DEG",
                       help="camera pitch down in degrees, negative looks up (default: 1-4)")
    synth.add_argument("--camera-roll", type=float, metavar="DEG",
                       help="camera roll in degrees (default: -1.5..1.5)")
    synth.add_argument("--low-camera", action="store_true",
                       help="shorthand for --camera-height 0.4 --camera-tilt -8 (on the floor, "
                            "looking slightly up)")
    synth.add_argument("--no-sway", action="store_true",
                       help="turn the subject rigidly (no arm and head sway)")
    synth.add_argument("--sway-arms", type=float, metavar="DEG",
                       help="peak sway of each shoulder and elbow over the turn, degrees "
                            "(issue 15's real sway: 4); any --sway-* replaces the default "
                            "mild sway (about 1 degree at the arms and head), unset ones are 0")
    synth.add_argument("--sway-head", type=float, metavar="DEG",
                       help="peak sway of the head over the turn, degrees (real: 5)")
    synth.add_argument("--sway-torso", type=float, metavar="DEG",
                       help="peak turn of the chest against the pelvis, degrees (real: 2)")
    synth.add_argument("--sway-shift", type=float, metavar="M",
                       help="peak sideways weight shift of the pelvis, feet planted, m (real: 0.01)")
    synth.add_argument("--real-sway", action="store_true",
                       help="shorthand for --sway-arms 4 --sway-head 5 --sway-torso 2 "
                            "--sway-shift 0.01 (what people do on a turntable)")
    synth.add_argument("--no-noise", action="store_true", help="write noise-free depth")
    synth.add_argument("--motion", choices=MOTIONS, metavar="NAME",
                       help="pose frames as a depth video of this motion at 30 fps, one of "
                            f"{', '.join(MOTIONS)} (a library body moves through the generator's "
                            "weights on its true joints; default: still poses)")
    synth.add_argument("--motion-frames", type=int, default=60, metavar="N",
                       help="frames of the --motion video (default 60, 2 s)")
    synth.add_argument("--overwrite", action="store_true", help="replace OUT and OUT.truth")
    synth.set_defaults(run=_cmd_synth)


def _cmd_synth(args) -> int:
    from .core import synth
    from .core.synth.poses import ISSUE_15_SWAY, Sway

    cam_h, cam_t = args.camera_height, args.camera_tilt
    if args.low_camera:
        cam_h = 0.4 if cam_h is None else cam_h
        cam_t = -8.0 if cam_t is None else cam_t
    kwargs = {} if args.no_noise is False else {"noise": None}
    if args.motion is not None:
        kwargs["motion"] = args.motion
    amounts = {"arms_deg": args.sway_arms, "head_deg": args.sway_head,
               "torso_deg": args.sway_torso, "shift_m": args.sway_shift}
    if args.real_sway:
        amounts = {k: (getattr(ISSUE_15_SWAY, k) if v is None else v) for k, v in amounts.items()}
    if any(v is not None for v in amounts.values()):
        if args.no_sway:
            raise SystemExit(f"{PROG} synth: --no-sway contradicts --sway-* / --real-sway")
        if any(v is not None and v < 0 for v in amounts.values()):
            raise SystemExit(f"{PROG} synth: --sway-* amplitudes must be >= 0")
        kwargs["sway"] = Sway(**{k: float(v or 0.0) for k, v in amounts.items()})
    capture, truth = synth.write_synthetic_capture(
        args.out, seed=args.seed, turntable_frames=args.turntable_frames,
        pose_frames=args.motion_frames if args.motion is not None else args.pose_frames, height=args.height, build=args.build, sex=args.sex,
        overwrite=args.overwrite, body=args.body, room=args.room, sensor=args.sensor,
        camera_height=cam_h, camera_tilt=cam_t, camera_roll=args.camera_roll,
        sway_deg=0.0 if args.no_sway else 1.0, **kwargs)
    print(f"wrote capture {capture} and ground truth {truth}")
    return 0


#: A plausible median depth of a person in view, metres: the widest working range of the
#: presets (Azure WFOV from 0.25 m, RealSense D455 to 6 m) with a factor 2 of slack on
#: each side. A median outside it means the stored unit is not the one depth_scale says.
_PLAUSIBLE_MEDIAN_M = (0.12, 12.0)
#: Stored-value units users meet, to suggest when the median is implausible (m per unit).
_KNOWN_SCALES = (("0.001 (millimetres: Kinect, Azure, RealSense)", 0.001),
                 ("0.0002 (TUM RGB-D: 5000 per metre)", 0.0002),
                 ("0.0001 (0.1 mm)", 0.0001),
                 ("6/65535 = 0.00009155 (UR Fall-style 16-bit: 6000/65535 mm per unit)",
                  6.0 / 65535),
                 ("0.01 (centimetres)", 0.01), ("1 (metres, float PNG?)", 1.0))
#: A single stored value outside the sensor range held by more than this share of a
#: frame's valid pixels is a marker (no-reading or background code, e.g. 65000), not a
#: measurement: real depth spreads over many values (noise, perspective), and even a
#: Kinect v1's quantised levels are each at most a few % of a frame at range.
_SENTINEL_SHARE = 0.01
#: ... and it stands alone: fewer than _SENTINEL_NEIGHBOURS times its count of readings
#: lie within +-_SENTINEL_BAND (relative) of it. Real depth beyond the range still has
#: neighbours: a Kinect v1's disparity levels at 6 m are 1.7 % apart, each holding a few %
#: of the frame (the PCL five_people frame in tests/data: 5915, 6018, 6124 mm, ~10 % each).
_SENTINEL_BAND = 0.1
_SENTINEL_NEIGHBOURS = 0.1


def _depth_stats(raw, intr) -> dict:
    """Median depth (m), share inside the sensor range and sentinel codes of one frame."""
    import numpy as np

    vals = raw[raw > 0]
    if vals.size == 0:
        return {"valid": 0}
    m = vals.astype(np.float64) * intr.depth_scale
    codes, counts = np.unique(vals, return_counts=True)
    top = np.argsort(counts)[::-1][:3]
    def alone(i):
        c = float(codes[i])
        band = (codes >= c * (1 - _SENTINEL_BAND)) & (codes <= c * (1 + _SENTINEL_BAND))
        return counts[band].sum() - counts[i] < _SENTINEL_NEIGHBOURS * counts[i]
    sentinels = [int(codes[i]) for i in top if counts[i] > _SENTINEL_SHARE * vals.size
                 and not intr.depth_min <= codes[i] * intr.depth_scale <= intr.depth_max
                 and alone(i)]
    keep = ~np.isin(vals, sentinels)
    lo, hi = _PLAUSIBLE_MEDIAN_M
    if sentinels and not (keep.any() and lo <= np.median(m[keep]) <= hi):
        sentinels, keep = [], np.ones_like(keep)  # the rest is no real depth either: a unit problem
    inside = (m >= intr.depth_min) & (m <= intr.depth_max)
    return {"valid": int(vals.size), "median": float(np.median(m[keep])) if keep.any() else 0.0,
            "inside": float(inside.mean()), "sentinels": sentinels,
            "sentinel_share": float((~keep).mean())}


def _add_inspect_parser(sub) -> None:
    """The ``inspect`` sub-command: a picture of what cleaning did to every frame."""
    ins = sub.add_parser("inspect", help="draw what cleaning kept and removed in every frame",
                         description="Clean every frame of CAPTURE exactly as fit does and "
                                     "draw it: the depth image with the person kept (green), "
                                     "the floor and walls removed (labelled), what else was "
                                     "dropped (orange), the tracker skeleton, and a front and "
                                     "a top view of the 3D points; one contact sheet per "
                                     "sequence. Failed frames are framed in red with the reason.")
    ins.add_argument("capture", type=Path, help="capture folder (CAPTURE_FORMAT.md)")
    ins.add_argument("--out", type=Path, default=None, metavar="DIR",
                     help="folder for the pictures (default CAPTURE/inspect)")
    ins.add_argument("--sequence", choices=("turntable", "poses", "both"), default="both",
                     help="which frames to draw (default both)")
    ins.add_argument("--results", type=Path, default=None, metavar="OUT",
                     help="a fit of this capture: pose frames without a tracker are cleaned "
                          "with the previous fitted joints as hint, as the fit did")
    ins.add_argument("--quiet", action="store_true", help="no progress lines")
    ins.set_defaults(run=_cmd_inspect)


def _cmd_inspect(args) -> int:
    from .core.inspect import inspect_capture

    seqs = ("turntable", "poses") if args.sequence == "both" else (args.sequence,)
    rep = inspect_capture(args.capture, args.out, seqs, results_dir=args.results,
                          progress=_progress_printer(args.quiet))
    for seq, index, why in rep.failed:
        print(f"{PROG}: {seq} frame {index} failed: {why}")
    for seq, index, why in rep.implausible:
        print(f"{PROG}: {seq} frame {index} used, but {why}")
    where = rep.sheets[0].parent if rep.sheets else args.out
    print(f"{PROG}: drew {len(rep.pictures)} frames ({len(rep.failed)} failed), "
          f"{rep.seconds_per_frame:.2f} s per frame; contact sheets: "
          + ", ".join(p.name for p in rep.sheets) + f" in {where}")
    return 0


def _add_evaluate_parser(sub) -> None:
    """The ``evaluate`` sub-command: OUT/report/ from a results folder."""
    ev = sub.add_parser("evaluate", help="write a report (tables, plots, overlays) of a fit",
                        description="Write OUT/report/: report.md and report.csv (RMSE per "
                                    "pose, start against fitted; with --truth MPJPE, PCK and "
                                    "per-joint errors; iterations, seconds, model checks), "
                                    "plots, an overlay per frame, a contact sheet and "
                                    "summary.png. Failed frames are listed and marked.")
    ev.add_argument("out", type=Path, help="results folder of 'fit CAPTURE --out OUT'")
    ev.add_argument("--truth", type=Path, default=None, metavar="TRUTH",
                    help="ground truth of a synthetic capture (the OUT.truth folder of "
                         "'synth OUT'); found by itself beside the capture")
    ev.add_argument("--capture", type=Path, default=None, metavar="CAPTURE",
                    help="the capture the results were fitted on (default: rig.json's source)")
    ev.add_argument("--report", type=Path, default=None, metavar="DIR",
                    help="folder to write (default OUT/report)")
    ev.add_argument("--plots", choices=("auto", "matplotlib", "pillow"), default="auto",
                    help="plot with matplotlib when installed (auto, default) or Pillow")
    ev.add_argument("--no-overlays", action="store_true",
                    help="skip the per-frame overlays and the contact sheet")
    ev.add_argument("--quiet", action="store_true", help="no progress lines")
    ev.set_defaults(run=_cmd_evaluate)


def _cmd_evaluate(args) -> int:
    from .core.report import write_report

    rep = write_report(args.out, args.truth, args.capture, args.report, plots=args.plots,
                       overlays=not args.no_overlays, progress=_progress_printer(args.quiet))
    ev = rep.evaluation
    for note in rep.notes:
        print(f"{PROG}: note: {note}")
    for row in ev.failed:
        print(f"{PROG}: {row.label} failed: {row.error}")
    fit, start = ev.mean("rmse_fit_mm"), ev.mean("rmse_start_mm")
    line = f"{PROG}: {len(ev.fitted)} of {len(ev.rows)} frames fitted"
    if fit is not None:
        line += f", RMSE {start:.1f} -> {fit:.1f} mm"
    if ev.mean("mpjpe_fit_mm") is not None:
        line += f", MPJPE {ev.mean('mpjpe_start_mm'):.1f} -> {ev.mean('mpjpe_fit_mm'):.1f} mm"
    print(line + f"; report in {rep.markdown} (plots: {rep.plot_engine})")
    return 0


def _add_batch_parser(sub) -> None:
    """The ``batch`` sub-command: fit every capture folder under a root (core/batch.py)."""
    bat = sub.add_parser("batch", help="fit every capture folder under ROOT, resumably",
                         description="Fit every capture folder under ROOT (a folder with "
                                     "intrinsics.json or poses/) into OUT/<its path under "
                                     "ROOT>/. A capture uses its own rig in CAPTURE/rig/ "
                                     "(rig.json), else --rig, else reconstructs one from "
                                     "turntable/. A capture that fails is reported and the "
                                     "others go on; run again to skip finished captures and "
                                     "continue half-done ones. Ends with a summary table, "
                                     "also written as OUT/batch.csv. No scene.blend is "
                                     "written ('fit CAPTURE --out OUT/... --resume' adds it).")
    bat.add_argument("root", type=Path, help="folder holding capture folders (at any depth)")
    bat.add_argument("--out", type=Path, required=True, help="folder for the results folders")
    bat.add_argument("--jobs", type=int, default=1, metavar="N",
                     help="captures fitted at once, each in its own process (default 1; "
                          "inside Blender always 1, in Blender's own process)")
    bat.add_argument("--rig", type=Path, default=None, metavar="DIR",
                     help="rig for every capture that has no CAPTURE/rig/ of its own")
    bat.add_argument("--overwrite", action="store_true",
                     help="fit every capture again from the start, replacing its results")
    bat.add_argument("--solver", choices=("articulated", "paper"), default="articulated",
                     help="as for fit")
    bat.add_argument("--correspondences", choices=("cpd", "nearest"), default="cpd",
                     help="as for fit")
    bat.add_argument("--max-iterations", type=int, default=None, metavar="N", help="as for fit")
    bat.add_argument("--weights", choices=("bone_heat", "joint_contour"), default="bone_heat",
                     help="as for fit")
    bat.add_argument("--smooth", type=float, default=0.0, metavar="HZ", help="as for fit")
    bat.add_argument("--feet", action="store_true", help="as for fit")
    bat.add_argument("--quiet", action="store_true", help="no line per finished capture")
    bat.set_defaults(run=_cmd_batch)


def _cmd_batch(args) -> int:
    from .core import batch

    if args.jobs < 1:
        raise SystemExit(f"{PROG} batch: --jobs must be at least 1")
    settings = pipeline_settings(args)

    def on_row(row, k, n):
        if not args.quiet:
            rmse = "" if row.rmse_mm is None else f", RMSE {row.rmse_mm:.1f} mm"
            why = f": {row.why}" if row.why else ""
            print(f"{PROG}: [{k}/{n}] {row.capture}: {row.status}, {row.fitted} of "
                  f"{row.frames} frames{rmse}, {row.seconds:.1f} s{why}", flush=True)

    rep = batch.run_batch(args.root, args.out, settings, jobs=args.jobs, rig=args.rig,
                          overwrite=args.overwrite, on_row=on_row)
    for note in rep.notes:
        print(f"{PROG}: note: {note}")
    print(batch.format_table(rep.rows))
    fitted = sum(r.fitted for r in rep.rows)
    print(f"{PROG}: {len(rep.rows)} captures, {fitted} frames fitted in {rep.seconds:.1f} s "
          f"with {rep.jobs} process(es); table in {rep.csv}", flush=True)
    if rep.stopped:
        print(f"{PROG}: stopped; run the same command again to continue", file=sys.stderr)
        return EXIT_STOPPED
    return EXIT_OK if rep.ok else EXIT_FRAMES_FAILED


def _cmd_check(args) -> int:
    import numpy as np

    from .core import sensors
    from .core.capture import _read_png_uint16, open_capture

    from .core.errors import DepthPoseError

    preset = sensors.sensor(args.sensor) if args.sensor else None
    capture = open_capture(args.capture, require_poses=False, require_turntable=False,
                           sensor=preset, check_headers=False)
    errors: list[str] = []
    intr = capture.intrinsics
    source = capture.intrinsics_file or (f"sensor preset {args.sensor} (no intrinsics.json)"
                                         if preset else "Kinect v2 defaults (no intrinsics.json)")
    print(f"capture {capture.root}")
    print(f"  intrinsics: {intr.width}x{intr.height}, fx {intr.fx:.3f}, fy {intr.fy:.3f}, "
          f"depth_scale {intr.depth_scale:g} m, range {intr.depth_min:g}-{intr.depth_max:g} m "
          f"({source})")
    medians, sentinel_frames = [], {}
    for name, frames in (("turntable", capture.turntable), ("poses", capture.poses)):
        t0 = time.perf_counter()
        valid, skeletons, warnings, inside = [], 0, [], []
        for frame in frames:
            try:                                   # report every bad file, not just the first
                raw = _read_png_uint16(frame.depth, intr)
            except DepthPoseError as exc:
                errors.append(str(exc))
                valid.append(-1)
                continue
            stats = _depth_stats(raw, intr)
            valid.append(stats["valid"])
            if stats["valid"]:
                medians.append(stats["median"])
                inside.append(stats["inside"])
                for code in stats["sentinels"]:
                    sentinel_frames.setdefault(code, []).append((frame.depth, stats["sentinel_share"]))
            try:
                skel = capture.skeleton(frame)
            except DepthPoseError as exc:
                errors.append(str(exc))
                continue
            if skel is not None:
                skeletons += 1
                if skel.dropped:
                    warnings.append(f"{frame.skeleton}: ignored unusable joints "
                                    f"{', '.join(skel.dropped)}")
                if not skel.valid.all():
                    warnings.append(f"{frame.skeleton}: {int((~skel.valid).sum())} of 18 "
                                    "joints absent")
        seconds = time.perf_counter() - t0
        if frames:
            readable = [n for n in valid if n >= 0]
            span = f"{min(readable)}-{max(readable)} per frame" if readable else "none (no frame readable)"
            extra = ""
            if inside:
                extra = (f", median depth {np.median(medians[-len(inside):]):.2f} m, "
                         f"{100 * np.mean(inside):.0f}% of readings inside "
                         f"{intr.depth_min:g}-{intr.depth_max:g} m")
            print(f"  {name}: {len(frames)} frames, {skeletons} skeletons, valid pixels "
                  f"{span}{extra} (read in {seconds:.2f} s)")
        else:
            print(f"  {name}: no frames")
        for w in warnings:
            print(f"  warning: {w}")
        empty = [f.depth for f, n in zip(frames, valid) if n == 0]
        for path in empty:
            print(f"  warning: {path}: no depth readings at all")
    for code, where in sorted(sentinel_frames.items()):
        share = max(s for _, s in where)
        errors.append(f"{where[0][0]}: stored value {code} ({code * intr.depth_scale:.2f} m, "
                      f"outside the sensor range) fills up to {100 * share:.0f}% of the valid "
                      f"pixels in {len(where)} frame(s): a background/no-reading sentinel "
                      "counted as depth; set it to 0 in the PNGs (0 = no reading)")
    if medians:
        med = float(np.median(medians))
        lo, hi = _PLAUSIBLE_MEDIAN_M
        if not lo <= med <= hi:
            raw_med = med / intr.depth_scale
            fits = [label for label, scale in _KNOWN_SCALES
                    if lo <= raw_med * scale <= hi and scale != intr.depth_scale]
            errors.append(f"{capture.root}: median depth {med:.3g} m: is depth_scale "
                          f"{intr.depth_scale:g} right? stored values of median {raw_med:.0f} "
                          f"give a plausible distance with depth_scale "
                          f"{' or '.join(fits) or 'none of the usual units'}; set depth_scale "
                          "in intrinsics.json (or 'import FOLDER --depth-scale S')")
    for message in _group_size_errors(errors):
        print(f"{PROG}: error: {message}", file=sys.stderr)
    return 1 if errors else 0


def _group_size_errors(errors: list[str]) -> list[str]:
    """Frames that only differ from the intrinsics in size: one line, with the count."""
    import re

    groups: dict[str, list[str]] = {}
    out = []
    for message in errors:
        m = re.match(r"^(.*?): (frame is \d+x\d+ but .*)$", message)
        if m is None:
            out.append(message)
        else:
            groups.setdefault(m.group(2), []).append(m.group(1))
    for reason, paths in groups.items():
        more = f" (and {len(paths) - 1} more frames of that size)" if len(paths) > 1 else ""
        out.append(f"{paths[0]}{more}: {reason}")
    return out


def _add_import_parser(sub) -> None:
    """The ``import`` sub-command: other cameras' recordings -> a capture folder."""
    from .core.sensors import SENSORS

    imp = sub.add_parser(
        "import", help="convert a recording (MKV, bag, TUM, PLY/PCD, PNG folder) to a capture",
        description="Write the capture folder of docs/formats.md from SOURCE: an Azure Kinect "
                    "or Orbbec Femto .mkv, a RealSense .bag, a TUM RGB-D folder (depth.txt), a "
                    "folder of per-frame PLY/PCD clouds, or a folder of 16-bit PNG frames of "
                    "any size. SOURCE becomes poses/ (a folder holding turntable/ and poses/ "
                    "gives both). Frames that cannot be read are skipped and listed.")
    imp.add_argument("source", type=Path, help="recording file or folder")
    imp.add_argument("--out", type=Path, required=True, help="capture folder to write")
    imp.add_argument("--turntable", type=Path, default=None, metavar="SOURCE",
                     help="a second source for turntable/ (same camera)")
    imp.add_argument("--sensor", choices=tuple(SENSORS), default=None, metavar="NAME",
                     help="intrinsics preset for sources without their own calibration: "
                          + ", ".join(SENSORS))
    imp.add_argument("--skeleton", type=Path, default=None, metavar="FILE",
                     help="tracker skeletons of the poses/ frames: Azure Kinect Body Tracking "
                          "JSON, OpenPose BODY_25 JSON file or folder, or a folder of Kinect v2 "
                          "skeleton_XXXX.json")
    imp.add_argument("--depth-scale", type=float, default=None, metavar="S",
                     help="metres per stored depth unit of PNG sources (0.001 = mm; UR Fall: "
                          "6/65535 = 0.00009155)")
    imp.add_argument("--overwrite", action="store_true", help="replace an earlier import in --out")
    imp.add_argument("--quiet", action="store_true", help="no progress lines")
    imp.set_defaults(run=_cmd_import)


def _cmd_import(args) -> int:
    from .core.importers import import_source

    t0 = time.perf_counter()
    last = [0.0]

    def progress(fraction: float, message: str) -> bool:
        now = time.perf_counter()
        if not args.quiet and now - last[0] > 1.0:
            print(f"{PROG}: {message}", flush=True)
            last[0] = now
        return False
    rep = import_source(args.source, args.out, turntable=args.turntable, sensor=args.sensor,
                        skeleton=args.skeleton, depth_scale=args.depth_scale,
                        overwrite=args.overwrite, progress=progress)
    for note in rep.notes:
        print(f"{PROG}: note: {note}")
    for _, why in rep.skipped:
        print(f"{PROG}: skipped: {why}")
    intr = rep.intrinsics
    parts = ", ".join(f"{name}/ {n} frames ({rep.skeletons.get(name, 0)} skeletons, "
                      f"from {rep.kinds[name]})" for name, n in rep.frames.items())
    print(f"{PROG}: wrote {rep.out}: {parts}; {intr.width}x{intr.height}, fx {intr.fx:.2f}, "
          f"depth_scale {intr.depth_scale:g} ({time.perf_counter() - t0:.1f} s)")
    return 0


_AXIS_OPTIONS = ("--up", "--front")


def _join_axis_values(argv: list[str]) -> list[str]:
    """'--front -y' -> '--front=-y': argparse would take '-y' for an option."""
    out = []
    skip = False
    for k, arg in enumerate(argv):
        if skip:
            skip = False
            continue
        nxt = argv[k + 1] if k + 1 < len(argv) else ""
        if arg in _AXIS_OPTIONS and nxt[:1] == "-" and nxt.lstrip("+-").lower() in ("x", "y", "z"):
            out.append(f"{arg}={nxt}")
            skip = True
        else:
            out.append(arg)
    return out


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the process exit code."""
    from .core.errors import DepthPoseError

    args = build_parser().parse_args(_join_axis_values(sys.argv[1:] if argv is None else argv))
    try:
        return args.run(args)
    except DepthPoseError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


# ---- inside Blender: ``blender -b -c depth_pose <command> ...`` ----------------------------
# Registered by the add-on (``__init__._modules``), so it exists where the extension is
# enabled. bpy is imported only here, so ``python -m depth_pose`` never needs it.

_handle = None  # capsule from bpy.utils.register_cli_command while registered


def execute(argv: list[str]) -> int:
    """Blender's callback for ``-c depth_pose``: the same commands as ``main``.

    argv: the arguments after the command id. argparse's SystemExit (bad arguments,
    --help) is turned into the exit code by Blender.
    """
    return main(list(argv))


def register() -> None:
    global _handle
    import bpy

    _handle = bpy.utils.register_cli_command(PROG, execute)


def unregister() -> None:
    global _handle
    import bpy

    if _handle is not None:
        bpy.utils.unregister_cli_command(_handle)
        _handle = None
