"""Pose-graph optimization benchmark: SE-Sync vs GTSAM on the SE-Sync benchmark graphs.

Per file: poses, edges, and for SE-Sync, GTSAM LM / GN from the file's odometry and LM from the
chordal initialization: the SE-Sync objective F of each estimate, whether it is certified
optimal, the solver time (parsing excluded; SE-Sync: median of --repeat runs) and its ratio to
SE-Sync's, next to the reference C++ SE-Sync and the paper's MATLAB times. One small solve runs
first so that loading numba's cached kernels is not timed.

    .venv/bin/python benchmarks/pgo.py [--files sphere2500 torus3D ...] [--repeat 3]
    .venv/bin/python benchmarks/pgo.py --scale 10000 100000     # generated 3D graphs

Timings on a shared 2-core machine are noisy: compare ratios within one run.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

from chimera.errors import ChimeraError
from chimera.io import read_g2o
from chimera.pgo import PgoResult, solve

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "se-sync"
# reference C++ SE-Sync on this machine, median of 3, solve only (shared/design/sesync.md)
CPP_S = {
    "sphere2500": 0.489, "torus3D": 0.849, "parking-garage": 0.524, "cubicle": 1.241,
    "intel": 0.068, "CSAIL": 0.018, "manhattan": 0.145, "city10000": 1.005,
}  # fmt: skip
MATLAB_S = {"sphere2500": 2.81, "torus3D": 5.67, "parking-garage": 5.33, "cubicle": 13.08}
OPTIMUM = {
    "sphere2500": 1687.005678, "torus3D": 24227.04155, "parking-garage": 1.262485535,
    "cubicle": 717.1340433, "intel": 52.34822759, "CSAIL": 31.70371599, "manhattan": 6431.39139,
    "city10000": 638.6246219,
}  # fmt: skip
BASELINES = [("gtsam-lm", "odometry"), ("gtsam-gn", "odometry"), ("gtsam-lm", "chordal")]

console = Console(width=180)


def _fmt_result(r: PgoResult | None, t_ref: float) -> list[str]:
    """F, the certificate with the proven relative suboptimality bound, and the time."""
    if r is None:
        return ["failed", "", ""]
    rel = r.suboptimality_bound / abs(r.objective) if r.objective else r.suboptimality_bound
    mark = f"[green]yes[/] ({max(rel, 0.0):.0e})" if r.certified else "[red]no[/]"
    return [f"{r.objective:.7g}", mark, f"{r.time_s:.3f} ({r.time_s / t_ref:.1f}x)"]


def bench_files(names: list[str], repeat: int, baselines: bool) -> None:
    main = Table(title="SE-Sync vs the reference implementations (seconds)", title_justify="left")
    columns = ["file", "poses", "edges", "F sesync", "cert", "t sesync", "cpu sesync", "C++",
               "t / C++", "cpu / C++", "MATLAB / t"]  # fmt: skip
    for col in columns:
        main.add_column(col, justify="left" if col == "file" else "right", no_wrap=True)
    base = Table(
        title="GTSAM baselines: F, certified, time (ratio to SE-Sync)", title_justify="left"
    )
    base.add_column("file", no_wrap=True)
    for solver, init in BASELINES:
        tag = f"{solver[6:].upper()} {init}"
        for col in (f"F {tag}", "cert", "time"):
            base.add_column(col, justify="right", no_wrap=True)
    for name in names:
        path = DATA / f"{name}.g2o"
        if not path.exists():
            console.print(f"[yellow]skipped {name}: {path} not found")
            continue
        graph = read_g2o(path)
        runs = [solve(graph) for _ in range(repeat)]
        t_se = statistics.median(r.time_s for r in runs)
        c_se = statistics.median(r.cpu_s for r in runs)
        se = runs[-1]
        cpp, mat, opt = CPP_S.get(name), MATLAB_S.get(name), OPTIMUM.get(name)
        match = "" if opt is None else (" =" if f"{se.objective:.5g}" == f"{opt:.5g}" else " ≠")
        main.add_row(
            name,
            str(graph.num_poses),
            str(graph.num_edges),
            f"{se.objective:.7g}{match}",
            "[green]yes[/]" if se.certified else "[red]no[/]",
            f"{t_se:.3f}",
            f"{c_se:.3f}",
            "" if cpp is None else f"{cpp:.3f}",
            "" if cpp is None else f"{t_se / cpp:.2f}",
            "" if cpp is None else f"{c_se / cpp:.2f}",
            "" if mat is None else f"{mat / t_se:.1f}",
        )
        if baselines:
            row = [name]
            for solver, init in BASELINES:
                try:
                    row += _fmt_result(solve(graph, solver=solver, init=init), t_se)
                except ChimeraError:
                    row += _fmt_result(None, t_se)
            base.add_row(*row)
        console.print(f"done {name}: sesync {t_se:.3f} s {se.times}", style="dim")
    console.print(main)
    console.print(
        "'=': F equals the published optimum to 5 significant digits. t: wall, cpu: process CPU "
        "time (single-threaded BLAS), median of the runs; the C++ column is wall time measured "
        "on a quiet machine."
    )
    if baselines:
        console.print(base)
        console.print(
            "cert: S = Q - Lambda >= -eta I at the estimate, with the proven bound "
            "(F - F*) / F in brackets (GTSAM minimises a geodesic cost, so its F can exceed F*)."
        )


def _scale_child(n: int) -> None:
    """One generated graph in this (fresh) process, so the peak RSS is this size's alone."""
    from chimera.pgo.synthetic import synthetic_pose_graph

    graph, _, _ = synthetic_pose_graph(n, dim=3, rot_sigma=0.02, trans_sigma=0.05, seed=0)
    r = solve(graph)
    out = {
        "poses": graph.num_poses,
        "edges": graph.num_edges,
        "time_s": r.time_s,
        "cpu_s": r.cpu_s,
        "objective": r.objective,
        "certified": bool(r.certified),
        "rank": r.rank,
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "stages": r.times,
    }
    print(json.dumps(out))


