"""The extension with its wheels: scripts/build_extension.py downloads the unmodified
PyPI wheels (network to PyPI; cached in wheels/), builds one zip per platform, and the
Linux zip installs into a fresh bpy module where scipy, open3d and PIL import from the
extension's wheel directory, not from anywhere else, and the add-on enables."""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import textwrap
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "build_extension.py"


def _load_script():
    spec = importlib.util.spec_from_file_location("build_extension", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_manifest_lists_rewrite_keeps_everything_else(tmp_path):
    build = _load_script()
    manifest = tmp_path / "blender_manifest.toml"
    original = (ROOT / "blender_manifest.toml").read_text(encoding="utf-8")
    manifest.write_text(original, encoding="utf-8")
    wheels = [f"./wheels/pkg{i}-1.0-py3-none-any.whl" for i in range(5)]
    build.write_manifest_lists(manifest, ["linux-x64", "windows-x64"], wheels)
    build.write_manifest_lists(manifest, ["linux-x64"], wheels[:2])  # replaces, no duplicates
    data = tomllib.loads(manifest.read_text(encoding="utf-8"))
    assert data["platforms"] == ["linux-x64"] and data["wheels"] == wheels[:2]
    before = tomllib.loads(original)
    assert {k: v for k, v in data.items() if k not in ("platforms", "wheels")} == before


def test_wheel_sets_never_bundle_numpy():
    build = _load_script()
    for platform in build.OPEN3D:
        names = {build._dist_name(r) for r in build.requirements(platform)}
        assert "numpy" not in names
        assert {"scipy", "pillow", "plyfile"} <= names
        assert ("open3d_cpu" if platform == "linux-x64" else "open3d") in names


_INSTALL = """
    import importlib, importlib.abc, importlib.machinery, json, os, sys
    zip_path = sys.argv[1]
    bundled = sys.argv[2].split(",")
    import bpy, addon_utils
    local = os.path.join(os.environ["BLENDER_USER_RESOURCES"], "extensions", ".local")

    class OnlyFromExtension(importlib.abc.MetaPathFinder):
        # the bundled packages may come from the extension's wheel dir only, also while
        # the add-on registers (its settings read the core's defaults, which need scipy)
        def find_spec(self, name, path=None, target=None):
            if name in bundled:
                sites = [p for p in sys.path if p.startswith(local)]
                spec = importlib.machinery.PathFinder.find_spec(name, sites[:1]) if sites else None
                if spec is None:
                    raise ImportError(f"{name} is not in the extension's wheels", name=name)
                return spec
            return None

    preloaded = sorted(n for n in bundled if n in sys.modules)
    sys.meta_path.insert(0, OnlyFromExtension())
    result = bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo="user_default", enable_on_install=True)
    pkg = "bl_ext.user_default.depth_pose"
    site = next(p for p in sys.path if p.startswith(local))
    import numpy as np
    import scipy.spatial, PIL.Image, plyfile, open3d as o3d
    tree = scipy.spatial.cKDTree(np.random.rand(50, 3))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.rand(200, 3)))
    plane, inliers = cloud.segment_plane(0.01, 3, 50)
    out = {"result": sorted(result), "enabled": pkg in bpy.context.preferences.addons,
           "site": site, "preloaded": preloaded, "numpy": np.__file__,
           "files": {n: sys.modules[n].__file__ for n in bundled if n in sys.modules},
           "open3d": o3d.__version__, "scipy": scipy.__version__}
    bpy.ops.wm.read_homefile(use_empty=True)
    out["operator"] = bpy.ops.depth_pose.import_capture.poll() is False
    print("RESULT " + json.dumps(out))
"""
BUNDLED = ("scipy", "open3d", "PIL", "plyfile", "plotly", "dash", "pydantic", "pydantic_core",
           "narwhals", "werkzeug", "markupsafe", "janus", "typing_inspection", "annotated_types")


@pytest.mark.slow
def test_linux_zip_with_wheels_installs_and_imports(tmp_path):
    pytest.importorskip("bpy")  # only to skip where the wheel is absent; runs in subprocesses
    if not sys.platform.startswith("linux"):
        pytest.skip("installs the linux-x64 zip")
    out = tmp_path / "dist"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--platforms", "linux-x64", "--pythons", "3.11,3.13",
                           "--out", str(out)], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    zips = sorted((out / "py311").glob("depth_pose-*-linux_x64.zip"))
    assert len(zips) == 1, proc.stdout
    names = zipfile.ZipFile(zips[0]).namelist()
    wheels = [n for n in names if n.startswith("wheels/")]
    assert not any(Path(n).name.startswith("numpy-") for n in wheels)
    assert any(Path(n).name.startswith("open3d_cpu-") for n in wheels)
    assert not any(n.startswith("tests/") for n in names)
    manifest = tomllib.loads(zipfile.ZipFile(zips[0]).read("blender_manifest.toml").decode())
    assert manifest["build"]["generated"]["platforms"] == ["linux-x64"]

    user = tmp_path / "blender_user"
    user.mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user))
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(_INSTALL), str(zips[0]),
                           ",".join(BUNDLED)], capture_output=True, text=True, timeout=900,
                          env=env, cwd=tmp_path)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert proc.returncode == 0 and line, proc.stdout[-3000:] + proc.stderr[-3000:]
    got = json.loads(line[len("RESULT "):])
    assert got["result"] == ["FINISHED"] and got["enabled"] and got["operator"], got
    assert got["open3d"] == "0.20.0" and got["scipy"] == "1.17.1"
    for name in ("scipy", "open3d", "PIL", "plyfile"):
        assert got["files"][name].startswith(got["site"]), (name, got["files"][name])
    assert not got["numpy"].startswith(got["site"])  # Blender's own numpy
