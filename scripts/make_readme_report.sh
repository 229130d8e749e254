#!/usr/bin/env bash
# Regenerate the example report the README shows (docs/report/): run the built-in
# example (scripts/example.sh: synthetic capture with truth, fit), then
#   evaluate example/results --truth example/capture.truth   -> example/results/report/
#   inspect  example/capture --sequence poses                 -> example/inspect/
# and copy three pictures (256 colours, small) and the table into docs/report/.
#   scripts/make_readme_report.sh          # fit again, then report
#   scripts/make_readme_report.sh --keep   # report on the existing example/results
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="$ROOT/.venv/bin/python"
if [ "${1:-}" != "--keep" ] || [ ! -f "$ROOT/example/results/results.json" ]; then
  bash "$ROOT/scripts/example.sh"
fi
cd "$ROOT/example"
"$PY" -m depth_pose evaluate results --truth capture.truth --quiet
"$PY" -m depth_pose inspect capture --out inspect --sequence poses --results results --quiet
"$PY" - "$ROOT" <<'PYEOF'
import sys
from pathlib import Path

from PIL import Image

root = Path(sys.argv[1])
rep = root / "example" / "results" / "report"
docs = root / "docs" / "report"
docs.mkdir(parents=True, exist_ok=True)
# pose 5 (walk_step in the built-in example), drawn by evaluate and by inspect, and the RMSE plot
for src, name in ((rep / "frames" / "pose_0004.png", "overlay_pose5.png"),
                  (rep / "rmse_per_pose.png", "rmse_per_pose.png"),
                  (root / "example" / "inspect" / "poses_0004.png", "inspect_pose5.png")):
    Image.open(src).convert("RGB").quantize(256).save(docs / name, optimize=True)
    print(f"{docs / name}: {(docs / name).stat().st_size // 1024} KB")
md = (rep / "report.md").read_text(encoding="utf-8").splitlines()
table = [line for line in md if line.startswith("|")]
table = table[: next((k for k, line in enumerate(table[2:], 2)
                      if line.startswith("| Joint")), len(table))]
(docs / "table.md").write_text("\n".join(table) + "\n", encoding="utf-8")
print(f"{docs / 'table.md'}: paste into README.md")
PYEOF
