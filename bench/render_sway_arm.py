"""Before/after picture of an arm: the true body, rigid fusion and rest-pose fusion of a
bench_sway capture, seen from the camera and from the side (shaded raycasts, Pillow).

    .venv/bin/python bench/render_sway_arm.py WORK/dev_teen_sway_90_s106 out.png [left|right]

Reads the capture's truth and the ``<capture>_models.npz`` bench_sway saved beside it.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def shade(V, F, eye, target, up, fov=22.0, W=360, H=480):
    """(H, W) uint8: Lambert-shaded raycast of mesh V (N, 3) m / F from eye to target."""
    import open3d as o3d
    m = o3d.t.geometry.TriangleMesh()
    m.vertex.positions = o3d.core.Tensor(np.asarray(V, np.float32))
    m.triangle.indices = o3d.core.Tensor(np.asarray(F, np.int32))
    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(m)
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        fov_deg=fov, center=list(target), eye=list(eye), up=list(up), width_px=W, height_px=H)
    ans = sc.cast_rays(rays)
    n = ans["primitive_normals"].numpy()
    hit = np.isfinite(ans["t_hit"].numpy())
    d = np.asarray(target) - np.asarray(eye)
    lam = np.clip(-(n @ (d / np.linalg.norm(d))), 0, 1)
    return np.flipud(np.where(hit, 40 + 215 * lam, 255).astype(np.uint8))


def main(argv=None) -> int:
    from PIL import Image, ImageDraw

    from depth_pose.core import skeleton as sk
    from depth_pose.core import synth

    argv = sys.argv[1:] if argv is None else argv
    cap, out = Path(argv[0]), Path(argv[1])
    side = "Left" if len(argv) < 3 or argv[2] == "left" else "Right"
    tr = synth.read_truth(cap)
    z = np.load(cap.with_name(cap.name + "_models.npz"))
    meshes = [("truth", tr.rest_vertices, tr.faces), ("rigid fusion", z["rigid_v"], z["rigid_f"]),
              ("rest-pose fusion", z["rest_v"], z["rest_f"])]
    up = np.asarray(tr.floor_plane[:3])                      # the floor normal points up
    elbow = tr.rest_joints[sk.JOINT_INDEX["Elbow" + side]]
    out_x = np.sign(elbow[0] - tr.rest_vertices[:, 0].mean())
    eyes = (elbow - np.array([0, 0, 1.6]), elbow + 1.6 * out_x * np.array([1.0, 0, 0]))
    rows = [np.concatenate([shade(V, F, eye, elbow, up) for _, V, F in meshes], axis=1)
            for eye in eyes]
    img = Image.fromarray(np.concatenate(rows, axis=0))
    draw = ImageDraw.Draw(img)
    for k, (name, _, _) in enumerate(meshes):
        draw.text((10 + 360 * k, 5), name, fill=0)
    img.save(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
