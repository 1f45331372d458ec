"""``chimera locate``: find every instance of a known object in a scene cloud or semantic mesh."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from chimera.cli.app import app, console
from chimera.errors import DataError

stdout = Console()
DEFAULT_OUTPUT = Path("locate.json")
#: scene points allowed at the working voxel size (bounds memory and time)
MAX_SCENE_POINTS = 200_000


def scene_label_mask(ply, path: Path, label: str) -> np.ndarray:
    """Vertices of class ``label`` (a name from the labels.csv beside the mesh, or a numeric id)."""
    from chimera.io.euroc import read_labels_csv

    labels = ply.vertex_properties.get("label")
    if labels is None:
        raise DataError("--label needs a semantic mesh with a per-vertex 'label' property", path)
    if label.isdigit():
        label_id = int(label)
    else:
        csv = path.parent / "labels.csv"
        if not csv.is_file():
            raise DataError(f"--label {label!r}: no labels.csv beside the mesh to look it up", path)
        table = read_labels_csv(csv)
        hits = [i for i, name in zip(table.ids, table.names, strict=True) if name == label]
        if not hits:
            raise DataError(
                f"unknown label {label!r} (labels.csv has: {', '.join(table.names)})", csv
            )
        label_id = int(hits[0])
    mask = np.asarray(labels).astype(np.int64) == label_id
    if not mask.any():
        raise DataError(f"no vertex has label {label!r} (id {label_id})", path)
    return mask


def _normals(ply) -> np.ndarray | None:
    props = ply.vertex_properties
    if all(k in props for k in ("nx", "ny", "nz")):
        return np.column_stack([props["nx"], props["ny"], props["nz"]]).astype(float)
    if ply.faces is not None and len(ply.faces):
        from chimera.gnc.features import mesh_vertex_normals

        return mesh_vertex_normals(ply.vertices, ply.faces)
    return None


def _summary(instances: list[dict], time_s: float) -> Table:
    table = Table(title=f"located instances ({time_s:.2f} s)", title_justify="left")
    for col in ("#", "t", "rotation (deg about axis)", "s", "inliers / corr.", "score", "cert."):
        table.add_column(col, no_wrap=True)
    from scipy.spatial.transform import Rotation

    for i, inst in enumerate(instances):
        rv = Rotation.from_matrix(np.array(inst["R"])).as_rotvec()
        ang = float(np.degrees(np.linalg.norm(rv)))
        axis = rv / max(np.linalg.norm(rv), 1e-12)
        table.add_row(
            str(i),
            " ".join(f"{x:.4f}" for x in inst["t"]),
            f"{ang:.2f} about [{' '.join(f'{x:.2f}' for x in axis)}]",
            f"{inst['s']:.4f}",
            f"{inst['inliers']} / {inst['correspondences']}",
            f"{inst['score']:.3f}",
            "yes" if inst["certified"] else "no",
        )
    return table


@app.command(
    epilog="Example: [bold]chimera locate box.ply runs/latest/semantic_mesh.ply --label box "
    "--max-instances 4 --output locate.json[/]",
)
def locate(
    model: Path = typer.Argument(..., metavar="MODEL.ply", help="Object model (PLY cloud/mesh)."),
    scene: Path = typer.Argument(
        ..., metavar="SCENE.ply", help="Scene cloud or semantic mesh (PLY), same units as MODEL."
    ),
    label: str | None = typer.Option(
        None,
        "--label",
        metavar="NAME",
        help="Only the scene vertices of this class (per-vertex 'label' property; names from the "
        "labels.csv beside the mesh, or a numeric id).",
    ),
    max_instances: int = typer.Option(
        1, "--max-instances", metavar="K", min=1, help="Find up to K instances."
    ),
    noise_bound: float | None = typer.Option(
        None,
        "--noise-bound",
        metavar="M",
        help="Largest inlier correspondence error, in the clouds' units. Default: the voxel size.",
    ),
    voxel: float | None = typer.Option(
        None,
        "--voxel",
        metavar="M",
        help="Working voxel size (normals use 2, FPFH 5 voxels). Default: the noise bound, "
        "else 1/25 of the model's bounding-box diagonal.",
    ),
    top_k: int = typer.Option(
        1,
        "--top-k",
        metavar="K",
        min=1,
        help="Besides mutual nearest neighbours, match each model point to its K nearest scene "
        "descriptors: for symmetric or repeated objects, whose points look alike (slower).",
    ),
    scale: bool = typer.Option(False, "--scale", help="Also estimate a scale factor s."),
    certify: bool = typer.Option(
        False,
        "--certify/--no-certify",
        help="Try to certify each rotation as the global TLS optimum on its clique's TIMs (DRS "
        "dual certificate; cubic in the clique size, so opt-in).",
    ),
    output: Path = typer.Option(
        DEFAULT_OUTPUT, "--output", help="Instances (R, t, s, ...) as JSON, full precision."
    ),
) -> None:
    """Locate a known object: FPFH matches, max-clique pruning, GNC-TLS, certified rotation."""
    import time

    from chimera.gnc.locate import describe
    from chimera.gnc.locate import locate as find_instances
    from chimera.io.atomic import atomic_write_json
    from chimera.io.ply import read_ply

    t0 = time.perf_counter()
    mply, sply = read_ply(model), read_ply(scene)
    M, S = mply.vertices, sply.vertices
    for path, pts in ((model, M), (scene, S)):
        if len(pts) < 10:
            raise DataError(f"needs at least 10 points, got {len(pts)}", path)
        if not np.isfinite(pts).all():
            raise DataError("non-finite vertex coordinates", path)
    s_normals = _normals(sply)
    if label is not None:
        mask = scene_label_mask(sply, scene, label)
        S = S[mask]
        s_normals = None if s_normals is None else s_normals[mask]
    for name, val in (("--noise-bound", noise_bound), ("--voxel", voxel)):
        if val is not None and not (np.isfinite(val) and val > 0):
            raise DataError(f"{name} must be a positive number of metres (got {val})", scene)
    diag = float(np.linalg.norm(np.ptp(M, axis=0)))
    if not diag > 0:
        raise DataError("the model's points are all identical", model)
    v = voxel if voxel is not None else (noise_bound if noise_bound is not None else diag / 25)
    beta = noise_bound if noise_bound is not None else v
    console.print(f"voxel {v:.4g}, noise bound {beta:.4g}, {len(M)} model / {len(S)} scene points")
    m_desc = describe(M, v, normals=_normals(mply), outward=True)
    s_desc = describe(S, v, normals=s_normals, viewpoint=np.zeros(3))
    if len(s_desc) > MAX_SCENE_POINTS:
        raise DataError(
            f"{len(s_desc)} scene points at voxel {v:.4g} (limit {MAX_SCENE_POINTS}): pass a "
            "larger --voxel or restrict the scene with --label",
            scene,
        )
    found = find_instances(
        m_desc,
        s_desc,
        v,
        beta,
        max_instances=max_instances,
        estimate_scale=scale,
        top_k=top_k,
        certify=certify,
    )
    instances = [inst.to_json() for inst in found]
    time_s = time.perf_counter() - t0
    atomic_write_json(
        output,
        {"instances": instances, "time_s": time_s, "voxel": v, "noise_bound": beta, "label": label},
    )
    stdout.print(_summary(instances, time_s))
    console.print(f"{len(instances)} instance(s); wrote {output}")
