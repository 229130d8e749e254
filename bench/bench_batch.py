"""Batch and long-sequence numbers (issue 14): peak memory of ``fit`` against the number
of pose frames, the cost of rewriting results.json per frame, and frames per second of
``batch`` with 1 and 2 processes.

    PYTHONPATH=<src> .venv/bin/python bench/bench_batch.py --memory [--frames 50 200 900]
    PYTHONPATH=<src> .venv/bin/python bench/bench_batch.py --results-cost
    PYTHONPATH=<src> .venv/bin/python bench/bench_batch.py --fps [--captures 4 --frames 10]
    PYTHONPATH=<src> .venv/bin/python bench/bench_batch.py --retained [--frames 50 300] [--tree DIR]

Data: one small synthetic capture (core/synth, seed 11, 4 pose frames, default room,
Kinect v2) whose pose frames are copied under new numbers up to N frames; the rig is
that capture's true body and weights written as a rig folder (``fit --rig``), so the
numbers are the pose fit's alone, no reconstruction. Nothing here is calibrated.
Each measured run is its own child process; peak RSS is that child's ru_maxrss
(os.wait4). The machine's 2 cores are shared: seconds are noisy.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def _src_dir(tmp: Path) -> Path:
    """A folder whose depth_pose is this checkout (for PYTHONPATH of the children)."""
    src = tmp / "src"
    if not src.exists():
        src.mkdir()
        (src / "depth_pose").symlink_to(HERE, target_is_directory=True)
    return src


def make_source(tmp: Path, poses: int = 4) -> tuple[Path, Path]:
    """(capture, rig folder) of a small synthetic capture and its true body."""
    import scipy.sparse as sp

    from depth_pose.core import rigfolder, synth
    from depth_pose.core.rig import Rig

    cap, truth_dir = synth.write_synthetic_capture(tmp / "cap", seed=11, turntable_frames=1,
                                                   pose_frames=poses)
    truth = synth.read_truth(truth_dir)
    rig = Rig(rest_vertices=truth.rest_vertices, faces=truth.faces,
              rest_joints=truth.rest_joints, weights=sp.csr_matrix(truth.weights))
    rigfolder.write_rig_folder(tmp / "rig", rig, rigfolder.CAMERA_UP, rigfolder.CAMERA_FRONT)
    return cap, tmp / "rig"


def lengthen(capture: Path, frames: int, out: Path) -> Path:
    """A copy of capture whose poses/ cycles its frames up to ``frames`` (hard links)."""
    src = sorted((capture / "poses").glob("depth_*.png"))
    (out / "poses").mkdir(parents=True)
    shutil.copy(capture / "intrinsics.json", out / "intrinsics.json")
    for k in range(frames):
        s = src[k % len(src)]
        skel = s.with_name(s.name.replace("depth_", "skeleton_").replace(".png", ".json"))
        for a, b in ((s, f"depth_{k:04d}.png"), (skel, f"skeleton_{k:04d}.json")):
            if a.is_file():
                try:
                    os.link(a, out / "poses" / b)
                except OSError:
                    shutil.copy(a, out / "poses" / b)
    return out


def _vm_rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def run_child(argv: list[str], env: dict, samples: list | None = None
              ) -> tuple[int, float, float, str]:
    """(exit code, seconds, peak RSS MiB, last stdout line) of one child process;
    ``samples`` gets (seconds, current RSS MiB) every 0.5 s while it runs."""
    import threading

    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    stop = threading.Event()

    def sample():
        while not stop.wait(0.5):
            rss = _vm_rss_mib(proc.pid)
            if rss is not None and samples is not None:
                samples.append((time.perf_counter() - t0, rss))
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    out_lines = []
    for line in proc.stdout:
        out_lines.append(line.rstrip())
    stop.set()
    th.join()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    seconds = time.perf_counter() - t0
    rss_mib = usage.ru_maxrss / 1024.0             # Linux: kilobytes
    return proc.returncode, seconds, rss_mib, (out_lines[-1] if out_lines else "")


def bench_memory(tmp: Path, counts, max_iterations: int, smooth: float = 0.0) -> None:
    cap, rig = make_source(tmp)
    env = dict(os.environ, PYTHONPATH=str(_src_dir(tmp)))
    extra = ["--smooth", str(smooth)] if smooth else []
    print(f"fit --rig --no-scene --max-iterations {max_iterations} {' '.join(extra)}, one "
          "child per run")
    print("highest RSS (VmRSS, sampled every 0.5 s) up to 25/50/75/100% of the run's time")
    print(f"{'frames':>7} {'peak RSS MiB':>13} {'RSS 25/50/75/100% MiB':>24} {'seconds':>8} "
          f"{'s/frame':>8} {'results.json KiB':>17} {'fit_state KiB':>14}  exit")
    for n in counts:
        capture = lengthen(cap, n, tmp / f"long{n}")
        out = tmp / f"out{n}"
        samples = []
        code, sec, rss, last = run_child(
            [sys.executable, "-m", "depth_pose", "fit", str(capture), "--out", str(out),
             "--rig", str(rig), "--no-scene", "--quiet", "--max-iterations",
             str(max_iterations), *extra], env, samples)
        res_kib = (out / "results.json").stat().st_size / 1024
        st_kib = (out / "fit_state.json").stat().st_size / 1024
        curve = "/".join(f"{max([r for t, r in samples if t <= q * sec] or [0]):.0f}"
                         for q in (0.25, 0.5, 0.75, 1.0))
        print(f"{n:7d} {rss:13.1f} {curve:>24} {sec:8.1f} {sec / n:8.3f} {res_kib:17.0f} "
              f"{st_kib:14.0f}  {code}  ({last})", flush=True)
        shutil.rmtree(out / "completed", ignore_errors=True)     # disk: ~0.8 MB per frame


_RETAINED_CHILD = """
import gc, sys, tracemalloc
from pathlib import Path
from depth_pose.core import pipeline
from depth_pose.core.fit import FitSettings
cap, rig, out, iters = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]), int(sys.argv[4])
settings = pipeline.PipelineSettings(fit=FitSettings(max_iterations=iters), write_completed=False)
tracemalloc.start()
report = pipeline.run_pipeline(cap, out, settings, rig_dir=rig)
gc.collect()
current, peak = tracemalloc.get_traced_memory()
print(f"{current / 2**20:.3f} {peak / 2**20:.3f} {report.fitted}")
"""


def bench_retained(tmp: Path, counts, max_iterations: int, tree: Path | None = None) -> None:
    """Python memory (tracemalloc) a fit still holds when its sequence is done (the
    report's fits included) and its peak, against the number of frames: what grows with
    the frames. ``tree``: another checkout to measure (e.g. the commit before)."""
    cap, rig = make_source(tmp)
    src = _src_dir(tmp) if tree is None else tmp / "src_other"
    if tree is not None and not src.exists():
        src.mkdir()
        (src / "depth_pose").symlink_to(tree, target_is_directory=True)
    env = dict(os.environ, PYTHONPATH=str(src))
    print(f"run_pipeline --rig, max_iterations {max_iterations}, no completed meshes; "
          f"tree {tree or HERE}")
    print(f"{'frames':>7} {'held after MiB':>15} {'per frame kB':>13} {'traced peak MiB':>16}")
    for n in counts:
        capture = lengthen(cap, n, tmp / f"ret{n}")
        out = tmp / f"retout{n}"
        shutil.rmtree(out, ignore_errors=True)
        p = subprocess.run([sys.executable, "-c", _RETAINED_CHILD, str(capture), str(rig),
                            str(out), str(max_iterations)], env=env, capture_output=True,
                           text=True)
        if p.returncode:
            print(p.stderr[-2000:])
            continue
        held, peak, fitted = p.stdout.split()[-3:]
        print(f"{n:7d} {float(held):15.2f} {float(held) * 1024 / n:13.2f} {float(peak):16.2f}"
              f"  ({fitted} fitted)", flush=True)
        shutil.rmtree(tmp / f"ret{n}", ignore_errors=True)


def bench_results_cost(counts=(50, 200, 900)) -> None:
    """Seconds spent writing results.json + fit_state.json per frame as the run grows
    (ResultsFolder.add_frame and FitState.add with realistic entries, no fitting)."""
    import numpy as np

    from depth_pose.core import skeleton as sk
    from depth_pose.core.results import FitState, FrameResult, ResultsFolder

    rng = np.random.default_rng(0)
    print(f"{'frames':>7} {'ms/frame first 10':>18} {'ms/frame last 10':>17} {'total s':>8}")
    for n in counts:
        with tempfile.TemporaryDirectory() as d:
            folder = ResultsFolder(Path(d) / "out")
            state = FitState(Path(d) / "out", {"x": 1})
            times = []
            for k in range(n):
                j = rng.normal(size=(18, 3))
                r = FrameResult(frame=k, depth=f"poses/depth_{k:04d}.png", joints=j,
                                init_joints=j, rmse_init_m=0.02, rmse_m=0.01, iterations=30,
                                converged=True, seconds=0.5, notes=("started from the tracker",),
                                energies_m2=tuple(rng.random(31) * 1e-4))
                pose = sk.Pose(np.tile(np.eye(3), (18, 1, 1)), rng.normal(size=3))
                t0 = time.perf_counter()
                state.add(k, pose)
                folder.add_frame(r)
                times.append(time.perf_counter() - t0)
            print(f"{n:7d} {1000 * np.mean(times[:10]):18.1f} {1000 * np.mean(times[-10:]):17.1f} "
                  f"{sum(times):8.1f}", flush=True)


def bench_fps(tmp: Path, captures: int, frames: int, max_iterations: int | None) -> None:
    cap, rig = make_source(tmp)
    root = tmp / "root"
    for c in range(captures):
        lengthen(cap, frames, root / f"c{c}")
    env = dict(os.environ, PYTHONPATH=str(_src_dir(tmp)))
    extra = ["--max-iterations", str(max_iterations)] if max_iterations else []
    print(f"batch of {captures} captures x {frames} pose frames, --rig"
          + (f", --max-iterations {max_iterations}" if extra else ""))
    print(f"{'jobs':>5} {'seconds':>8} {'frames/s':>9} {'peak RSS MiB (batch process)':>29}  exit")
    for jobs in (1, 2):
        out = tmp / f"bout{jobs}"
        t0 = time.perf_counter()
        code, sec, rss, last = run_child(
            [sys.executable, "-m", "depth_pose", "batch", str(root), "--out", str(out),
             "--rig", str(rig), "--jobs", str(jobs), "--quiet", *extra], env)
        print(f"{jobs:5d} {sec:8.1f} {captures * frames / sec:9.2f} {rss:29.1f}  {code}",
              flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--memory", action="store_true")
    ap.add_argument("--results-cost", action="store_true")
    ap.add_argument("--fps", action="store_true")
    ap.add_argument("--frames", type=int, nargs="*", default=None)
    ap.add_argument("--captures", type=int, default=4)
    ap.add_argument("--max-iterations", type=int, default=None)
    ap.add_argument("--smooth", type=float, default=0.0, help="--memory: fit --smooth FRAMES")
    ap.add_argument("--keep", type=Path, default=None, help="work folder to keep")
    ap.add_argument("--retained", action="store_true",
                    help="Python memory a fit holds after its sequence (tracemalloc)")
    ap.add_argument("--tree", type=Path, default=None,
                    help="--retained: measure this checkout instead (e.g. an older commit)")
    args = ap.parse_args()
    tmp = args.keep or Path(tempfile.mkdtemp(prefix="bench_batch_"))
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        if args.memory:
            bench_memory(tmp, args.frames or [50, 200, 900], args.max_iterations or 5,
                         args.smooth)
        if args.retained:
            bench_retained(tmp, args.frames or [50, 300], args.max_iterations or 1, args.tree)
        if args.results_cost:
            bench_results_cost(tuple(args.frames or (50, 200, 900)))
        if args.fps:
            bench_fps(tmp / "fps", args.captures, (args.frames or [10])[0], args.max_iterations)
    finally:
        if args.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
