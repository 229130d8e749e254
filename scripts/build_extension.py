#!/usr/bin/env python3
"""Build the Depth Pose extension zips with its Python wheels bundled, one per platform.

    .venv/bin/python scripts/build_extension.py                       # all platforms, both Pythons
    .venv/bin/python scripts/build_extension.py --platforms linux-x64 # just one
    .venv/bin/python scripts/build_extension.py --pythons 3.13 --blender-ext PATH/blender_ext.py

Blender 4.2-5.0 run Python 3.11, Blender 5.1 and later Python 3.13: one set of zips per
Python, each carrying only its own wheels and declaring the Blender versions it serves
(``blender_version_min``/``blender_version_max`` in its manifest), written to
``dist/py311/`` and ``dist/py313/`` (Blender names the zips ``depth_pose-VERSION-PLATFORM.zip``).

1. ``pip download --only-binary=:all: --no-deps`` the exact, unmodified PyPI wheels the
   add-on needs beyond Blender's own numpy (never numpy) into ``wheels/`` (a cache:
   files already there are not fetched again). A platform whose wheels PyPI does not
   serve is left out, with a message.
2. Copy the sources into ``dist/stage/`` and write the ``platforms`` and ``wheels``
   lists into the staged manifest (the repository's manifest stays wheel-free, so
   development loads and the plain ``extension build`` keep working without wheels).
3. Run Blender's ``extension build --split-platforms`` (the ``blender_ext.py`` shipped
   in the bpy wheel, or ``--blender`` BINARY) into ``dist/`` and print the zip sizes.

The wheel set is what the add-on imports: scipy (1.17.1 accepts numpy 1.26), Pillow
(PNG reading; Blender ships none), plyfile, PyAV (``av``: Matroska recordings), and open3d (``open3d-cpu`` on Linux) with
exactly the packages ``import open3d`` 0.20 cannot do without (found by blocking imports
one at a time: plotly, dash and what dash 4.5 imports at load). open3d's other declared
requirements (flask, nbformat, ipywidgets, configargparse) are not needed to import it.
Versions are the ones the dev environment is tested with.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[1]


class PythonTarget(NamedTuple):
    """A Python that some Blender versions run: its wheels' ABI tag and the Blender
    versions (min inclusive, max exclusive, as the manifest's fields) it serves."""

    version: str
    abi: str
    blender_min: str
    blender_max: str | None

    @property
    def folder(self) -> str:
        return "py" + self.version.replace(".", "")


PYTHONS = {
    "3.11": PythonTarget("3.11", "cp311", "4.2.0", "5.1.0"),   # Blender 4.2 - 5.0
    "3.13": PythonTarget("3.13", "cp313", "5.1.0", None),      # Blender 5.1 and later
}

#: Pure-Python wheels (one file serves every platform).
PURE = [
    "plyfile==1.1",
    # what `import open3d` 0.20 needs (plotly -> narwhals; dash 4.5 -> pydantic, janus, werkzeug)
    "plotly==7.2.0",
    "narwhals==2.31.0",
    "dash==4.5.0",
    "pydantic==2.14.4",
    "typing-extensions==4.16.0",
    "typing-inspection==0.4.5",
    "annotated-types==0.8.0",
    "janus==2.1.1",
    "werkzeug==3.1.9",
]
#: Binary wheels, per platform.
BINARY = ["scipy==1.17.1", "pillow==12.0.0", "pydantic-core==2.50.5", "markupsafe==3.0.4",
          # PyAV (FFmpeg inside) reads Azure Kinect / Femto .mkv in Import Recording; wheels
          # 40.2 MB linux, 32.3 MB windows, 21.8 MB macOS (14+ only) for cp311
          "av==16.0.1"]
OPEN3D = {"linux-x64": "open3d-cpu==0.20.0", "windows-x64": "open3d==0.20.0",
          "macos-arm64": "open3d==0.20.0"}
#: pip platform tags accepted for each Blender platform (newest first).
PIP_PLATFORMS = {
    "linux-x64": ["manylinux_2_35_x86_64", "manylinux_2_31_x86_64", "manylinux_2_28_x86_64",
                  "manylinux_2_27_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_14_0_arm64", "macosx_13_0_arm64", "macosx_12_0_arm64",
                    "macosx_11_0_arm64"],
}
NEVER = ("numpy",)  # Blender's own; bundling it would replace Blender's

STAGE_IGNORE = (".git", ".venv", ".venv-*", "__pycache__", "dist", "wheels", "example", "build",
                "tests", "bench", ".pytest_cache", ".ci", "*.pyc", "*.blend1", "*.zip")


def _dist_name(requirement_or_wheel: str) -> str:
    """Normalised distribution name of 'name==1.0' or a wheel file name."""
    if "==" in requirement_or_wheel:
        name = requirement_or_wheel.split("==")[0]
    else:  # wheel names spell the distribution with underscores, then "-version-..."
        name = requirement_or_wheel.split("-")[0]
    return name.lower().replace("-", "_").replace(".", "_")


def requirements(platform: str) -> list[str]:
    return PURE + BINARY + [OPEN3D[platform]]


def wheel_matches(wheel: Path, platform: str) -> bool:
    """Whether a wheel file serves ``platform`` (pure wheels serve all)."""
    tag = wheel.stem.split("-")[-1]
    if tag == "any":
        return True
    return any(t.endswith(tuple(PIP_PLATFORMS[platform])) or t in PIP_PLATFORMS[platform]
               for t in tag.split("."))


def _cp(tag: str) -> int:
    """'cp39' -> 39, 'cp311' -> 311: CPython tags compared as numbers."""
    digits = "".join(c for c in tag.split(".")[0] if c.isdigit())
    return int(digits[:1] + digits[1:].zfill(2)) if digits else 0


def find_wheel(wheels_dir: Path, requirement: str, platform: str,
               python: PythonTarget) -> Path | None:
    version = requirement.split("==")[1]
    want = _dist_name(requirement)
    for wheel in sorted(wheels_dir.glob("*.whl")):
        parts = wheel.stem.split("-")
        if _dist_name(parts[0]) == want and parts[1] == version and wheel_matches(wheel, platform) \
                and (parts[-2] in (python.abi, "none") or (parts[-2] == "abi3"
                                                           and _cp(parts[-3]) <= _cp(python.abi))):
            return wheel
    return None


def download(wheels_dir: Path, platform: str, python: PythonTarget) -> list[Path] | None:
    """The platform's wheels for one Python (downloading the missing ones), or None if
    PyPI lacks one."""
    wheels_dir.mkdir(parents=True, exist_ok=True)
    missing = [r for r in requirements(platform)
               if find_wheel(wheels_dir, r, platform, python) is None]
    if missing:
        cmd = [sys.executable, "-m", "pip", "download", "--only-binary=:all:", "--no-deps",
               "--python-version", python.version, "--implementation", "cp",
               "--abi", python.abi, "--abi", "abi3", "--abi", "none", "--dest", str(wheels_dir),
               "--disable-pip-version-check", "--quiet"]
        for tag in PIP_PLATFORMS[platform]:
            cmd += ["--platform", tag]
        for requirement in missing:
            result = subprocess.run(cmd + [requirement], capture_output=True, text=True)
            if result.returncode != 0:
                last = (result.stderr.strip().splitlines() or ["?"])[-1]
                print(f"  {platform}, Python {python.version}: PyPI serves no {requirement} "
                      f"wheel ({last}); leaving it out", file=sys.stderr)
                return None
    found = [find_wheel(wheels_dir, r, platform, python) for r in requirements(platform)]
    if any(f is None for f in found):
        return None
    assert not any(_dist_name(w.name) in NEVER for w in found)
    return found


def stage_sources(stage: Path) -> None:
    if stage.exists():
        shutil.rmtree(stage)
    shutil.copytree(ROOT, stage, ignore=shutil.ignore_patterns(*STAGE_IGNORE), symlinks=False)


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _toml_list(key: str, values: list[str]) -> str:
    if len(values) <= 3 and sum(map(len, values)) < 70:
        return f"{key} = [{', '.join(json.dumps(v) for v in values)}]\n"
    body = "".join(f"  {json.dumps(v)},\n" for v in values)
    return f"{key} = [\n{body}]\n"


def write_manifest_lists(manifest: Path, platforms: list[str], wheels: list[str],
                         scalars: dict[str, str] | None = None) -> None:
    """Set the top-level ``platforms`` and ``wheels`` arrays of a manifest (and the
    top-level string fields ``scalars``, e.g. blender_version_max), keeping every other
    line (and comment) as it is; checked by parsing the result with tomllib."""
    scalars = scalars or {}
    lines = manifest.read_text(encoding="utf-8").splitlines(keepends=True)
    out, i, first_table = [], 0, None
    while i < len(lines):
        line = lines[i]
        stripped = line.strip()
        if first_table is None and stripped.startswith("["):
            first_table = len(out)
        if first_table is None and "=" in stripped \
                and stripped.split("=")[0].strip() in scalars:
            i += 1                                        # replaced below
            continue
        if first_table is None and stripped.split("=")[0].strip() in ("platforms", "wheels") \
                and "=" in stripped:
            # drop the old array, single- or multi-line
            depth = stripped.count("[") - stripped.count("]")
            while depth > 0 and i + 1 < len(lines):
                i += 1
                depth += lines[i].count("[") - lines[i].count("]")
            i += 1
            continue
        out.append(line)
        i += 1
    if first_table is None:
        first_table = len(out)
    block = [f"{key} = {json.dumps(value)}\n" for key, value in scalars.items()]
    block += [_toml_list("platforms", platforms), _toml_list("wheels", wheels), "\n"]
    out[first_table:first_table] = block
    text = "".join(out)
    data = tomllib.loads(text)
    if data.get("platforms") != platforms or data.get("wheels") != wheels \
            or any(data.get(k) != v for k, v in scalars.items()):
        raise RuntimeError("manifest rewrite did not produce the expected lists")
    manifest.write_text(text, encoding="utf-8")


def blender_ext_command(blender: str | None, blender_ext: str | None = None) -> list[str]:
    """How to run Blender's extension CLI: a Blender binary, a given ``blender_ext.py``
    (pure Python: e.g. taken from a newer bpy wheel this Python cannot import), or the
    bpy wheel's own script."""
    if blender:
        return [blender, "--factory-startup", "-c", "extension"]
    if blender_ext:
        return [sys.executable, str(Path(blender_ext).resolve())]
    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        raise SystemExit("no bpy module in this Python: pass --blender /path/to/blender")
    found = sorted(Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise SystemExit("this bpy has no bl_pkg/cli/blender_ext.py: pass --blender")
    return [sys.executable, str(found[-1])]


def _valid_tags(cmd: list[str]) -> list[str]:
    if cmd[-1] == "extension":
        return []  # Blender passes its tags file itself
    tags = Path(cmd[-1]).parents[3] / "modules" / "_bpy_internal" / "extensions" / "tags.py"
    return [f"--valid-tags={tags}"] if tags.exists() else []


def build(platforms: list[str], wheels_dir: Path, out_dir: Path, blender: str | None,
          python: PythonTarget = PYTHONS["3.11"], blender_ext: str | None = None) -> list[Path]:
    """The zips for one Python, one per platform, in ``out_dir/<python.folder>/``."""
    per_platform: dict[str, list[Path]] = {}
    for platform in platforms:
        print(f"wheels for {platform}, Python {python.version} ...", flush=True)
        found = download(wheels_dir, platform, python)
        if found is not None:
            per_platform[platform] = found
    if not per_platform:
        raise SystemExit(f"no platform has all its wheels for Python {python.version}")
    out_dir = out_dir / python.folder
    out_dir.mkdir(parents=True, exist_ok=True)
    stage = out_dir / "stage"
    stage_sources(stage)
    names = sorted({w.name for ws in per_platform.values() for w in ws})
    for name in names:
        _link_or_copy(wheels_dir / name, stage / "wheels" / name)
    kept = [p for p in platforms if p in per_platform]
    scalars = {"blender_version_min": python.blender_min}
    if python.blender_max:
        scalars["blender_version_max"] = python.blender_max
    write_manifest_lists(stage / "blender_manifest.toml", kept, [f"./wheels/{n}" for n in names],
                         scalars)

    manifest = tomllib.loads((stage / "blender_manifest.toml").read_text(encoding="utf-8"))
    stem = f"{manifest['id']}-{manifest['version']}"
    for old in out_dir.glob(f"{stem}*.zip"):
        old.unlink()
    cmd = blender_ext_command(blender, blender_ext)
    result = subprocess.run(cmd + ["build", "--source-dir", str(stage), "--output-dir",
                                   str(out_dir), "--split-platforms"] + _valid_tags(cmd),
                            capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(f"extension build failed:\n{result.stdout}{result.stderr}")
    shutil.rmtree(stage)
    zips = sorted(out_dir.glob(f"{stem}-*.zip"))
    for z in zips:
        check = subprocess.run(cmd + ["validate", str(z)], capture_output=True, text=True)
        if check.returncode != 0:
            raise SystemExit(f"{z}: Blender's validate refuses it:\n{check.stdout}{check.stderr}")
        print(f"{z}  {z.stat().st_size / 1e6:.1f} MB  (Python {python.version}: Blender "
              f"{python.blender_min} to {'latest' if not python.blender_max else 'before ' + python.blender_max})")
    return zips


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--platforms", default=",".join(OPEN3D),
                        help="comma-separated Blender platforms (default: %(default)s)")
    parser.add_argument("--wheels-dir", type=Path, default=ROOT / "wheels",
                        help="wheel cache (default: wheels/ in the repository)")
    parser.add_argument("--out", type=Path, default=ROOT / "dist", help="output folder")
    parser.add_argument("--pythons", default=",".join(PYTHONS),
                        help="comma-separated Python versions to build for (default: "
                             "%(default)s: 3.11 for Blender 4.2-5.0, 3.13 for 5.1+)")
    parser.add_argument("--blender", help="Blender binary (default: the bpy wheel's blender_ext.py)")
    parser.add_argument("--blender-ext", metavar="PATH",
                        help="a blender_ext.py to build and validate with (e.g. from the bpy "
                             "5.2 wheel), instead of the installed bpy's")
    args = parser.parse_args(argv)
    pythons = [p.strip() for p in args.pythons.split(",") if p.strip()]
    if any(p not in PYTHONS for p in pythons):
        parser.error(f"unknown Python(s) in {pythons}; known: {', '.join(PYTHONS)}")
    platforms = [p.strip() for p in args.platforms.split(",") if p.strip()]
    unknown = [p for p in platforms if p not in OPEN3D]
    if unknown:
        parser.error(f"unknown platform(s) {unknown}; known: {', '.join(OPEN3D)}")
    for version in pythons:
        build(platforms, args.wheels_dir.resolve(), args.out.resolve(), args.blender,
              PYTHONS[version], args.blender_ext)
    return 0


if __name__ == "__main__":
    sys.exit(main())
