#!/usr/bin/env bash
# The Blender-side tests under older Blender versions (bpy wheels from PyPI, Python 3.11),
# then which version opens whose scene.blend. Manual (about 400 MB download per version
# the first time, a few minutes a run); not part of .ci/run. See README "Blender versions".
#
#   BPY_VENVS_DIR   where the venvs (bpy42, bpy44, bpy45) and the compat files live (/tmp)
#   BLENDER_VERSIONS  bpy versions to test ("4.2.23 4.4.0 4.5.15"); 5.0 is the dev .venv
#   COMPAT=0        skip the .blend cross-opening check
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DIR="${BPY_VENVS_DIR:-/tmp}"
VERSIONS="${BLENDER_VERSIONS:-4.2.23 4.4.0 4.5.15}"
PYTHON="${PYTHON:-python3.11}"
TESTS=(tests/test_addon.py tests/test_anim.py tests/test_rig_blender.py tests/test_operators.py
       tests/test_packaging.py tests/test_blendfile.py tests/test_retarget.py
       tests/test_restpose.py tests/test_export.py tests/test_reshape.py
       # the Blender tests of files that are mostly core tests
       tests/test_batch.py::test_blender_command_batch
       tests/test_import.py::test_blender_import_recording_converts_and_imports
       tests/test_import.py::test_blender_import_capture_on_a_cloud_folder
       tests/test_reliability.py::test_failing_operators_leave_the_scene_and_the_addon_folder_alone
       tests/test_report.py::test_operators_in_blender
       tests/test_rigfolder.py::test_rig_scene_blend_has_the_armature_standing_on_the_floor)
mkdir -p "$DIR"

venv_for() {  # venv_for 4.2.23 -> $DIR/bpy42 with that bpy and the dev pins, depth_pose importable
  local version="$1" short venv site
  short="$(echo "$version" | cut -d. -f1-2 | tr -d .)"
  venv="$DIR/bpy$short"
  if ! "$venv/bin/python" -c "import importlib.metadata as m, sys; \
        sys.exit(m.version('bpy') != '$version')" 2>/dev/null; then
    echo "[versions] building $venv (bpy==$version)" >&2
    rm -rf "$venv"
    "$PYTHON" -m venv "$venv"
    "$venv/bin/python" -m pip install -q --upgrade pip >&2
    # bpy 4.2 does not pin numpy (pip would take 2.x); Blender 4.2-5.0 ship numpy 1.26
    grep -v '^bpy' "$ROOT/requirements-dev.txt" > "$venv/requirements-nobpy.txt"
    "$venv/bin/python" -m pip install -q "bpy==$version" -r "$venv/requirements-nobpy.txt" >&2
  fi
  mkdir -p "$venv/src"
  ln -sfn "$ROOT" "$venv/src/depth_pose"
  site="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
  echo "$venv/src" > "$site/depth_pose_dev.pth"
  echo "$venv/bin/python"
}

declare -A PY
LABELS=()
for version in $VERSIONS; do
  PY[$version]="$(venv_for "$version")"
  LABELS+=("$version")
done
if [ -x "$ROOT/.venv/bin/python" ]; then
  main="$("$ROOT/.venv/bin/python" -c 'import importlib.metadata as m; print(m.version("bpy"))')"
  PY[$main]="$ROOT/.venv/bin/python"
  LABELS+=("$main")
fi

cd "$ROOT"
failed=0
declare -A RESULT
for version in $VERSIONS; do
  echo "[versions] bpy $version: ${TESTS[*]}"
  if "${PY[$version]}" -m pytest -q -p no:cacheprovider "${TESTS[@]}"; then
    RESULT[$version]="pass"
  else
    RESULT[$version]="FAIL"; failed=1
  fi
done

if [ "${COMPAT:-1}" != 0 ]; then
  WORK="$DIR/depth_pose_compat"
  rm -rf "$WORK"; mkdir -p "$WORK"
  first="${PY[${LABELS[0]}]}"
  "$first" -m depth_pose synth "$WORK/cap" --seed 3 --turntable-frames 16 --pose-frames 3 >/dev/null
  for writer in "${LABELS[@]}"; do
    echo "[versions] fit with bpy $writer"
    "${PY[$writer]}" -m depth_pose fit "$WORK/cap" --out "$WORK/out-$writer" --quiet | tail -n 1
  done
  for writer in "${LABELS[@]}"; do
    blend="$WORK/out-$writer/scene.blend"
    "${PY[$writer]}" scripts/blend_compat.py dump "$blend" "$WORK/$writer-in-$writer.npz" \
      2>/dev/null | grep '^bpy' || { failed=1; continue; }
    for reader in "${LABELS[@]}"; do
      [ "$reader" = "$writer" ] && continue
      echo -n "[versions] $writer file in $reader: "
      "${PY[$reader]}" scripts/blend_compat.py dump "$blend" "$WORK/$writer-in-$reader.npz" \
        2>/dev/null | grep '^bpy' || true
      [ -f "$WORK/$writer-in-$reader.npz" ] || continue   # refused (printed above)
      echo -n "    same as in $writer: "
      "$first" scripts/blend_compat.py compare "$WORK/$writer-in-$writer.npz" \
        "$WORK/$writer-in-$reader.npz" || failed=1
    done
  done
fi

for version in $VERSIONS; do echo "[versions] bpy $version tests: ${RESULT[$version]}"; done
exit $failed
