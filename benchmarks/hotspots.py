"""Where a run's time goes: cProfile over ``chimera run --sequential`` (every stage in the main
thread, so the profiler sees them all; in threaded runs it would see only the main thread), the
hot functions written to a text file (``make profile``).

Usage::

    .venv/bin/python benchmarks/hotspots.py [--scene room] [--seed 1624] [--duration 20]
        [--scale 1.0] [--work-dir /tmp/chimera_bench_pipeline] [--out build/profile] [--top 40]

Writes ``OUT/run.prof`` (open with ``python -m pstats`` or snakeviz) and
``OUT/hot_functions.txt``: the top functions by own time and by cumulative time, after a
60-frame warm-up (numba compilation is not profiled).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scene", default="room")
    ap.add_argument("--seed", type=int, default=1624)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--work-dir", type=Path, default=Path("/tmp/chimera_bench_pipeline"))
    ap.add_argument("--out", type=Path, default=Path("build/profile"))
    ap.add_argument("--top", type=int, default=40)
    args = ap.parse_args()

    from chimera.datasets import generate
    from chimera.io.euroc import EurocDataset
    from chimera.system import ChimeraConfig, run_system

    path = args.work_dir / f"{args.scene}_s{args.seed}_{args.duration:g}s_x{args.scale:g}"
    if not (path / "mav0").is_dir():
        generate(path, args.scene, args.duration, args.seed, scale=args.scale, overwrite=True)
    ds = EurocDataset.open(path)
    cfg = ChimeraConfig()
    cfg.system.sequential = True
    with tempfile.TemporaryDirectory() as tmp:
        run_system(ds, cfg, Path(tmp), max_frames=60)
    args.out.mkdir(parents=True, exist_ok=True)
    prof = cProfile.Profile()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        prof.enable()
        res = run_system(ds, cfg, Path(tmp))
        prof.disable()
        wall = time.perf_counter() - t0
    prof.dump_stats(args.out / "run.prof")
    text = io.StringIO()
    text.write(
        f"cProfile of `chimera run --sequential` on {path} ({len(ds)} frames, "
        f"{res.timing['sequence_duration_s']:.1f} s of data) in {wall:.1f} s wall "
        f"(RTF {res.timing['real_time_factor']:.2f} under the profiler)\n"
    )
    for key, label in (("tottime", "own time"), ("cumulative", "cumulative time")):
        text.write(f"\n=== top {args.top} functions by {label} ===\n")
        pstats.Stats(prof, stream=text).strip_dirs().sort_stats(key).print_stats(args.top)
    out = args.out / "hot_functions.txt"
    out.write_text(text.getvalue())
    print(f"wrote {out} and {args.out / 'run.prof'}")


if __name__ == "__main__":
    main()
