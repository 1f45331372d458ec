"""``chimera demo``: the one-command tour (``make demo``).

Until the VIO lands, the demo synthesizes a short world, corrupts a copy of its ground truth the
way odometry drifts (:func:`chimera.eval.perturb_trajectory`) and scores it against the truth,
so every output of a real run — dataset, estimate, metrics, plots — is produced and checked.
"""

from __future__ import annotations

import time
from pathlib import Path

import typer

from chimera.cli.app import app, console


@app.command(
    epilog="Example: [bold]chimera demo --output-dir demo_output --duration 10 --seed 1[/]",
)
def demo(
    output_dir: Path = typer.Option(
        Path("demo_output"), "--output-dir", "-o", help="Output folder."
    ),
    duration: float = typer.Option(
        10.0, "--duration", help="Length of the synthetic flight \\[s]."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the world and of the perturbation."),
    image_scale: float = typer.Option(
        1.0, "--image-scale", help="Shrink the rendered images (0.25: 188x120) for a quicker run."
    ),
) -> None:
    """Synthesize a world, evaluate a drifting estimate of it, and show where everything went."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from chimera import __version__
    from chimera.cli.eval_cmd import stdout, trajectory_table
    from chimera.datasets import generate
    from chimera.eval import evaluate_trajectory, load_trajectory, perturb_trajectory, write_report
    from chimera.io import write_tum
    from chimera.io.atomic import atomic_write_json

    dataset = output_dir / "dataset"
    start = time.perf_counter()
    columns = (BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*Progress.get_default_columns()[:1], *columns, console=console) as progress:
        task = progress.add_task(f"synthesizing {dataset}", total=None)
        generate(
            dataset,
            scene="room",
            duration=duration,
            seed=seed,
            scale=image_scale,
            overwrite=True,
            on_frame=lambda done, total: progress.update(task, completed=done, total=total),
        )
    timing = {"synthesis": time.perf_counter() - start}

    tic = time.perf_counter()
    gt = load_trajectory(dataset)
    est = perturb_trajectory(gt, seed=seed)
    write_tum(output_dir / "ground_truth.tum", gt)
    write_tum(output_dir / "estimate.tum", est)
    results = evaluate_trajectory(gt, est, rpe_delta=1.0, rpe_delta_unit="s")
    info = {
        "dataset": str(dataset),
        "estimate": "ground truth perturbed by chimera.eval.perturb_trajectory",
        "duration_s": duration,
        "seed": seed,
        "chimera_version": __version__,
    }
    atomic_write_json(
        output_dir / "metrics.json", {**{k: r.summary() for k, r in results.items()}, **info}
    )
    timing["evaluation"] = time.perf_counter() - tic
    report = write_report(
        output_dir,
        metrics={},
        trajectories=[("estimate", r) for r in results.values()],
        timing=timing,
        title="Chimera demo: a drifting estimate of a synthetic flight",
        info=info,
    )

    stdout.print(trajectory_table([("ATE se3", results["ate"]), ("RPE 1 s", results["rpe"])]))
    ate_rmse, rpe_rmse = results["ate"].stats["rmse"], results["rpe"].stats["rmse"]
    console.print(
        f"[bold]demo done[/] in {time.perf_counter() - start:.1f} s "
        f"(synthesis {timing['synthesis']:.1f} s): "
        f"ATE RMSE {ate_rmse:.3f} m, RPE RMSE {rpe_rmse:.3f} m per second"
    )
    for what, path in (
        ("dataset (EuRoC format)", dataset),
        ("estimate (TUM)", output_dir / "estimate.tum"),
        ("ground truth (TUM)", output_dir / "ground_truth.tum"),
        ("metrics", output_dir / "metrics.json"),
        ("report", report.markdown),
        ("", report.html),
    ):
        console.print(f"  {what:<24} {path}")
