"""Retargeting a long take: seconds and frames per second, and how closely the target
follows, onto a Mixamo-named T-pose armature and onto a generated Rigify rig.

The source is the synthetic body's rig keyed with N frames of the held-out motions
(march, wave, squat in turn, core/synth/motion.py, seed 5); no fit is run (retargeting
takes the keyed armature as it is). Reported per target: bake seconds, frames/s, the
worst angle (deg) between a mapped aligned bone and ours over every frame, and the worst
root error (mm) against core.retarget.root_motion.

Measured (shared 2-core machine, load average 12-14, bpy 5.0.1), chunks of 250:
  300 frames:  mixamo T-pose (22 bones) 3.60 s, 83 frames/s, worst 0.0003 deg;
               rigify generated (21 bones, 706 in the rig) 14.7 s, 20 frames/s, 0.0003 deg
               (its ORG limb bones); generation itself 25.5 s.
  1200 frames: mixamo T-pose 7.81 s, 154 frames/s (fixed costs spread), 0.0003 deg.

Usage: PYTHONPATH=<src> .venv/bin/python bench/bench_retarget.py [--frames 300]
       [--chunk 250] [--no-rigify]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="bench_bl_"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from depth_pose import blend  # noqa: E402
from depth_pose.blend import retarget as brt  # noqa: E402
from depth_pose.core import retarget as rt  # noqa: E402
from depth_pose.core import skeleton as sk  # noqa: E402
from depth_pose.core import world  # noqa: E402
from depth_pose.core.rig import Rig  # noqa: E402
from depth_pose.core.synth import body as sb  # noqa: E402
from depth_pose.core.synth import motion as sm  # noqa: E402
from depth_pose.core.synth.poses import to_camera_axes  # noqa: E402

FLOOR = (np.array([0.0, -1.0, 0.0]), 1.0)
OFFSET = np.array([0.0, 0.1, 2.6])


def _source(frames: int):
    body = sb.make_body(sb.BodyParams(), voxel=0.015, target_vertices=3000)
    a = sb.BODY_TO_CAMERA
    rig = Rig(body.vertices @ a.T + OFFSET, body.faces, body.joints @ a.T + OFFSET,
              sp.csr_matrix(body.weights))
    bpy.ops.wm.read_homefile(use_empty=True)
    objects = blend.rig.build_rig(bpy.context, rig, world.camera_to_world(FLOOR))
    poses = []
    for name in ("march", "wave", "squat"):
        n = frames // 3 if name != "squat" else frames - 2 * (frames // 3)
        m = sm.make_motion(name, body.joints, n, seed=5)
        local = to_camera_axes(m.local, a)
        poses += [sk.Pose(local[i], a @ m.offset[i]) for i in range(n)]
    fitted = {i: (p, 0.01) for i, p in enumerate(poses)}
    blend.keys.key_fits(bpy.context.scene, objects.armature, fitted, first_frame=1,
                      replace_all=True)
    return objects.armature


def _mixamo():
    rows = [("Hips", None, (0, 0, 0.97), (0, 0, 1.07)),
            ("Spine", "Hips", (0, 0, 1.07), (0, 0, 1.19)),
            ("Spine1", "Spine", (0, 0, 1.19), (0, 0, 1.30)),
            ("Spine2", "Spine1", (0, 0, 1.30), (0, 0, 1.44)),
            ("Neck", "Spine2", (0, 0, 1.44), (0, 0.01, 1.54)),
            ("Head", "Neck", (0, 0.01, 1.54), (0, 0.01, 1.72))]
    for side, x in (("Left", 1.0), ("Right", -1.0)):
        rows += [(f"{side}Shoulder", "Spine2", (0.02 * x, 0, 1.42), (0.17 * x, 0, 1.42)),
                 (f"{side}Arm", f"{side}Shoulder", (0.17 * x, 0, 1.42), (0.45 * x, 0, 1.42)),
                 (f"{side}ForeArm", f"{side}Arm", (0.45 * x, 0, 1.42), (0.70 * x, 0, 1.42)),
                 (f"{side}Hand", f"{side}ForeArm", (0.70 * x, 0, 1.42), (0.78 * x, 0, 1.42)),
                 (f"{side}UpLeg", "Hips", (0.09 * x, 0, 0.95), (0.10 * x, 0, 0.52)),
                 (f"{side}Leg", f"{side}UpLeg", (0.10 * x, 0, 0.52), (0.10 * x, 0.02, 0.09)),
                 (f"{side}Foot", f"{side}Leg", (0.10 * x, 0.02, 0.09), (0.10 * x, -0.11, 0.02)),
                 (f"{side}ToeBase", f"{side}Foot", (0.10 * x, -0.11, 0.02),
                  (0.10 * x, -0.18, 0.02))]
    data = bpy.data.armatures.new("Mixamo")
    obj = bpy.data.objects.new("Mixamo", data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    made = {}
    for n, p, h, t in rows:
        eb = data.edit_bones.new("mixamorig:" + n)
        eb.head, eb.tail = h, t
        if p:
            eb.parent = made[p]
        made[n] = eb
    bpy.ops.object.mode_set(mode='OBJECT')
    return obj


def _rigify():
    import addon_utils

    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.active_object
    bpy.ops.pose.rigify_generate()
    meta.hide_set(True)
    return next(o for o in bpy.context.scene.objects
                if o.type == 'ARMATURE' and "torso" in o.data.bones)


def _follow(source, target, bone_map, frames, limbs_only_org=False):
    scene = bpy.context.scene
    pairs = [(p.source, p.target) for p in bone_map.pairs if p.align]
    if limbs_only_org:
        pairs = [(s, "ORG-" + t.replace("_fk", "")) for s, t in pairs if "_fk" in t]
    worst = 0.0
    for f in frames:
        scene.frame_set(f)
        for s, t in pairs:
            ms = np.array(source.matrix_world) @ np.array(source.pose.bones[s].matrix)
            mt = np.array(target.matrix_world) @ np.array(target.pose.bones[t].matrix)
            worst = max(worst, float(rt.angle_between_deg(ms[:3, 1], mt[:3, 1])))
    return worst


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--chunk", type=int, default=brt.CHUNK_FRAMES)
    ap.add_argument("--no-rigify", action="store_true")
    args = ap.parse_args(argv)
    source = _source(args.frames)
    targets = [("mixamo T-pose", _mixamo(), False)]
    if not args.no_rigify:
        t0 = time.perf_counter()
        targets.append(("rigify generated", _rigify(), True))
        print(f"rigify generation: {time.perf_counter() - t0:.1f} s")
    frames = list(range(1, args.frames + 1))
    print(f"{'target':18s} {'bones':>5s} {'bake s':>7s} {'frames/s':>8s} {'worst deg':>9s}")
    for name, target, org in targets:
        bone_map = rt.guess_bone_map(target.data.bones.keys())
        result = brt.retarget(bpy.context, source, target, bone_map, 1, args.frames,
                              chunk=args.chunk)
        worst = _follow(source, target, bone_map, frames, org)
        print(f"{name:18s} {result.bones:5d} {result.seconds:7.2f} "
              f"{args.frames / result.seconds:8.1f} {worst:9.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
