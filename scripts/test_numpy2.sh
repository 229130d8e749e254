#!/usr/bin/env bash
# The core (everything but the Blender side) under numpy 2, as Blender 5.1+ ships it
# (bpy 5.2 requires numpy>=2.2 and Python 3.13). This machine has no Python 3.13, so the
# closest check is Python 3.11 with numpy 2.2 and the same scipy/open3d/Pillow/plyfile;
# the bpy tests skip there (no bpy). Venv in .venv-numpy2/ (safe to run again).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
PYTHON="${PYTHON:-python3.11}"
VENV=.venv-numpy2
if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --disable-pip-version-check "numpy==2.2.6" \
  $(grep -E '^(scipy|open3d-cpu|pillow|plyfile|pytest|scikit-image)==' requirements-dev.txt | sed 's/ .*//')
"$VENV/bin/python" -c "import numpy; print('[numpy2] numpy', numpy.__version__)"
# bpy is absent there: the Blender-side tests skip themselves
"$VENV/bin/python" -m pytest -q -p no:cacheprovider "$@"
