"""Full-system benchmark: per-stage cost, CPU and wall time, real-time factor and output lag of
``chimera run`` on scenes of different texture density and loopiness, on 1 and 2 cores,
threaded and sequential, against the VIO alone in the same run.

Usage::

    .venv/bin/python benchmarks/pipeline.py [--sequences room_dense warehouse room_loopy]
        [--cores 1 2] [--modes vio sequential threaded command] [--scale 1.0]
        [--work-dir /tmp/chimera_bench_pipeline] [--euroc PATH ...] [--markdown FILE]
    .venv/bin/python benchmarks/pipeline.py --quick   # room_dense + warehouse, 2 cores

Each sequence is synthesized once with ``chimera.datasets.generate`` (fresh seeds the budgets
were not tuned on; cached in ``--work-dir``). Every (sequence, cores, mode) runs in a child
process pinned to that many cores (``os.sched_setaffinity`` before anything heavy is imported,
so thread pools size themselves to it), after a 60-frame warm-up in the same process (numba
compilation and the vocabulary load are not timed). ``vio``: the VIO alone (``chimera vio``'s
stages), the baseline; ``sequential`` / ``threaded``: every stage, evaluated afterwards
(the evaluation's own time is reported apart from the run's); ``command``: ``chimera run
DATASET`` itself in a pinned child, timed from its start to its exit, no warm-up (RTF command:
sequence seconds per second of the whole command up to its outputs, the evaluation apart).

Printed (and written as Markdown with ``--markdown``, the README's speed table): real-time
factor on wall and CPU time, wall and CPU seconds, evaluation seconds, keyframes, loops
detected / kept, ATE of VIO and PGO, map RMSE and mIoU, the worst output lag behind the data
clock, keyframes the stages skipped when behind, cores kept busy (CPU s per wall s); then
per-stage median and p95 of wall and of the stage thread's CPU ms; and the texture density of
each sequence (GFTT corners a frame, before the frontend's budget).
Figures on a shared machine vary by half between runs: compare rows of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from tables import print_table

#: name -> (scene, seed, duration s): dense texture + many loops, a large sparse space with few
#: loops, and a long loopy room (seeds 1621-1623 were not used for tuning)
SEQUENCES: dict[str, tuple[str, int, float]] = {
    "room_dense": ("room", 1621, 40.0),
    "warehouse": ("warehouse", 1622, 40.0),
    "room_loopy": ("room", 1623, 60.0),
}


def _f(x: Any, fmt: str = ".3f") -> str:
    return "-" if x is None else format(x, fmt)


def _dataset(args: argparse.Namespace, name: str) -> Path:
    if name not in SEQUENCES:
        return Path(name)  # an EuRoC-format path
    from chimera.datasets import generate

    scene, seed, duration = SEQUENCES[name]
    duration = args.duration or duration
    path = args.work_dir / f"{name}_s{seed}_{duration:g}s_x{args.scale:g}"
    if not (path / "mav0").is_dir():
        t0 = time.perf_counter()
        generate(path, scene, duration, seed, scale=args.scale, overwrite=True)
        print(f"synthesized {path} in {time.perf_counter() - t0:.0f} s", flush=True)
    return path


def corners_per_frame(path: Path, frames: int = 10) -> float:
    """Median GFTT corners a frame (quality 0.001, 3 px apart) over a few frames: the scene's
    texture density, which the frontend's feature budget must not let through to its cost."""
    import cv2
    import numpy as np

    from chimera.io.euroc import EurocDataset

    ds = EurocDataset.open(path)
    counts = []
    for k in np.linspace(0, len(ds) - 1, frames).astype(int):
        c = cv2.goodFeaturesToTrack(ds.frame(int(k)).left, 0, 0.001, 3.0)
        counts.append(0 if c is None else len(c))
    return float(np.median(counts))


# -- child: one measured run ------------------------------------------------------------------


def child(path: Path, mode: str, out_json: Path) -> None:
    """One run in this (already pinned) process: warm-up, then the measured run."""
    from chimera.cli.process import configure_process
    from chimera.io.euroc import EurocDataset
    from chimera.system import ChimeraConfig, run_system

    ds = EurocDataset.open(path)
    cfg = ChimeraConfig()
    sc = cfg.system
    configure_process(sc)  # as the commands do: heap tuning, one BLAS thread
    sc.sequential = mode != "threaded"
    if mode == "vio":
        sc.mesher, sc.pose_graph, sc.loop_closure, sc.mapping = False, False, False, False
    with tempfile.TemporaryDirectory() as tmp:
        run_system(ds, cfg, Path(tmp), max_frames=60)
    with tempfile.TemporaryDirectory() as tmp:
        res = run_system(ds, cfg, Path(tmp), evaluate=mode != "vio")
        metrics = res.metrics
        if mode == "vio" and ds.ground_truth is not None and res.trajectories.vio is not None:
            from chimera.eval import ate

            err = ate(ds.ground_truth.trajectory(), res.trajectories.vio).stats["rmse"]
            metrics = {"vio": {"ate": {"rmse": err}}}
    out = {"timing": res.timing, "status": res.status, "metrics": metrics or {}}
    out_json.write_text(json.dumps(out, default=float))


