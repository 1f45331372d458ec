"""``chimera register``: robust (TEASER-style) point-cloud registration from correspondences."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from chimera.cli import options as opt
from chimera.cli.app import app, console
from chimera.errors import DataError

stdout = Console()
DEFAULT_OUTPUT = Path("registration.json")


def read_correspondences(path: Path, n_src: int, n_dst: int) -> np.ndarray:
    """(k, 2) index pairs ``src_index, dst_index`` from a CSV (comma or whitespace separated;
    ``#`` comments and one non-numeric header line allowed); indices are checked against the
    clouds."""
    from chimera.io.safe_open import read_text

    text = read_text(path)
    pairs: list[tuple[int, int]] = []
    seen_data = False
    for ln, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        toks = [t for t in re.split(r"[,\s;]+", line) if t]
        if len(toks) != 2 or not all(
            t.lstrip("+").isascii() and t.lstrip("+").isdigit() for t in toks
        ):
            if not seen_data and not any(t.lstrip("+-").replace(".", "").isdigit() for t in toks):
                seen_data = True  # a header line such as "src,dst"
                continue
            raise DataError(
                "expected two non-negative integer indices 'src_index,dst_index'", path, ln
            )
        seen_data = True
        pair = (int(toks[0].lstrip("+")[:20]), int(toks[1].lstrip("+")[:20]))
        for index, n, name in ((pair[0], n_src, "source"), (pair[1], n_dst, "target")):
            if index >= n:
                raise DataError(
                    f"{name} index {str(index)[:20]} out of range (the cloud has {n} points)",
                    path,
                    ln,
                )
        pairs.append(pair)
    if not pairs:
        raise DataError("no correspondences found", path)
    return np.array(pairs, dtype=np.int64)


def _summary(report: dict[str, Any]) -> Table:
    table = Table(title="robust registration: dst = s R src + t", title_justify="left")
    table.add_column("quantity", no_wrap=True)
    table.add_column("value", no_wrap=True)
    R = np.array(report["rotation"])
    for r, row in enumerate(R):
        table.add_row("R" if r == 0 else "", "  ".join(f"{x: .9f}" for x in row))
    table.add_row("t", "  ".join(f"{x: .9f}" for x in report["translation"]))
    table.add_row("s", f"{report['scale']:.9f}")
    table.add_row(
        "inliers",
        f"{len(report['inliers'])} / {report['correspondences']} "
        f"(max clique {report['clique_size']}{'' if report['clique_optimal'] else ', not proven'})",
    )
    table.add_row("noise bound", f"{report['noise_bound']:.6g}")
    table.add_row("time", f"{report['time_s']:.3f} s")
    return table


@app.command(
    epilog="Example: [bold]chimera register src.ply dst.ply --noise-bound 0.01 --scale "
    "--output reg.json[/]  (without --correspondences, vertex i of SRC matches vertex i of DST)",
)
def register(
    src: Annotated[Path, opt.ply_argument("SRC.ply", "Source point cloud (PLY).")],
    dst: Annotated[Path, opt.ply_argument("DST.ply", "Target point cloud (PLY).")],
    correspondences: Path | None = typer.Option(
        None,
        "--correspondences",
        metavar="FILE.csv",
        help="Putative matches, one 'src_index,dst_index' per line. Default: SRC and DST vertex "
        "i correspond (both clouds must then have the same size).",
    ),
    noise_bound: Annotated[
        float | None,
        opt.noise_bound_option(
            "Largest inlier residual, in the clouds' units. Default: 1% of DST's bounding-box "
            "diagonal."
        ),
    ] = None,
    scale: opt.ScaleOpt = False,
    output: Annotated[
        Path,
        opt.output_option(
            "JSON with R, t, s and the inlier correspondences (full precision). Default: "
            "registration.json in the current directory."
        ),
    ] = DEFAULT_OUTPUT,
) -> None:
    """Estimate dst = s R src + t robustly: max-clique pruning, GNC-TLS rotation, voting."""
    import time

    from chimera.gnc import register as robust_register
    from chimera.io.atomic import atomic_write_json, check_output_file
    from chimera.io.ply import read_ply

    check_output_file(output)
    t0 = time.perf_counter()
    P, Q = read_ply(src).vertices, read_ply(dst).vertices
    if correspondences is None:
        if len(P) != len(Q):
            raise DataError(
                f"without --correspondences both clouds need the same number of points "
                f"({src.name}: {len(P)}, {dst.name}: {len(Q)})",
                dst,
            )
        pairs = np.column_stack([np.arange(len(P)), np.arange(len(P))])
    else:
        pairs = read_correspondences(correspondences, len(P), len(Q))
    if len(pairs) < 3:
        raise DataError(f"registration needs at least 3 correspondences, got {len(pairs)}", dst)
    if noise_bound is None:
        noise_bound = 0.01 * float(np.linalg.norm(np.ptp(Q, axis=0)))
    if not noise_bound > 0:
        raise DataError(f"the noise bound must be positive (got {noise_bound})", dst)
    console.print(
        f"{len(pairs)} correspondences, noise bound {noise_bound:.6g}, "
        f"{'with' if scale else 'without'} scale"
    )
    res = robust_register(P[pairs[:, 0]], Q[pairs[:, 1]], noise_bound, estimate_scale=scale)
    report = {
        "rotation": res.rotation.tolist(),
        "translation": res.translation.tolist(),
        "scale": float(res.scale),
        "inliers": res.inliers.tolist(),  # indices into the correspondence list
        "inlier_pairs": pairs[res.inliers].tolist(),  # [src_index, dst_index]
        "correspondences": len(pairs),
        "clique_size": len(res.clique),
        "clique_optimal": bool(res.clique_optimal),
        "noise_bound": float(noise_bound),
        "estimate_scale": bool(scale),
        "time_s": time.perf_counter() - t0,
        "stage_times_s": dict(res.timings),
    }
    atomic_write_json(output, report)
    stdout.print(_summary(report))
    console.print(f"wrote {escape(str(output))}", highlight=False)
