#!/usr/bin/env bash
# The main job on the built-in example: a synthetic Kinect v2 capture (ground truth
# beside it in example/capture.truth/) of a realistic body (tests/data/bodies/dev_teen,
# a body of the CC0 body library, never used to calibrate anything) turning and posing
# in a living room (a curtain, a door, shelves), then the whole pipeline on it:
# reconstruct the body from the turntable, build the rig, fit every pose frame, write
# example/results/ (results.json, model.ply, completed/, rig.json, and scene.blend
# since bpy is in the venv).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="$ROOT/.venv/bin/python"
mkdir -p "$ROOT/example"
cd "$ROOT/example"
if [ ! -f capture/intrinsics.json ]; then
  "$PY" -m depth_pose synth capture --seed 1 --body "$ROOT/tests/data/bodies/dev_teen.npz" \
    --room living --pose-frames 7 --overwrite
fi
"$PY" -m depth_pose check capture
"$PY" -m depth_pose fit capture --out results --overwrite
