"""``chimera batch`` benchmark: an 8-job suite run one job at a time vs two in flight, and the
driver's scheduling overhead per job (target < 0.5 s).

The suite: 2 synthetic 3D pose graphs (400 poses, seeds 31 and 32) × ``pgo.robust`` ∈ {none, pcm,
gnc, pcm+gnc} as ``chimera pgo`` jobs. Baseline: the same 8 commands as a shell loop would run
them (one ``chimera pgo`` process each, sequentially). Then ``chimera batch`` with the process
pool (``--no-ray``) and with Ray, each with ``--workers 1`` and ``--workers 2``.

Scheduling overhead per job (``--workers 1``): the batch's span from the first job's start to
the last result, minus the jobs' own wall times, over the number of jobs; start-up (Ray or the
pool, plus worker imports) is reported apart. Ray rows need a loopback-only network namespace:
the script re-runs itself through ``tests/ray_netns.sh`` (``--no-netns`` skips Ray instead).

    .venv/bin/python benchmarks/batch.py [--poses 400] [--no-netns]

Timings on a shared 2-core machine are noisy: compare rows within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml
from rich.console import Console
from rich.table import Table

from chimera.batch import run_batch
from chimera.io import write_g2o
from chimera.pgo.synthetic import synthetic_pose_graph

ROOT = Path(__file__).resolve().parents[1]
console = Console(width=160)


def _loopback_only() -> bool:
    lines = Path("/proc/self/net/dev").read_text().splitlines()[2:]
    return [ln.split(":")[0].strip() for ln in lines] == ["lo"]


def make_suite(root: Path, poses: int) -> Path:
    graphs = []
    for seed in (31, 32):
        g, _, _ = synthetic_pose_graph(poses, dim=3, rot_sigma=0.05, trans_sigma=0.1, seed=seed)
        graphs.append(root / f"sphere{poses}_seed{seed}.g2o")
        write_g2o(graphs[-1], g)
    suite = {
        "command": "pgo",
        "datasets": [str(g) for g in graphs],
        "grid": {"pgo.robust": ["none", "pcm", "gnc", "pcm+gnc"]},
        "evaluate": ["loops"],
    }
    path = root / "suite.yaml"
    path.write_text(yaml.safe_dump(suite, sort_keys=False))
    return path


def shell_loop(suite: Path, out: Path) -> float:
    """The 8 commands one after another, one process each (what a user's loop does)."""
    spec = yaml.safe_load(suite.read_text())
    t0 = time.perf_counter()
    for k, g in enumerate(spec["datasets"]):
        for robust in spec["grid"]["pgo.robust"]:
            report = out / f"{k}_{robust}.json"
            argv = [sys.executable, "-m", "chimera", "pgo", g, "--robust", robust]
            subprocess.run([*argv, "--report", str(report)], check=True, capture_output=True)
    return time.perf_counter() - t0


def batch(suite: Path, out: Path, workers: int, use_ray: bool) -> dict[str, float]:
    t0 = time.time()
    outcome = run_batch(suite, out, workers=workers, use_ray=use_ray)
    wall = time.time() - t0
    assert not outcome.failed, outcome.failed
    starts = [
        json.loads((out / "jobs" / j.job_id / "attempt.json").read_text())["started"]
        for j in outcome.jobs
    ]
    ends = [(out / "jobs" / j.job_id / "result.json").stat().st_mtime for j in outcome.jobs]
    job_s = sum(r["wall_s"] for r in outcome.results.values())
    n = len(outcome.jobs)
    return {
        "wall": wall,
        "startup": min(starts) - t0,
        "job_s": job_s,
        "overhead": (max(ends) - min(starts) - job_s / workers) / n,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", type=int, default=400, help="Poses per synthetic graph.")
    ap.add_argument("--no-netns", action="store_true", help="Skip the Ray rows.")
    args = ap.parse_args()
    ray_ok = False
    if not args.no_netns:
        try:
            import ray  # noqa: F401

            ray_ok = True
        except ImportError:
            console.print("Ray not installed: pip install 'chimera-slam[batch]'; Ray rows skipped")
    if ray_ok and not _loopback_only():
        if os.environ.get("CHIMERA_NETNS_UNAVAILABLE") is None and not os.environ.get(
            "CHIMERA_IN_NETNS"
        ):
            wrapper = str(ROOT / "tests" / "ray_netns.sh")
            os.execv(wrapper, [wrapper, sys.executable, *sys.argv])
        console.print(f"no loopback-only namespace ({os.environ.get('CHIMERA_NETNS_UNAVAILABLE')})")
        ray_ok = False

    with tempfile.TemporaryDirectory(prefix="chimera_batch_bench_") as tmp:
        root = Path(tmp)
        suite = make_suite(root, args.poses)
        (root / "loop").mkdir()
        loop_s = shell_loop(suite, root / "loop")
        rows = []
        modes = [("pool", False)] + ([("ray", True)] if ray_ok else [])
        for name, use_ray in modes:
            for workers in (1, 2):
                r = batch(suite, root / f"{name}{workers}", workers, use_ray)
                rows.append((f"batch {'--no-ray ' if not use_ray else ''}--workers {workers}", r))
    table = Table(
        title=f"chimera batch: 8 pgo jobs ({args.poses}-pose graphs)", title_justify="left"
    )
    for col in (
        "mode",
        "wall (s)",
        "vs shell loop",
        "start-up (s)",
        "Σ job wall (s)",
        "overhead / job (s)",
    ):
        table.add_column(col, justify="right" if col != "mode" else "left")
    table.add_row("shell loop (8 × chimera pgo)", f"{loop_s:.2f}", "1.00×", "", "", "")
    for name, r in rows:
        table.add_row(
            name,
            f"{r['wall']:.2f}",
            f"{loop_s / r['wall']:.2f}×",
            f"{r['startup']:.2f}",
            f"{r['job_s']:.2f}",
            f"{r['overhead']:.3f}",
        )
    console.print(table)
    console.print(
        "overhead / job = (last result − first start − Σ job wall / workers) / jobs; "
        "target < 0.5 s. Machine shared with other work: figures are under load."
    )


if __name__ == "__main__":
    main()
