"""Packaging: the manifest validates, Blender's build makes a zip that installs and
enables in a fresh bpy module, and ``core/`` never needs bpy.

Blender's own ``blender_ext.py`` (shipped in the bpy wheel, stdlib only) validates and
builds; installs run in subprocesses with their own BLENDER_USER_RESOURCES so they do
not touch this session's registered classes.
"""
from __future__ import annotations

import ast
import importlib.util
import json
import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from depth_pose.core import capture as cap

ROOT = Path(__file__).resolve().parents[1]
BLENDER_MODULES = {"bpy", "bpy_extras", "bpy_types", "bmesh", "mathutils", "gpu",
                   "gpu_extras", "addon_utils", "bl_ui", "bl_operators", "_bpy", "bgl", "blf"}


def _scripts_dir() -> Path:
    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        pytest.skip("bpy wheel not installed")
    found = sorted(Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        pytest.skip("bpy wheel without bl_pkg")
    return found[-1].parents[3]


@pytest.fixture(scope="module")
def blender_ext():
    scripts = _scripts_dir()
    ext = scripts / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
    tags = scripts / "modules" / "_bpy_internal" / "extensions" / "tags.py"

    def run(*args):
        return subprocess.run([sys.executable, str(ext), *args, f"--valid-tags={tags}"],
                              capture_output=True, text=True, timeout=120)
    return run


@pytest.fixture(scope="module")
def built_zip(blender_ext, tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    result = blender_ext("build", "--source-dir", str(ROOT), "--output-dir", str(out))
    assert result.returncode == 0, result.stdout + result.stderr
    zips = list(out.glob("*.zip"))
    assert [z.name for z in zips] == ["depth_pose-0.1.0.zip"], result.stdout
    return zips[0]


def _run_python(code: str, *args, env=None, timeout=180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT.parent)


def test_manifest_validates(blender_ext):
    result = blender_ext("validate", str(ROOT))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Success" in result.stdout


def test_zip_contents(built_zip, blender_ext):
    names = set(zipfile.ZipFile(built_zip).namelist())
    for required in ("blender_manifest.toml", "__init__.py", "props.py", "prefs.py",
                     "blend/__init__.py", "blend/ids.py", "blend/clouds.py", "blend/rig.py",
                     "blend/keys.py", "blend/actions.py", "operators/__init__.py", "operators/import_capture.py",
                     "panels/__init__.py", "panels/capture_panel.py",
                     "core/__init__.py", "core/capture.py", "core/skeleton.py"):
        assert required in names, required
    dev_only = ("tests/", "bench/", "scripts/", ".ci/", ".venv/", ".git/", "dist/", "example/",
                "docs/report/")
    leaked = sorted(n for n in names if n.startswith(dev_only) or "__pycache__" in n
                    or n.endswith((".pyc", ".zip", ".blend1"))
                    or n in ("pyproject.toml", "requirements-dev.txt", ".gitignore"))
    assert not leaked, leaked
    assert blender_ext("validate", str(built_zip)).returncode == 0


_INSTALL_SCRIPT = """
    import json, os, sys
    zip_path, capture_dir = sys.argv[1], sys.argv[2]
    import bpy, addon_utils
    prefs = bpy.context.preferences
    repo = next(r for r in prefs.extensions.repos if r.module == "user_default")
    assert repo.directory.startswith(os.environ["BLENDER_USER_RESOURCES"]), repo.directory
    result = bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo="user_default", enable_on_install=True)
    pkg = "bl_ext.user_default.depth_pose"
    out = {"result": sorted(result), "enabled": pkg in prefs.addons,
           "installed": sorted(os.listdir(os.path.join(repo.directory, "depth_pose"))),
           "scene_prop": hasattr(bpy.types.Scene, "depth_pose")}
    try:
        bpy.ops.depth_pose.import_capture.get_rna_type()
        out["operator"] = True
    except KeyError:
        out["operator"] = False
    bpy.ops.wm.read_homefile(use_empty=True)
    out["poll_without_folder"] = bpy.ops.depth_pose.import_capture.poll()
    bpy.context.scene.depth_pose.capture_dir = capture_dir
    out["import"] = sorted(bpy.ops.depth_pose.import_capture())
    out["objects"] = len([o for o in bpy.data.objects if o.get("depth_pose_role") == "frame"])
    addon_utils.disable(pkg, default_set=True)
    out["disabled"] = pkg not in prefs.addons and not hasattr(bpy.types.Scene, "depth_pose")
    print("RESULT " + json.dumps(out))
"""


@pytest.mark.slow
def test_zip_installs_and_enables_in_fresh_bpy(built_zip, tmp_path):
    pytest.importorskip("bpy")  # only to skip where the wheel is absent; runs in a subprocess
    intr = cap.Intrinsics(width=32, height=24, fx=30.0, fy=30.0, cx=15.5, cy=11.5)
    capture_dir = tmp_path / "capture"
    cap.write_depth_png(capture_dir / "poses" / "depth_0000.png",
                        np.full((intr.height, intr.width), 2.0), intr)
    cap.write_intrinsics(capture_dir / "intrinsics.json", intr)
    user = tmp_path / "blender_user"
    user.mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user))
    proc = _run_python(_INSTALL_SCRIPT, built_zip, capture_dir, env=env)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert proc.returncode == 0 and line, proc.stdout[-3000:] + proc.stderr[-3000:]
    out = json.loads(line[len("RESULT "):])
    assert out["result"] == ["FINISHED"]
    assert out["enabled"] and out["scene_prop"] and out["operator"], out
    assert "tests" not in out["installed"] and "pyproject.toml" not in out["installed"]
    assert {"core", "blend", "operators", "panels"} <= set(out["installed"])
    assert not {"bpy_glue.py", "anim.py"} & set(out["installed"])
    assert out["poll_without_folder"] is False
    assert out["import"] == ["FINISHED"] and out["objects"] == 1
    assert out["disabled"], out


