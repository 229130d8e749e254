"""Test set-up: isolated Blender user folder, ``depth_pose`` importable, add-on fixtures.

* ``BLENDER_USER_RESOURCES`` points at a fresh temp dir before anything can import bpy,
  so tests never read or write the real ``~/.config/blender``.
* ``import depth_pose`` resolves to THIS checkout (loaded from the repo root when the
  dev .pth is absent or points at another checkout). Core tests need nothing else.
* bpy is imported only by the ``bpy`` fixture, so core-only runs never pay for it.
* ``addon``: the extension enabled as ``bl_ext.pytest_repo.depth_pose`` from a temporary
  USER repository holding a symlink to the repo root (BLENDER_NOTES.md section 2.1).
* ``scene``: an empty file per test (read_homefile keeps the extension enabled).
"""
from __future__ import annotations

import atexit
import importlib
import importlib.util
import os
import shutil
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
ADDON_ID = tomllib.loads((ROOT / "blender_manifest.toml").read_text(encoding="utf-8"))["id"]
REPO_MODULE = "pytest_repo"

#: bpy wheels whose C exit handlers fail after all tests passed once Rigify was used:
#: 4.2 segfaults (a SpaceType destructor frees Rigify's Python panel classes after Python
#: is finalised; disabling Rigify first does not help), 4.5 hangs after rigify_generate
#: (a delayed-close thread's state destroyed while the thread waits on it). Seen with
#: 4.2.23 and 4.5.15; 4.4.0 and 5.0.1 exit cleanly. The test process then ends with
#: pytest's status, after the other exit handlers (this one is registered first, so atexit
#: runs it last) and before the C ones. Only the bpy module was run here, not Blender.
_EXIT_BEFORE_BPY_TEARDOWN = (((4, 2, 0), (4, 3, 0)), ((4, 5, 0), (4, 6, 0)))
_EXIT_STATUS: list[int] = []


def _exit_before_bpy_teardown() -> None:
    bpy_mod = sys.modules.get("bpy")
    if not _EXIT_STATUS or bpy_mod is None or "rigify" not in sys.modules:
        return
    if any(lo <= tuple(bpy_mod.app.version) < hi for lo, hi in _EXIT_BEFORE_BPY_TEARDOWN):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT_STATUS[0])


def pytest_sessionfinish(session, exitstatus):
    _EXIT_STATUS[:] = [int(exitstatus)]


atexit.register(_exit_before_bpy_teardown)

if "bpy" not in sys.modules:
    _USER = tempfile.mkdtemp(prefix="depth_pose_bl_user_")
    os.environ["BLENDER_USER_RESOURCES"] = _USER
    atexit.register(shutil.rmtree, _USER, ignore_errors=True)


