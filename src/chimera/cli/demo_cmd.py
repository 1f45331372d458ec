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
    epilog="Example: [bold]chimera demo --output-dir demo_output --duration 20 --seed 1[/]",
)
def demo(
    output_dir: Path = typer.Option(
        Path("demo_output"), "--output-dir", "-o", help="Output folder."
    ),
    duration: float = typer.Option(20.0, "--duration", help="Length of the synthetic flight [s]."),
    seed: int = typer.Option(0, "--seed", help="Seed of the world and of the perturbation."),
) -> None:
    """Synthesize a world, evaluate a drifting estimate of it, and show where everything went."""
    from chimera.cli.eval_cmd import stdout, trajectory_table
    from chimera.datasets import generate
    from chimera.eval import load_trajectory, perturb_trajectory, save_trajectory_evaluation
    from chimera.io import write_tum

    dataset = output_dir / "dataset"
    start = time.perf_counter()
    with console.status(f"synthesizing a {duration:g} s world in {dataset} ..."):
        generate(dataset, scene="room", duration=duration, seed=seed)
    synth_s = time.perf_counter() - start

    gt = load_trajectory(dataset)
    est = perturb_trajectory(gt, seed=seed)
    write_tum(output_dir / "ground_truth.tum", gt)
    write_tum(output_dir / "estimate.tum", est)
    results = save_trajectory_evaluation(
        gt,
        est,
        output_dir,
        extra={"dataset": str(dataset), "estimate": "perturbed ground truth", "seed": seed},
        label="the perturbed ground truth",
    )

    stdout.print(trajectory_table([("ATE se3", results["ate"]), ("RPE 1 m", results["rpe"])]))
    ate_rmse, rpe_rmse = results["ate"].stats["rmse"], results["rpe"].stats["rmse"]
    console.print(
        f"[bold]demo done[/] in {time.perf_counter() - start:.1f} s (synthesis {synth_s:.1f} s): "
        f"ATE RMSE {ate_rmse:.3f} m, RPE RMSE {rpe_rmse:.3f} m per 1 m"
    )
    for what, path in (
        ("dataset (EuRoC format)", dataset),
        ("estimate (TUM)", output_dir / "estimate.tum"),
        ("ground truth (TUM)", output_dir / "ground_truth.tum"),
        ("metrics", output_dir / "metrics.json"),
        ("plots", output_dir / "ate.png"),
        ("", output_dir / "rpe.png"),
    ):
        console.print(f"  {what:<24} {path}")