_NO_BPY_SCRIPT = """
    import importlib, importlib.abc, importlib.util, pkgutil, sys
    root, blocked = sys.argv[1], set(sys.argv[2].split(","))

    class BlockBlender(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in blocked:
                raise ImportError(f"{name} imported, but core/ must work without Blender")
            return None

    sys.meta_path.insert(0, BlockBlender())
    for name in blocked:
        sys.modules[name] = None
    for name in [n for n in sys.modules if n == "depth_pose" or n.startswith("depth_pose.")]:
        del sys.modules[name]
    spec = importlib.util.spec_from_file_location(
        "depth_pose", root + "/__init__.py", submodule_search_locations=[root])
    pkg = importlib.util.module_from_spec(spec)
    sys.modules["depth_pose"] = pkg
    spec.loader.exec_module(pkg)
    core = importlib.import_module("depth_pose.core")
    names = sorted(m.name for m in pkgutil.walk_packages(core.__path__, "depth_pose.core."))
    for name in names:
        importlib.import_module(name)
    assert not any(sys.modules.get(b) for b in blocked)
    print("IMPORTED", ",".join(names))
"""


def test_core_imports_without_bpy():
    proc = _run_python(_NO_BPY_SCRIPT, ROOT, ",".join(sorted(BLENDER_MODULES)))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    imported = proc.stdout.split("IMPORTED ", 1)[1].split(",")
    assert {"capture", "skeleton", "errors", "synth.captures", "importers.sources"} \
        <= {n.strip().removeprefix("depth_pose.core.") for n in imported}


def _call_name(node: ast.Call) -> str:
    return getattr(node.func, "attr", getattr(node.func, "id", ""))


def _blender_imports(path: Path) -> list[str]:
    """Blender modules imported anywhere in a file (module level or inside functions)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Call) and _call_name(node) in ("import_module", "__import__") \
                and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            names = [node.args[0].value]
        else:
            continue
        found += [f"{path.name}:{node.lineno} {n}" for n in names
                  if n.split(".")[0] in BLENDER_MODULES]
    return found


def test_no_core_module_imports_bpy():
    files = sorted((ROOT / "core").rglob("*.py"))
    assert files
    offenders = [hit for f in files for hit in _blender_imports(f)]
    assert not offenders, offenders


def test_top_level_init_has_no_module_level_bpy_import():
    tree = ast.parse((ROOT / "__init__.py").read_text(encoding="utf-8"))
    top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert not top, "top-level __init__.py must import submodules inside register() only"


def test_depth_pose_is_this_checkout():
    """conftest makes ``import depth_pose`` this tree, with or without the dev .pth."""
    import depth_pose
    import depth_pose.core.capture

    assert Path(depth_pose.__file__).resolve().parent == ROOT
    assert Path(depth_pose.core.capture.__file__).resolve().parent == ROOT / "core"