def bench_scale(sizes: list[int]) -> None:
    table = Table(title="SE-Sync on generated 3D sphere graphs", title_justify="left")
    for col in [
        "poses",
        "edges",
        "F",
        "certified",
        "time s",
        "cpu s",
        "growth (cpu)",
        "peak RSS GB",
    ]:
        table.add_column(col, justify="right")
    prev = None
    for n in sizes:
        proc = subprocess.run(
            [sys.executable, __file__, "--scale-child", str(n)], capture_output=True, text=True
        )
        if proc.returncode != 0:
            console.print(f"[red]{n} poses failed:[/] {proc.stderr.strip().splitlines()[-1]}")
            continue
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        growth = "" if prev is None else f"{r['cpu_s'] / prev[1]:.1f}x for {n / prev[0]:.0f}x"
        table.add_row(
            str(r["poses"]),
            str(r["edges"]),
            f"{r['objective']:.7g}",
            "yes" if r["certified"] else "no",
            f"{r['time_s']:.2f}",
            f"{r['cpu_s']:.2f}",
            growth,
            f"{r['peak_rss_gb']:.2f}",
        )
        console.print(f"done {n}: {r['stages']}", style="dim")
        prev = (n, r["cpu_s"])
    console.print(table)


def main() -> None:
    fmt = argparse.RawTextHelpFormatter
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    ap.add_argument("--files", nargs="*", help="benchmark names (default: all files)")
    ap.add_argument("--repeat", type=int, default=3, help="SE-Sync runs per file (median)")
    ap.add_argument("--no-baselines", action="store_true", help="skip the GTSAM solvers")
    ap.add_argument("--scale", nargs="*", type=int, help="generated graph sizes, e.g. 10000 100000")
    ap.add_argument("--scale-child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.scale_child:
        _scale_child(args.scale_child)
        return
    if args.scale:
        bench_scale(args.scale)
        return
    names = args.files or sorted(p.stem for p in DATA.glob("*.g2o"))
    from chimera.pgo.synthetic import synthetic_pose_graph

    solve(synthetic_pose_graph(20, dim=3)[0])  # warm-up
    bench_files(names, args.repeat, not args.no_baselines)


if __name__ == "__main__":
    main()