def load_source_package(name: str = ADDON_ID):
    """Import the repo root as package ``name`` (no bpy needed), whatever the checkout is called."""
    mod = sys.modules.get(name)
    if mod is not None and getattr(mod, "__file__", None) \
            and Path(mod.__file__).resolve().parent == ROOT:
        return mod
    spec = importlib.util.find_spec(name) if mod is None else None
    if spec is not None and spec.origin and Path(spec.origin).resolve().parent == ROOT:
        return importlib.import_module(name)
    for key in [k for k in sys.modules if k == name or k.startswith(name + ".")]:
        del sys.modules[key]  # another checkout's copy
    spec = importlib.util.spec_from_file_location(name, ROOT / "__init__.py",
                                                  submodule_search_locations=[str(ROOT)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


load_source_package()


@pytest.fixture(scope="session")
def core():
    return importlib.import_module(f"{ADDON_ID}.core")


@pytest.fixture(scope="session")
def bpy():
    return pytest.importorskip("bpy")


@pytest.fixture(scope="session")
def addon(bpy, tmp_path_factory):
    """The enabled extension module (``bl_ext.pytest_repo.depth_pose``)."""
    import addon_utils

    repo_dir = tmp_path_factory.mktemp("bl_repo")
    link = repo_dir / ADDON_ID
    try:
        link.symlink_to(ROOT, target_is_directory=True)
    except OSError:  # no symlinks (Windows without developer mode): copy the sources
        shutil.copytree(ROOT, link, ignore=shutil.ignore_patterns(
            ".git", ".venv", "__pycache__", "dist", "example", "tests"))
    repos = bpy.context.preferences.extensions.repos
    repo = repos.new(name="pytest", module=REPO_MODULE, custom_directory=str(repo_dir),
                     source='USER')
    pkg = f"bl_ext.{REPO_MODULE}.{ADDON_ID}"
    addon_utils.extensions_refresh(ensure_wheels=True, addon_modules_pending=[pkg])
    errors = []
    mod = addon_utils.enable(pkg, default_set=True, handle_error=errors.append)
    if errors or mod is None:
        repos.remove(repo)
        raise RuntimeError(f"enabling {pkg} failed: {errors}")
    yield mod
    repos.remove(repo)  # bl_pkg disables (unregisters) the repo's extensions on removal
    assert not hasattr(bpy.types.Scene, "depth_pose"), "extension still registered"


@pytest.fixture
def scene(bpy, addon):
    """A fresh empty scene; NOT read_factory_settings, which disables extensions."""
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene


# ---- a small rig for the Blender-side rig, animation and CLI tests ----------------------

RIG_FLOOR = (np.array([0.03, -0.97, 0.2]), 1.05)   # camera tilted down a little, 1 m up
RIG_OFFSET = np.array([0.05, 1.0, 2.6])            # feet near the floor, 2.6 m away


@pytest.fixture(scope="session")
def small_rig():
    """The synthetic body, coarse (~3000 vertices, 0.1 s), facing the camera, with its
    own weights, as a core Rig in camera space."""
    import scipy.sparse as sp

    from depth_pose.core.synth import body as sb
    from depth_pose.core.rig import Rig

    body = sb.make_body(sb.BodyParams(), voxel=0.015, target_vertices=3000)
    to_cam = sb.BODY_TO_CAMERA
    return Rig(rest_vertices=body.vertices @ to_cam.T + RIG_OFFSET, faces=body.faces,
               rest_joints=body.joints @ to_cam.T + RIG_OFFSET,
               weights=sp.csr_matrix(body.weights))


@pytest.fixture(scope="session")
def transform():
    """The camera-to-world transform the rig tests use (a floor plane is known)."""
    from depth_pose.core import world

    return world.camera_to_world(RIG_FLOOR)


@pytest.fixture
def blend(addon):
    """The enabled extension's Blender-side package (``blend.rig``, ``blend.keys``, ...)."""
    return importlib.import_module(addon.__name__ + ".blend")


@pytest.fixture
def built(bpy, scene, blend, small_rig, transform):
    """``small_rig`` built in a fresh scene: blend.rig.RigObjects(armature, body)."""
    return blend.rig.build_rig(bpy.context, small_rig, transform)


def _random_pose(rng, max_deg=50.0):
    from depth_pose.core import armature as am
    from depth_pose.core import skeleton as sk

    axis = rng.normal(size=(sk.NUM_JOINTS, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.radians(rng.uniform(-max_deg, max_deg, sk.NUM_JOINTS))
    q = np.column_stack((np.cos(angle / 2), axis * np.sin(angle / 2)[:, None]))
    return sk.Pose(am.matrices_from_quaternions(q), rng.normal(scale=0.15, size=3))


@pytest.fixture(scope="session")
def random_pose():
    """random_pose(rng, max_deg=50) -> a core Pose with random local rotations."""
    return _random_pose


# ---- a small synthetic capture with ground truth (core/synth.py), for any core test ------

SYNTH_SEED = 7
SYNTH_TURNTABLE = 16       # enough views for reconstruct_body (22.5 degrees apart)
SYNTH_POSES = 10


@pytest.fixture(scope="session")
def synth_capture(tmp_path_factory):
    """(capture folder, truth folder) of a small synthetic capture: seed 7, 16 turntable
    + 10 pose frames (about 10 s to write)."""
    from depth_pose.core import synth

    root = tmp_path_factory.mktemp("synth")
    return synth.write_synthetic_capture(root / "cap", seed=SYNTH_SEED,
                                         turntable_frames=SYNTH_TURNTABLE,
                                         pose_frames=SYNTH_POSES)


#: A held-out library body (tests/data/bodies: never used to calibrate any constant),
#: the subject of the end-to-end tests: its joints are real anatomy's.
LIBRARY_BODY = Path(__file__).parent / "data" / "bodies" / "dev_teen.npz"
LIBRARY_TURNTABLE = 16
LIBRARY_POSES = 7          # the body's 7 poses besides the standard one


@pytest.fixture(scope="session")
def library_capture(tmp_path_factory):
    """(capture folder, truth folder) of a synthetic capture of the held-out library body
    dev_teen: 16 turntable + 7 pose frames in the default room, Kinect v2 (about 10 s)."""
    from depth_pose.core import synth

    root = tmp_path_factory.mktemp("library")
    return synth.write_synthetic_capture(root / "cap", seed=SYNTH_SEED, body=LIBRARY_BODY,
                                         turntable_frames=LIBRARY_TURNTABLE,
                                         pose_frames=LIBRARY_POSES)


@pytest.fixture(scope="session")
def library_truth(library_capture):
    """synth.Truth of ``library_capture``."""
    from depth_pose.core import synth

    return synth.read_truth(library_capture[1])


@pytest.fixture(scope="session")
def synth_truth(synth_capture):
    """synth.Truth of ``synth_capture`` (true mesh, weights, joints, poses; metres)."""
    from depth_pose.core import synth

    return synth.read_truth(synth_capture[1])


# ---- the small captures several test files share (written once per session; a test that
# breaks or edits one works on its own copy) ------------------------------------------------

#: The command line's small capture: the synthetic body, seed 11, one turntable frame and
#: three pose frames (about 3 s to write), fitted with its true rig (no reconstruction).
SMALL_SEED = 11
SMALL_POSES = 3


def make_rig_folder(truth_dir: Path, out: Path) -> Path:
    """A synthetic capture's true body and weights as a rig folder (rig.json, ...)."""
    import scipy.sparse as sp

    from depth_pose.core import rigfolder, synth
    from depth_pose.core.rig import Rig

    truth = synth.read_truth(truth_dir)
    rig = Rig(rest_vertices=truth.rest_vertices, faces=truth.faces,
              rest_joints=truth.rest_joints, weights=sp.csr_matrix(truth.weights))
    rigfolder.write_rig_folder(out, rig, rigfolder.CAMERA_UP, rigfolder.CAMERA_FRONT)
    return out


@pytest.fixture(scope="session")
def small_capture(tmp_path_factory):
    """(capture folder, truth folder, rig folder) of the small capture (SMALL_SEED,
    1 turntable + SMALL_POSES pose frames) and its true rig; read only."""
    from depth_pose.core import synth

    root = tmp_path_factory.mktemp("small")
    cap, truth = synth.write_synthetic_capture(root / "cap", seed=SMALL_SEED,
                                               turntable_frames=1, pose_frames=SMALL_POSES)
    return cap, truth, make_rig_folder(truth, root / "rig")


#: The inspection and report captures: seed 5, 16 turntable + 3 pose frames (about 5 s).
FRAMES_SEED = 5


@pytest.fixture(scope="session")
def three_frames(tmp_path_factory):
    """(capture folder, truth folder) of a small capture that inspect and evaluate each
    copy and then break one pose frame of; read only."""
    from depth_pose.core import synth

    root = tmp_path_factory.mktemp("three_frames")
    return synth.write_synthetic_capture(root / "cap", seed=FRAMES_SEED, turntable_frames=16,
                                         pose_frames=3)
