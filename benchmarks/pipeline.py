"""Full-system benchmark: ``chimera run`` against the VIO alone, sequential and threaded.

Usage::

    .venv/bin/python benchmarks/pipeline.py [--scenes room warehouse] [--seeds 0] [--duration 40]
        [--scale 1.0] [--work-dir /tmp/chimera_bench_pipeline] [--euroc PATH ...]
        [--modes sequential threaded] [--no-mapping]

Sequences are synthesized with ``chimera.datasets.generate`` and cached in ``--work-dir`` (a
40 s full-resolution sequence takes minutes to render); any EuRoC-format path can be added with
``--euroc``. Per sequence, in the same run:

* baseline: the VIO alone (the runner as ``chimera vio --sequential`` sets it up) — its ATE and
  real-time factor;
* the full pipeline (VIO → mesher → loop closure + PCM/GNC PGO → TSDF map) in each ``--modes``
  (after one short warm-up run, so numba compilation is not timed).

Printed: keyframes, loops detected / kept by PGO, ATE RMSE of the VIO keyframes and of the PGO
trajectory (target: PGO no worse, better where loops exist), map accuracy and mIoU, real-time
factor on wall and CPU time (target >= 1.5 with mapping on; CPU time is the load-independent
figure on a shared machine), peak RSS and its growth after warm-up (median RSS of the last
quarter of the run minus that of the second: ~0 when memory is flat), and the output rates
(IMU-rate state, local mesh per keyframe, PGO updates, global mesh ~1 Hz). Last, how long the
stage threads take to stop on an abort (Ctrl-C) with a slow stage queued up (target < 1 s).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

from chimera.datasets import generate
from chimera.eval import ate
from chimera.io.euroc import EurocDataset
from chimera.system import ChimeraConfig, StageThreads, run_system
from tables import print_table


def _f(x: Any, fmt: str = ".3f") -> str:
    return "-" if x is None else format(x, fmt)


def sequences(args: argparse.Namespace) -> list[tuple[str, Path]]:
    out = []
    for scene in args.scenes:
        for seed in args.seeds:
            name = f"{scene}_s{seed}_{args.duration:g}s_x{args.scale:g}"
            path = args.work_dir / name
            if not (path / "mav0").is_dir():
                t0 = time.perf_counter()
                generate(path, scene, args.duration, seed, scale=args.scale, overwrite=True)
                print(f"synthesized {path} in {time.perf_counter() - t0:.0f} s")
            out.append((name, path))
    return out + [(Path(p).name, Path(p)) for p in args.euroc]


def vio_baseline(ds: EurocDataset, out: Path) -> dict[str, str]:
    cfg = ChimeraConfig()
    sc = cfg.system
    sc.sequential, sc.mesher, sc.pose_graph, sc.loop_closure, sc.mapping = (
        True, False, False, False, False,
    )  # fmt: skip
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_system(ds, cfg, out)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    dur = res.timing["sequence_duration_s"]
    err = None
    if ds.ground_truth is not None and res.trajectories.vio is not None:
        err = ate(ds.ground_truth.trajectory(), res.trajectories.vio).stats["rmse"]
    return {
        "KFs": str(res.status["keyframes"]), "loops det/kept": "-", "ATE vio": _f(err),
        "ATE pgo": "-", "map RMSE": "-", "mIoU": "-", "RTF wall": _f(dur / wall, ".2f"),
        "RTF cpu": _f(dur / cpu, ".2f"), "peak RSS MB": "-", "RSS growth MB": "-",
    }  # fmt: skip


def pipeline_run(ds: EurocDataset, mode: str, mapping: bool, out: Path) -> tuple[dict, dict]:
    cfg = ChimeraConfig()
    cfg.system.sequential = mode == "sequential"
    cfg.system.mapping = mapping
    res = run_system(ds, cfg, out, evaluate=True)
    t, m = res.timing, res.metrics or {}
    mem = t["memory"]

    def rmse(name: str) -> float | None:
        return m.get(name, {}).get("ate", {}).get("rmse")

    lc = m.get("loop_closure", {})
    row = {
        "KFs": str(t["output_counts"]["keyframe_state"]),
        "loops det/kept": f"{lc.get('detected', '-')}/{lc.get('accepted', '-')}",
        "ATE vio": _f(rmse("vio")),
        "ATE pgo": _f(rmse("pgo")),
        "map RMSE": _f(m.get("map", {}).get("accuracy_rmse")),
        "mIoU": _f(m.get("map", {}).get("miou")),
        "RTF wall": _f(t["real_time_factor"], ".2f"),
        "RTF cpu": _f(t["real_time_factor_cpu"], ".2f"),
        "peak RSS MB": _f(mem["peak_rss_mb"], ".0f"),
        "RSS growth MB": _f(mem["rss_growth_after_warmup_mb"], ".1f"),
    }
    return row, t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenes", nargs="*", default=["room"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--work-dir", type=Path, default=Path("/tmp/chimera_bench_pipeline"))
    ap.add_argument("--euroc", nargs="*", default=[])
    ap.add_argument("--modes", nargs="+", default=["sequential", "threaded"])
    ap.add_argument("--no-mapping", action="store_true")
    args = ap.parse_args()
    rows, stage_rows, rate_rows = [], [], []
    for i, (name, path) in enumerate(sequences(args)):
        ds = EurocDataset.open(path)
        if i == 0:  # compile the numba kernels and load the vocabulary outside the timings
            with tempfile.TemporaryDirectory() as tmp:
                run_system(ds, ChimeraConfig(), Path(tmp), max_frames=60)
        with tempfile.TemporaryDirectory() as tmp:
            baseline = vio_baseline(ds, Path(tmp))
        rows.append({"sequence": name, "run": "VIO only (baseline)", **baseline})
        for mode in args.modes:
            with tempfile.TemporaryDirectory() as tmp:
                row, t = pipeline_run(ds, mode, not args.no_mapping, Path(tmp))
            rows.append({"sequence": name, "run": f"pipeline {mode}", **row})
            for stage, s in t["stages"].items():
                if s.get("count"):
                    stage_rows.append({
                        "sequence": name, "mode": mode, "stage": stage, "count": str(s["count"]),
                        "mean ms": _f(s["mean_ms"], ".1f"), "p95 ms": _f(s["p95_ms"], ".1f"),
                    })  # fmt: skip
            rate_rows.append(
                {"sequence": name, "mode": mode}
                | {k: _f(v, ".2f") for k, v in t["output_rates_hz"].items()}
            )
    print_table("Full pipeline vs VIO alone (ATE RMSE in m, after SE(3) alignment)", rows)
    print_table("Per-stage time (wall ms; threads share 2 cores, so threaded ms include waits)",
                stage_rows)  # fmt: skip
    print_table("Output rates [Hz of sequence time]", rate_rows)
    print_table("Abort latency of the stage threads", [abort_latency()])


class _SlowStage:
    def handle(self, packet: int) -> None:
        time.sleep(0.05)


class _CountingSystem:
    """Duck-typed SlamSystem: every frame a keyframe packet for one slow stage."""

    def __init__(self) -> None:
        self.keyframe_stages = [_SlowStage()]
        self.frames_done = 0

    def track(self, frame: int) -> int:
        return frame

    def complete(self, frame: int) -> tuple[None, int]:
        self.frames_done += 1
        return None, frame


def abort_latency() -> dict[str, str]:
    """Seconds from ``close(abort=True)`` to every stage thread joined, queues full."""
    threads = StageThreads(_CountingSystem(), queue_size=2)  # type: ignore[arg-type]
    for k in range(12):
        threads.put(k)  # type: ignore[arg-type]
    t0 = time.perf_counter()
    threads.close(abort=True)
    return {"queued frames": "12", "abort s (target < 1)": _f(time.perf_counter() - t0, ".3f")}


if __name__ == "__main__":
    main()
