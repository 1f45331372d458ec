"""Where `chimera vio`'s time goes, and what the whole command costs, on full-size datasets.

Usage::

    .venv/bin/python benchmarks/vio_speed.py DATASET [DATASET ...] [--frames 400]
        [--repeats 1] [--skip-steps] [--skip-cli] [--modes sequential thread process]
        [--baseline-rev REV] [--work-dir /tmp/chimera_vio_speed] [--reader N] [--klt N]
    .venv/bin/python benchmarks/vio_speed.py --cli DATASET --output-dir OUT --no-progress \
        --profile PROFILE_DIR      # one run, every thread profiled: PROFILE_DIR/hot_functions.txt

Two tables, each a comparison inside one run:

1. The frontend per step (rectify, KLT, RANSAC, detection, stereo matching, output): CPU time
   of the calling thread per frame, OpenCV on one thread so that every step's work is counted
   where it runs; keyframes and other frames apart, tracks per frame. The IMU rotation prior
   comes from gyro integration with the ground-truth bias. Two configurations fed the same
   frames alternately: the defaults, and a 13 px KLT window (21 % less KLT CPU, not the
   default: threaded runs of the held-out room tracked slightly worse with it).
   (Here "rectify" is the image preparation the command does in its frame-reader thread.)
2. The whole command (``chimera vio DATASET --no-progress``, start to exit), run back to back
   ``--repeats`` times in each ``--modes`` mode: ``sequential`` (the deterministic mode),
   ``thread`` (threaded, the estimation step in a thread), ``process`` (threaded, the
   estimation step in a child process: the default). With ``--baseline-rev`` the code of that
   git revision runs too, alternating with this tree's (old vs new under the same load). Wall
   and CPU seconds (user + sys, children included), real-time factor (sequence length / wall);
   from a trace of each run (``--trace``, wrappers the benchmark installs, no library hook):
   start-up (process start to the first frame tracked, wall, and the CPU time it took), the
   frames (first to last frame tracked), the end (last frame tracked to exit), the CPU of the
   frontend thread, the frame-reader threads and the backend process; the frontend's
   ms/frame from timing.json; keyframe ATE.

``--reader N`` adds the frame reader's decode and rectification per image, ``--klt N`` the KLT
variants of ``KLT_VARIANTS`` against the defaults on the first N frames (CPU, tracks kept or
lost otherwise, position differences).

CPU time is the figure to compare on a loaded machine; wall time and RTF only mean something
on a quiet one.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from tables import print_table  # noqa: E402

#: ``--modes`` names: sequential (deterministic), threaded with the estimation step in a
#: thread, threaded with it in a child process (the default of `chimera vio`)
MODES = {
    "sequential": ["--sequential"],
    "thread": ["--no-backend-process"],
    "process": [],
}


# ---------------------------------------------------------------------------- frontend steps
def _gyro_rotation(f: Any, prev_stamp: int | None, gt: Any, R_BI: np.ndarray) -> np.ndarray | None:
    """The rotation since the previous frame from the gyro (bias from the ground truth where it
    has one), as the VIO hands it to the frontend; None for the first frame."""
    from chimera.core.geometry import integrate_gyro

    if prev_stamp is None:
        return None
    bias = np.zeros(3)
    if gt is not None and gt.gyro_bias is not None:
        j = min(int(np.searchsorted(gt.stamps_ns, f.stamp_ns)), len(gt) - 1)
        bias = gt.gyro_bias[j]
    return integrate_gyro(f.imu_gyro, f.imu_stamps_ns, prev_stamp, bias, R_BI)


def frontend_steps(root: Path, n_frames: int) -> list[dict[str, str]]:
    import cv2

    from chimera.io.euroc import EurocDataset
    from chimera.vio.camera import StereoRig
    from chimera.vio.config import FrontendConfig
    from chimera.vio.frontend import FRONTEND_STEPS, StereoFrontend

    cv2.setNumThreads(1)
    ds = EurocDataset.open(root)
    n = min(n_frames, len(ds))
    rig = StereoRig.from_calibration(ds.cam0, ds.cam1)
    gt, R_BI = ds.ground_truth, ds.imu.T_BS[:3, :3]
    base = FrontendConfig()
    configs = {
        "defaults": base,
        "KLT window 13 px (candidate)": base.model_copy(update={"klt_window": 13}),
    }
    warm = StereoFrontend(rig, base)  # numba kernels load from their cache: not timed
    for i in range(min(2, len(ds))):
        warm.process(ds.frame(i).stamp_ns, ds.frame(i).left, ds.frame(i).right, None)
    fes = {k: StereoFrontend(rig, c) for k, c in configs.items()}
    rec: dict[str, dict[str, list[float]]] = {k: {"cpu": [], "kf": [], "tracks": []} for k in fes}
    prev = None
    for i in range(n):
        f = ds.frame(i)
        left, right = f.left, f.right
        R = _gyro_rotation(f, prev, gt, R_BI)
        prev = f.stamp_ns
        for k, fe in fes.items():
            c0 = time.thread_time()
            out = fe.process(f.stamp_ns, left, right, R)
            r = rec[k]
            r["cpu"].append(1e3 * (time.thread_time() - c0))
            r["kf"].append(out.is_keyframe)
            r["tracks"].append(len(out.landmark_ids))
    rows = []
    for k, fe in fes.items():
        r = rec[k]
        cpu, kf = np.array(r["cpu"][1:]), np.array(r["kf"][1:], bool)  # frame 0: set-up
        row = {"dataset": root.name, "config": k, "frames": str(n), "KFs": str(int(kf.sum()) + 1)}
        row.update({s: f"{fe.clock.ms[s] / n:.2f}" for s in FRONTEND_STEPS})
        row["CPU ms/frame"] = f"{cpu.mean():.2f}"
        row["KF / other"] = f"{cpu[kf].mean():.1f} / {cpu[~kf].mean():.1f}"
        row["tracks/frame"] = f"{np.mean(r['tracks']):.1f}"
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------- KLT variants
#: KLT settings tried against the defaults (``KltTracker`` keyword arguments). Measured
#: 2026-12-17 (tuning room 9301, full size, under load), thread CPU ms a frame: defaults 7.91,
#: 15 / 10 iterations 7.56 / 7.54, epsilon 0.05 / 0.1 px 7.27 / 6.81, a one-level backward
#: pass 6.51 (508 tracks kept or lost differently), 3 pyramid levels instead of 4 6.77, a 13 px
#: window 5.84. None is the default: 3 levels with epsilon 0.05 tracked as well on the tuning
#: seeds but worse on fresh ones (sequential half-size ATE, seeds 87300-87303: 0.64 / 0.39 /
#: 0.63 / 1.24 -> 0.64 / 0.41 / 0.85 / 1.29 cm).
KLT_VARIANTS: dict[str, dict[str, Any]] = {
    "iterations 15": {"iterations": 15},
    "iterations 10": {"iterations": 10},
    "epsilon 0.05": {"epsilon": 0.05},
    "epsilon 0.1": {"epsilon": 0.1},
    "backward 1 level": {"fb_max_level": 0},
    "3 levels": {"max_level": 2},
    "3 levels, epsilon 0.05": {"max_level": 2, "epsilon": 0.05},
    "window 13": {"window": 13},
}


def klt_variants(root: Path, n_frames: int) -> list[dict[str, str]]:
    """Each KLT variant tracks the default frontend's own tracks of every frame (same previous
    image, points and IMU-rotation prediction), in turns: thread CPU per frame (OpenCV on one
    thread), tracks kept or lost otherwise than by the defaults, and the largest position
    differences of the tracks both keep."""
    import cv2

    from chimera.io.euroc import EurocDataset
    from chimera.vio.camera import StereoRig
    from chimera.vio.config import FrontendConfig
    from chimera.vio.feature_tracking import KltTracker, box_means, predict_with_rotation
    from chimera.vio.frontend import StereoFrontend

    cv2.setNumThreads(1)
    ds = EurocDataset.open(root)
    rig = StereoRig.from_calibration(ds.cam0, ds.cam1)
    c = FrontendConfig()
    fe = StereoFrontend(rig, c)
    base = {
        "window": c.klt_window, "max_level": c.klt_max_level, "iterations": c.klt_iterations,
        "epsilon": c.klt_epsilon, "fb_threshold_px": c.klt_fb_threshold_px,
        "fb_max_level": c.klt_fb_max_level,
    }  # fmt: skip
    trackers = {"defaults": KltTracker(**base)}
    trackers.update({k: KltTracker(**{**base, **v}) for k, v in KLT_VARIANTS.items()})
    cpu = dict.fromkeys(trackers, 0.0)
    flips = dict.fromkeys(trackers, 0)
    moved: dict[str, list[np.ndarray]] = {k: [] for k in trackers}
    gt, R_BI = ds.ground_truth, ds.imu.T_BS[:3, :3]
    prev_stamp, prev, n = None, None, 0
    for i in range(min(n_frames, len(ds))):
        f = ds.frame(i)
        R = _gyro_rotation(f, prev_stamp, gt, R_BI)
        prev_stamp = f.stamp_ns
        prep = fe.prepare(f.left)
        pts = fe._tracks.pts.copy()
        if prev is not None and R is not None and len(pts):
            R_cam = rig.R_B_Lrect.T @ R @ rig.R_B_Lrect
            guess = predict_with_rotation(pts, rig.K, R_cam, rig.width, rig.height)
            box_prev = box_means(prev)
            res = {}
            for k, t in trackers.items():
                t.remember(prev, box_prev)
                c0 = time.thread_time()
                res[k] = t.track(prev, prep.left_rect, pts, guess, prep.box)
                cpu[k] += time.thread_time() - c0
            p0, ok0 = res["defaults"]
            for k, (p, ok) in res.items():
                flips[k] += int(np.count_nonzero(ok0 != ok))
                both = ok0 & ok
                moved[k].append(np.abs(p[both] - p0[both]).max(axis=1))
            n += 1
        fe.process(f.stamp_ns, prep, f.right, R)
        prev = prep.left_rect
    rows = []
    for k in trackers:
        d = np.concatenate(moved[k]) if moved[k] else np.zeros(1)
        rows.append({
            "dataset": root.name, "KLT": k, "frames": str(n),
            "CPU ms/frame": f"{1e3 * cpu[k] / max(n, 1):.2f}",
            "tracks kept/lost otherwise": str(flips[k]),
            "moved px p99 / max": f"{np.percentile(d, 99):.3f} / {d.max():.2f}",
        })  # fmt: skip
    return rows


# ---------------------------------------------------------------------------- frame reader
def reader_steps(root: Path, n_images: int, repeats: int = 5) -> list[dict[str, str]]:
    """The frame reader's per-image work, each variant timed on the same images in turns
    (thread CPU, OpenCV on one thread): PNG decoding, and rectification with the fixed-point
    (CV_16SC2, the default) vs float32 remap tables (less CPU, not taken: see
    ``chimera.vio.camera.RECTIFY_MAP_TYPE``), with the rectifications' largest difference."""
    import cv2

    from chimera.io.euroc import EurocDataset
    from chimera.vio.camera import StereoRig

    cv2.setNumThreads(1)
    ds = EurocDataset.open(root)
    rig = StereoRig.from_calibration(ds.cam0, ds.cam1)
    step = max(len(ds) // n_images, 1)
    paths = [ds.frame(i).paths["cam0"] for i in range(0, len(ds), step)][:n_images]
    data = [Path(str(p)).read_bytes() for p in paths]
    w, h = rig.width, rig.height
    imgs = [cv2.imdecode(np.frombuffer(d, np.uint8), cv2.IMREAD_GRAYSCALE) for d in data]
    floats = cv2.initUndistortRectifyMap(
        rig.K_left, rig.dist_left, rig.R1, rig.P1, (w, h), cv2.CV_32FC1
    )
    variants = {
        "decode: OpenCV": lambda i: cv2.imdecode(
            np.frombuffer(data[i], np.uint8), cv2.IMREAD_GRAYSCALE
        ),
        "rectify: CV_16SC2 tables (default)": lambda i: rig.rectify_left(imgs[i]),
        "rectify: float32 tables (candidate)": lambda i: cv2.remap(
            imgs[i], *floats, interpolation=cv2.INTER_LINEAR
        ),
    }
    diff = max(
        int(
            np.abs(
                rig.rectify_left(im).astype(int) - cv2.remap(im, *floats, cv2.INTER_LINEAR)
            ).max()
        )
        for im in imgs
    )
    ms: dict[str, list[float]] = {k: [] for k in variants}
    for f in variants.values():
        f(0)  # warm-up
    for _ in range(repeats):
        for k, f in variants.items():
            c0 = time.thread_time()
            for i in range(len(data)):
                f(i)
            ms[k].append(1e3 * (time.thread_time() - c0) / len(data))
    return [
        {
            "dataset": root.name,
            "step": k,
            "images": str(len(data)),
            "CPU ms/image (median of turns)": f"{np.median(v):.2f}",
            "min": f"{min(v):.2f}",
            "check": "" if k.startswith("decode") else f"max diff {diff} grey",
        }
        for k, v in ms.items()
    ]


# ---------------------------------------------------------------------------- whole command
def run_cli(root: Path, mode_args: list[str], out: Path, src: Path) -> dict[str, str]:
    """One traced ``chimera vio`` run of the code in ``src``: its table row."""
    env = dict(os.environ, PYTHONPATH=str(src))
    trace = out.with_name(out.name + ".trace.json")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--cli", str(root), "--output-dir"]
    cmd += [str(out), "--no-progress", "--overwrite", "--trace", str(trace), *mode_args]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    wall = time.monotonic() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    t = json.loads((out / "timing.json").read_text())
    s = json.loads((out / "status.json").read_text())
    tr = json.loads(trace.read_text())
    marks, threads = tr["marks"], tr["threads_cpu_s"]
    duration = float(t["sequence_duration_s"])
    first, last = marks["first frame tracked"], marks["last frame tracked"]
    child = t["stage_seconds"].get("vio_backend_process_cpu")
    reader = sum(v for k, v in threads.items() if k in ("chimera-imread", "chimera-right-image"))
    return {
        "wall s": f"{wall:.1f}",
        "CPU s": f"{cpu:.1f}",
        "RTF": f"{duration / wall:.2f}",
        # process start to the first frame's tracking done: interpreter, imports, dataset,
        # system, backend process, numba kernels, the first keyframe
        "start s": f"{first[0] - t0:.2f}",
        "start CPU s": f"{first[1]:.2f}",
        "frames s": f"{last[0] - first[0]:.1f}",
        # last frame tracked to exit: the last keyframes, joins, final outputs
        "end s": f"{t0 + wall - last[0]:.2f}",
        "frontend thr CPU s": f"{threads.get('chimera-frontend', float('nan')):.1f}",
        "reader thr CPU s": f"{reader:.1f}",
        "backend proc CPU s": "-" if child is None else f"{child:.1f}",
        "frontend ms/frame": f"{t['frontend_per_frame'].get('mean_ms', float('nan')):.1f}",
        "KFs": str(s["keyframes"]),
        "ATE cm": _ate_cm(root, out),
    }


def _ate_cm(root: Path, out: Path) -> str:
    """Keyframe ATE (SE(3) alignment), as ``chimera eval ate`` scores it; "-" without truth."""
    from chimera.errors import ChimeraError
    from chimera.eval.trajectory_metrics import ate, load_trajectory

    try:
        errors = ate(load_trajectory(root), load_trajectory(out / "trajectory.tum"))
    except ChimeraError:
        return "-"
    return f"{100 * errors.stats['rmse']:.2f}"


def baseline_tree(rev: str, work: Path) -> Path:
    """The ``src`` folder of git revision ``rev`` of this repository, unpacked under ``work``
    (numba's kernel cache lands beside it: the first run of a fresh tree compiles them)."""
    sha = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--short", rev],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    dest = work / f"src-{sha}"
    if not (dest / "src" / "chimera").is_dir():
        dest.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(
            ["git", "-C", str(REPO), "archive", sha, "src"], capture_output=True, check=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest / "src"


def _slug(code: str) -> str:
    return code.replace(" ", "-")


def cli_table(
    roots: list[Path], repeats: int, work: Path, modes: list[str], trees: dict[str, Path]
) -> list[dict[str, str]]:
    """Every (code, mode) pair back to back in each repeat, so that the versions share the
    machine's state; one warm-up run per tree first (numba's cache, the page cache)."""
    rows: list[dict[str, str]] = []
    for code, src in trees.items():
        run_cli(roots[0], MODES["process"], work / f"warmup-{_slug(code)}", src)
    for root in roots:
        for rep in range(repeats):
            for mode in modes:
                for code, src in trees.items():
                    row = {"dataset": root.name, "code": code, "mode": mode, "run": str(rep + 1)}
                    out = work / f"{root.name}-{_slug(code)}-{mode}-{rep}"
                    row.update(run_cli(root, MODES[mode], out, src))
                    rows.append(row)
                    print(f"  {root.name} {code} {mode} run {rep + 1}: {row['wall s']} s wall, "
                          f"{row['CPU s']} s CPU", flush=True)  # fmt: skip
    return rows


def _install_trace(path: Path) -> None:
    """Record when the command reaches each phase (monotonic clock, shared by all processes,
    and this process's CPU time then) and each thread's CPU time; written to ``path`` at exit.
    Wraps the functions it times, so any version of the code under ``PYTHONPATH`` can be traced.
    """
    import atexit
    import threading

    marks: dict[str, tuple[float, float]] = {}
    threads: dict[str, float] = {}
    names: dict[int, str] = {}

    def mark(name: str) -> None:
        marks[name] = (time.monotonic(), time.process_time())

    mark("interpreter ready")
    import gc

    gc_s = [0.0, 0.0, 0.0]  # thread CPU in the collector, per generation
    gc_t = [0.0]

    def on_gc(phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            gc_t[0] = time.thread_time()
        else:
            gc_s[info["generation"]] += time.thread_time() - gc_t[0]

    gc.callbacks.append(on_gc)
    run = threading.Thread.run

    def traced_run(self: threading.Thread) -> None:
        names[threading.get_native_id()] = self.name
        try:
            run(self)
        finally:
            key = self.name.rstrip("_0123456789")
            threads[key] = threads.get(key, 0.0) + time.thread_time()

    threading.Thread.run = traced_run  # type: ignore[method-assign]

    def wrap(owner: Any, attr: str, before: str | None, after: str | None, once: bool) -> None:
        fn = getattr(owner, attr)

        def wrapper(*a: Any, **k: Any) -> Any:
            if before is not None and not (once and before in marks):
                mark(before)
            out = fn(*a, **k)
            if after is not None and not (once and after in marks):
                mark(after)
            return out

        setattr(owner, attr, wrapper)

    def on_runner(runner: Any) -> None:
        wrap(runner, "run_system", "run_system", "outputs written", True)
        wrap(runner.SlamSystem, "__init__", None, "system built", True)
        wrap(runner.SlamSystem, "finish", "threads joined", "finished", True)

    def on_stages(stages: Any) -> None:
        wrap(stages.VioStage, "track", None, "first frame tracked", True)
        wrap(stages.VioStage, "track", None, "last frame tracked", False)

    def imports_done() -> None:
        from chimera.io.euroc import EurocDataset

        mark("imports done")  # the command line's modules (the system's come later)
        wrap(EurocDataset, "open", None, "dataset open", True)
        _after_import({"chimera.system.runner": on_runner, "chimera.system.stages": on_stages})

    def dump() -> None:
        mark("exit")
        main = threading.main_thread()
        threads["main"] = time.thread_time()
        names[main.native_id or 0] = "main"
        native = 0.0
        tick = os.sysconf("SC_CLK_TCK")
        for tid in os.listdir("/proc/self/task"):
            if int(tid) in names:
                continue
            with open(f"/proc/self/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            native += (int(fields[11]) + int(fields[12])) / tick
        threads["native (OpenCV pool...)"] = native
        path.write_text(json.dumps({"marks": marks, "threads_cpu_s": threads, "gc_cpu_s": gc_s}))

    atexit.register(dump)
    _TRACE_HOOKS.append(imports_done)


_TRACE_HOOKS: list[Any] = []


def _after_import(hooks: dict[str, Any]) -> None:
    """Call ``hooks[name](module)`` once module ``name`` has run, without importing it here: a
    command may import its heavy modules late on purpose (``chimera vio`` decodes images
    meanwhile), and the trace must not move that import."""
    import importlib.abc
    import importlib.util

    for name in [n for n in hooks if n in sys.modules]:
        hooks.pop(name)(sys.modules[name])

    class Finder(importlib.abc.MetaPathFinder):
        def find_spec(self, name: str, path: Any, target: Any = None) -> Any:
            if name not in hooks:
                return None
            sys.meta_path.remove(self)
            try:
                spec = importlib.util.find_spec(name)
            finally:
                sys.meta_path.insert(0, self)
            if spec is None or spec.loader is None:
                return spec
            hook, exec_module = hooks.pop(name), spec.loader.exec_module

            def exec_and_hook(module: Any) -> None:
                exec_module(module)
                hook(module)

            spec.loader.exec_module = exec_and_hook  # type: ignore[method-assign]
            return spec

    sys.meta_path.insert(0, Finder())


def _install_profile(folder: Path, top: int = 30) -> None:
    """Every Python thread of the run (and the main one) under its own cProfile on the
    thread's CPU clock (a loaded machine's waiting is not counted); at exit ``folder`` gets
    ``<thread>.prof`` and ``hot_functions.txt`` (each thread's top functions by own time).
    The profiler's own cost inflates Python-heavy code (numba's start-up most), not C calls."""
    import atexit
    import cProfile
    import io
    import pstats
    import threading

    folder.mkdir(parents=True, exist_ok=True)
    profiles: list[tuple[str, cProfile.Profile]] = []
    run = threading.Thread.run

    def profiled_run(self: threading.Thread) -> None:
        prof = cProfile.Profile(time.thread_time)
        profiles.append((self.name.rstrip("_0123456789"), prof))
        prof.enable()
        try:
            run(self)
        finally:
            prof.disable()

    threading.Thread.run = profiled_run  # type: ignore[method-assign]
    main_prof = cProfile.Profile(time.thread_time)
    profiles.append(("main", main_prof))

    def dump() -> None:
        main_prof.disable()
        text = io.StringIO()
        seen: dict[str, int] = {}
        for name, prof in profiles:
            k = seen.get(name, 0)
            seen[name] = k + 1
            key = name if k == 0 else f"{name}-{k}"
            prof.dump_stats(folder / f"{key}.prof")
            stats = pstats.Stats(prof, stream=text)
            total = float(getattr(stats, "total_tt", 0.0))  # not in the type stubs
            text.write(f"\n==== thread {key}: {total:.2f} s CPU (profiled)\n")
            stats.sort_stats("tottime").print_stats(top)
        (folder / "hot_functions.txt").write_text(text.getvalue())

    atexit.register(dump)
    main_prof.enable()


def _cli_entry(argv: list[str]) -> int:
    """``chimera vio`` itself; ``--no-backend-process`` keeps the estimation step in a thread
    (for the comparison only: the stage threads' switch is not a user option); ``--trace
    FILE``: phase times and thread CPU (:func:`_install_trace`); ``--profile DIR``: each
    thread's hot functions (:func:`_install_profile`)."""
    if "--trace" in argv:
        i = argv.index("--trace")
        _install_trace(Path(argv[i + 1]))
        del argv[i : i + 2]
    if "--profile" in argv:
        i = argv.index("--profile")
        _install_profile(Path(argv[i + 1]))
        del argv[i : i + 2]
    if "--no-backend-process" in argv:
        argv.remove("--no-backend-process")
        from functools import partial

        from chimera.system import runner

        runner.StageThreads = partial(runner.StageThreads, vio_process=False)  # type: ignore[misc,assignment]
    from chimera.cli import main

    for hook in _TRACE_HOOKS:
        hook()
    main(["vio", *argv])
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "--cli":
        return _cli_entry(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("datasets", type=Path, nargs="+")
    ap.add_argument("--frames", type=int, default=400, help="frames for the per-step table")
    ap.add_argument("--repeats", type=int, default=1, help="back-to-back runs per mode")
    ap.add_argument("--skip-steps", action="store_true")
    ap.add_argument("--skip-cli", action="store_true")
    ap.add_argument(
        "--reader", type=int, default=0, metavar="N", help="also the frame-reader table, N images"
    )
    ap.add_argument(
        "--klt", type=int, default=0, metavar="N", help="also the KLT-variants table, N frames"
    )
    ap.add_argument("--work-dir", type=Path, default=Path("/tmp/chimera_vio_speed"))
    ap.add_argument(
        "--modes", nargs="+", choices=list(MODES), default=list(MODES), help="CLI table modes"
    )
    ap.add_argument(
        "--baseline-rev",
        help="also run this git revision's code (e.g. 9a5f1b1), back to back with this tree's",
    )
    args = ap.parse_args(argv)
    if not args.skip_steps:
        rows = [r for root in args.datasets for r in frontend_steps(root, args.frames)]
        print_table("Frontend per step: thread CPU ms per frame (OpenCV on one thread)", rows)
    if args.klt:
        rows = [r for root in args.datasets for r in klt_variants(root, args.klt)]
        print_table("KLT variants on the default frontend's tracks (OpenCV on one thread)", rows)
    if args.reader:
        rows = [r for root in args.datasets for r in reader_steps(root, args.reader)]
        print_table("Frame reader per image: thread CPU ms (OpenCV on one thread)", rows)
    if not args.skip_cli:
        args.work_dir.mkdir(parents=True, exist_ok=True)
        trees = {"this tree": REPO / "src"}
        if args.baseline_rev:
            trees = {args.baseline_rev: baseline_tree(args.baseline_rev, args.work_dir), **trees}
        rows = cli_table(args.datasets, args.repeats, args.work_dir, args.modes, trees)
        print_table(f"`chimera vio DATASET` start to exit, {os.cpu_count()} cores", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
