"""``chimera pgo``: optimise a g2o pose graph (SE-Sync by default) and certify the result."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from chimera.cli.app import app, console

if TYPE_CHECKING:
    from chimera.core.pose_graph import PoseGraph
    from chimera.pgo import PgoResult

stdout = Console()


#: the choices typer offers (and checks) for --solver, --init and --robust
Solver = Literal["sesync", "gtsam-lm", "gtsam-gn"]
Init = Literal["chordal", "odometry"]
Robust = Literal["none", "pcm", "gnc", "pcm+gnc"]


def build_report(
    graph: PoseGraph, result: PgoResult, time_total_s: float, **extra: Any
) -> dict[str, Any]:
    """REPORT.json: the contract keys first, then per-stage times and any ``extra`` sections."""
    report: dict[str, Any] = {
        "solver": result.solver,
        "init": result.init,
        "poses": graph.num_poses,
        "edges": graph.num_edges,
        "dimension": graph.dim,
        "objective": result.objective,
        "certified": bool(result.certified),
        "suboptimality_bound": result.suboptimality_bound,
        "duality_gap": result.duality_gap,
        "lower_bound": result.lower_bound,
        "lambda_min": result.lambda_min,
        "rank": result.rank,
        "iterations": result.iterations,
        "time_s": result.time_s,
        "time_total_s": time_total_s,
        "cpu_s": result.cpu_s,
        "stage_times_s": dict(result.times),
    }
    report.update(extra)
    return report


def summary_table(report: dict[str, Any], source: Path) -> Table:
    title = f"pose-graph optimization: {escape(source.name)}"
    table = Table(title=title, title_justify="left")
    table.add_column("quantity", no_wrap=True)
    table.add_column("value", justify="right", no_wrap=True)
    cert = "[green]yes[/]" if report["certified"] else "[red]no[/]"
    rows = [
        ("solver", f"{report['solver']} (init {report['init']})"),
        ("poses / edges", f"{report['poses']} / {report['edges']} ({report['dimension']}D)"),
        ("objective F", f"{report['objective']:.10g}"),
        ("certified optimal", cert),
        ("suboptimality bound", f"{report['suboptimality_bound']:.3g}"),
        ("duality gap", f"{report['duality_gap']:.3g}"),
        ("lambda_min(S)", f"{report['lambda_min']:.3g}"),
        ("rank / iterations", f"{report['rank']} / {report['iterations']}"),
        ("solver time", f"{report['time_s']:.3f} s"),
        ("total time", f"{report['time_total_s']:.3f} s"),
    ]
    for name, value in rows:
        table.add_row(name, value)
    return table


@app.command(
    epilog="Example: [bold]chimera pgo sphere2500.g2o --output opt.g2o --report report.json[/]",
)
def pgo(
    graph_path: Path = typer.Argument(..., metavar="GRAPH.g2o", help="Pose graph (2D or 3D g2o)."),
    solver: Annotated[Solver, typer.Option("--solver", help="Optimizer.")] = "sesync",
    init: Annotated[
        Init, typer.Option("--init", help="Initial estimate: chordal relaxation or the file's.")
    ] = "chordal",
    output: Path | None = typer.Option(
        None,
        "--output",
        help="Write the optimized vertices with the input edges (g2o); with --robust, only "
        "odometry and the accepted loop closures.",
    ),
    report_path: Path | None = typer.Option(None, "--report", help="Write REPORT.json."),
    robust: Annotated[
        Robust,
        typer.Option(
            "--robust",
            help="Loop-closure outlier rejection (odometry = edges between consecutive ids).",
        ),
    ] = "none",
    certify: bool = typer.Option(
        False, "--certify", help="Solve the accepted graph with SE-Sync and report its certificate."
    ),
) -> None:
    """Optimize a pose graph; SE-Sync certifies global optimality (or says it cannot)."""
    from chimera.io.atomic import atomic_write_json, check_output_file
    from chimera.io.g2o import read_g2o, write_g2o
    from chimera.pgo import solve

    for out in (output, report_path):
        if out is not None:
            check_output_file(out)  # before minutes of solving, not after
    t_start = time.perf_counter()
    graph = read_g2o(graph_path)
    console.print(
        f"read {graph.num_poses} poses, {graph.num_edges} edges ({graph.dim}D) "
        f"from {escape(str(graph_path))}",
        highlight=False,
    )
    from chimera.pgo.robust import inlier_graph, loop_report, robust_pgo

    selection = robust_pgo(graph, robust, optimize=False)
    loops = loop_report(graph, selection)
    graph = inlier_graph(graph, selection)
    result = solve(graph, solver="sesync" if certify else solver, init=init)
    if output is not None:
        write_g2o(output, result.to_graph(graph))
    report = build_report(graph, result, time.perf_counter() - t_start, **loops)
    if report_path is not None:
        atomic_write_json(report_path, report)
    stdout.print(summary_table(report, graph_path))