def command(path: Path, cpus: list[int], tree: Path | None = None) -> dict[str, Any]:
    """``chimera run DATASET`` as a user types it, pinned to ``cpus``: the whole command's wall
    clock (interpreter start, imports, run, outputs, evaluation) and CPU time (user + system,
    its VIO backend process included), with its timing.json; ``tree``: a source tree to run
    (its ``src`` first on PYTHONPATH: old against new code, back to back)."""
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(tree / "src")
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "chimera", "run", str(path), "--no-progress",
               "--output-dir", tmp]  # fmt: skip
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(
            cmd, check=True, stdout=subprocess.DEVNULL, env=env,
            preexec_fn=lambda: os.sched_setaffinity(0, cpus),
        )  # fmt: skip
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        run = Path(tmp) / "latest"
        out = {k: json.loads((run / f"{k}.json").read_text()) for k in ("timing", "status")}
        metrics = run / "metrics.json"
        out["metrics"] = json.loads(metrics.read_text()) if metrics.is_file() else {}
    out["command_wall_s"] = wall
    out["command_cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return out


def measure(
    path: Path, mode: str, cores: int, work: Path, tree: Path | None = None
) -> dict[str, Any]:
    """Run :func:`child` (or, mode ``command``, :func:`command` of ``tree``) in a fresh
    interpreter pinned to ``cores`` CPUs."""
    out = work / f"{path.name}_{mode}_{cores}c.json"
    cpus = sorted(os.sched_getaffinity(0))[:cores]
    if mode == "command":
        return command(path, cpus, tree)
    cmd = [sys.executable, __file__, "--child", str(path), mode, str(out), ",".join(map(str, cpus))]
    subprocess.run(cmd, check=True)
    result: dict[str, Any] = json.loads(out.read_text())
    return result


def summary_row(name: str, cores: int, mode: str, r: dict[str, Any]) -> dict[str, str]:
    t, m, st = r["timing"], r["metrics"], r["status"]

    def rmse(key: str) -> float | None:
        return m.get(key, {}).get("ate", {}).get("rmse")

    lags = [v.get("max_s") for v in t.get("output_lag_s", {}).values() if v.get("count")]
    lc = m.get("loop_closure", {})
    mp = m.get("map", {})
    skipped = st.get("mapping", {}).get("skipped_behind", 0) + st.get("loop_closure", {}).get(
        "skipped_keyframes", 0
    )
    ev = m.get("performance", {}).get("evaluation_wall_s")
    cmd = r.get("command_wall_s")
    # the whole command up to its outputs: start, imports, run (the evaluation apart)
    cmd_run = None if cmd is None else cmd - (ev or 0.0)
    return {
        "sequence": name,
        "cores": str(cores),
        "mode": mode,
        "RTF command": _f(t["sequence_duration_s"] / cmd_run if cmd_run else None, ".2f"),
        "RTF wall": _f(t["real_time_factor"], ".2f"),
        "RTF cpu": _f(t["real_time_factor_cpu"], ".2f"),
        "wall s": _f(t["total_wall_s"], ".1f"),
        "cpu s": _f(t["total_cpu_s"], ".1f"),
        # CPU seconds per wall second: how many cores the run kept busy
        "cores busy": _f(
            t["total_cpu_s"] / t["total_wall_s"] if t["total_wall_s"] else None, ".2f"
        ),
        "command s": _f(cmd, ".1f"),
        # the command outside its data loop (timing.json's wall): interpreter start, imports,
        # dataset open, set-up, the last outputs, the evaluation and report, exit
        "outside loop s": _f(None if cmd is None else cmd - t["total_wall_s"], ".1f"),
        "command cpu s": _f(r.get("command_cpu_s"), ".1f"),
        "eval s": _f(ev, ".1f"),
        "KFs": str(t["output_counts"].get("keyframe_state", "-")),
        "loops det/kept": f"{lc.get('detected', '-')}/{lc.get('accepted', '-')}",
        "ATE vio m": _f(rmse("vio")),
        "ATE pgo m": _f(rmse("pgo")),
        "map RMSE m": _f(mp.get("accuracy_rmse")),
        "mIoU": _f(mp.get("miou")),
        "max lag s": _f(max(lags) if lags else None, ".2f"),
        "skipped KFs": str(skipped),
        "peak RSS MB": _f(t["memory"]["peak_rss_mb"], ".0f"),
    }


def stage_rows(name: str, cores: int, mode: str, r: dict[str, Any]) -> list[dict[str, str]]:
    import numpy as np

    rows = []
    for stage, s in r["timing"]["stages"].items():
        if s.get("count"):
            rows.append({
                "sequence": name, "cores": str(cores), "mode": mode, "stage": stage,
                "count": str(s["count"]), "median ms": _f(s.get("median_ms"), ".1f"),
                "p95 ms": _f(s["p95_ms"], ".1f"), "max ms": _f(s.get("max_ms"), ".1f"),
                "cpu median ms": _f(s.get("cpu_median_ms"), ".1f"),
                "cpu p95 ms": _f(s.get("cpu_p95_ms"), ".1f"),
                "total s": _f(float(np.float64(s["mean_ms"]) * s["count"] / 1e3), ".1f"),
            })  # fmt: skip
    return rows


def markdown(title: str, rows: list[dict[str, str]]) -> str:
    if not rows:
        return f"**{title}**: nothing measured\n"
    keys = list(rows[0])
    lines = [f"**{title}**", "", "| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(r[k] for k in keys) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--sequences", nargs="*", default=list(SEQUENCES))
    ap.add_argument("--euroc", nargs="*", default=[], help="extra EuRoC-format datasets")
    ap.add_argument("--cores", nargs="+", type=int, default=[1, 2])
    ap.add_argument(
        "--modes", nargs="+", default=["vio", "sequential", "threaded", "command"],
        choices=["vio", "sequential", "threaded", "command"],
    )  # fmt: skip
    ap.add_argument(
        "--quick", action="store_true",
        help="the reduced table: room_dense and warehouse on 2 cores (about 10 minutes)",
    )  # fmt: skip
    ap.add_argument(
        "--trees", nargs="+", type=Path, default=[],
        help="mode command: run each of these source trees (e.g. /work/main and a branch's "
        "worktree), alternating, so old and new code meet the same machine load",
    )  # fmt: skip
    ap.add_argument("--repeat", type=int, default=1, help="mode command: runs per tree")
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--duration", type=float, help="override every sequence's length [s]")
    ap.add_argument("--work-dir", type=Path, default=Path("/tmp/chimera_bench_pipeline"))
    ap.add_argument("--markdown", type=Path, help="also write the tables as Markdown here")
    ap.add_argument(
        "--child", nargs=4, metavar=("DATASET", "MODE", "OUT", "CPUS"), help=argparse.SUPPRESS
    )
    args = ap.parse_args()
    if args.child:
        path, mode, out, cpus = args.child
        os.sched_setaffinity(0, {int(c) for c in cpus.split(",")})
        child(Path(path), mode, Path(out))
        return
    if args.quick:
        args.sequences, args.cores = ["room_dense", "warehouse"], [2]
    args.work_dir.mkdir(parents=True, exist_ok=True)
    available = len(os.sched_getaffinity(0))
    summary: list[dict[str, str]] = []
    stages: list[dict[str, str]] = []
    texture: list[dict[str, str]] = []
    for name in [*args.sequences, *args.euroc]:
        path = _dataset(args, name)
        texture.append({"sequence": name, "GFTT corners a frame": f"{corners_per_frame(path):.0f}"})
        for cores in args.cores:
            if cores > available:
                print(f"skipping {cores} cores: only {available} available", flush=True)
                continue
            for mode, tree in _runs(args.modes, args.trees, args.repeat):
                label = mode if tree is None else f"{mode}:{tree.name}"
                print(f"{name}: {label} on {cores} core(s)", flush=True)
                r = measure(path, mode, cores, args.work_dir, tree)
                summary.append(summary_row(name, cores, label, r))
                stages.extend(stage_rows(name, cores, label, r))
    tables = [
        ("Whole run (RTF: sequence seconds per wall / CPU second; lag: output behind the data "
         "clock)", summary),
        ("Per-stage cost (wall ms; threaded ms include waiting for a core)", stages),
        ("Texture density of the sequences", texture),
    ]  # fmt: skip
    for title, rows in tables:
        print_table(title, rows)
    print_table("Abort latency of the stage threads", [abort_latency()])
    if args.markdown:
        args.markdown.write_text("\n".join(markdown(t, r) for t, r in tables))
        print(f"\nwrote {args.markdown}")


def _runs(modes: list[str], trees: list[Path], repeat: int) -> list[tuple[str, Path | None]]:
    """(mode, tree) in the order run: the command mode once per tree and repeat, the trees
    alternating (ABBA...), so a load that changes over time biases neither."""
    out: list[tuple[str, Path | None]] = []
    for mode in modes:
        if mode != "command" or not trees:
            out += [(mode, None)] * (repeat if mode == "command" else 1)
            continue
        for k in range(repeat):
            out += [(mode, t) for t in (trees if k % 2 == 0 else trees[::-1])]
    return out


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
    from chimera.system import StageThreads

    threads = StageThreads(_CountingSystem(), queue_size=2)  # type: ignore[arg-type]
    for k in range(12):
        threads.put(k)  # type: ignore[arg-type]
    t0 = time.perf_counter()
    threads.close(abort=True)
    return {"queued frames": "12", "abort s (target < 1)": _f(time.perf_counter() - t0, ".3f")}


if __name__ == "__main__":
    main()
