"""``chimera batch``: a suite of datasets × settings, run on Ray (or a local process pool)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from chimera.cli.app import app, console


@app.command(
    epilog="Example: [bold]chimera batch suite.yaml --output-dir sweep --workers 2[/]  "
    "(writes sweep/jobs/<job-id>/, sweep/summary.csv, sweep/summary.md, sweep/plots/, "
    "sweep/batch.json)",
)
def batch(
    suite: Path = typer.Argument(
        ..., metavar="SUITE.yaml", help="command, datasets, grid, repeat, evaluate (see README)."
    ),
    output_dir: Path = typer.Option(Path("batch_output"), "--output-dir", help="Batch folder."),
    workers: int | None = typer.Option(
        None,
        "--workers",
        min=1,
        help="Jobs in flight (default: all cores / CPUs per job; on a cluster: every job).",
    ),
    ray_address: str | None = typer.Option(
        None,
        "--ray-address",
        envvar="RAY_ADDRESS",
        help="Join a running Ray cluster: auto or HOST:PORT "
        "(default: $RAY_ADDRESS, else start a local Ray).",
    ),
    no_ray: bool = typer.Option(
        False, "--no-ray", help="Run the jobs in a local process pool instead of Ray."
    ),
    resume: bool = typer.Option(
        False, "--resume", help="Skip jobs whose result.json is complete (status ok)."
    ),
    strict: bool = typer.Option(False, "--strict", help="Exit 1 if any job failed."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Run one command over many datasets and settings; one table of metrics at the end."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from chimera.batch import plan_batch, run_batch
    from chimera.batch.executors import require_ray
    from chimera.errors import ConfigError

    if no_ray and ray_address:
        raise ConfigError("--ray-address and --no-ray exclude each other")

    def note(msg: str) -> None:
        console.print(msg, highlight=False, soft_wrap=True)

    if not no_ray:
        require_ray()
    plan = plan_batch(suite, output_dir, resume, note)
    if plan.results:
        note(f"--resume: {len(plan.results)} of {len(plan.jobs)} jobs already complete")
    bar = Progress(
        TextColumn("[bold]batch[/]"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("jobs"),
        TextColumn("{task.fields[tally]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=not progress,
    )
    tally = {"ok": 0, "failed": 0}
    task = bar.add_task("batch", total=len(plan.todo), tally="")

    def on_result(job: Any, result: dict[str, Any]) -> None:
        ok = result.get("status") == "ok"
        tally["ok" if ok else "failed"] += 1
        bar.update(task, advance=1, tally=f"{tally['ok']} ok, {tally['failed']} failed")
        if not ok:
            bar.console.print(
                f"[yellow]job {job.job_id} failed[/] ({job.dataset_name}, "
                f"{', '.join(f'{k}={v}' for k, v in job.overrides.items()) or 'defaults'}): "
                f"{result.get('error')}",
                highlight=False,
                soft_wrap=True,
            )

    with bar:
        outcome = run_batch(
            plan, workers=workers, ray_address=ray_address, use_ray=not no_ray, on_result=on_result
        )
    n, failed = len(outcome.jobs), len(outcome.failed)
    console.print(
        f"{n} jobs ({outcome.skipped} already complete), {n - failed} ok, {failed} failed in "
        f"{outcome.wall_s:.1f} s; summary in {output_dir / 'summary.md'}",
        highlight=False,
        soft_wrap=True,
    )
    if strict and failed:
        raise typer.Exit(1)
