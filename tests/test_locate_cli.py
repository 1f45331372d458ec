"""``chimera locate`` end to end on synthetic PLYs: a semantic scene restricted by --label, and
one-line errors for bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from chimera.core.geometry import rotation_angle
from chimera.io.ply import write_ply
from locate_scenes import cluttered_scene, compound_object, random_poses


def run_cli(*args: str, cwd=None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "chimera", *args],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=cwd,
        env=os.environ.copy(),
    )


def one_line_error(r: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), r.stderr
    for n in needles:
        assert n in lines[0]


def test_label_restricts_the_scene_to_that_class(tmp_path):
    rng = np.random.default_rng(31)
    mp, mn = compound_object(0.004, rng)
    write_ply(
        tmp_path / "model.ply",
        mp,
        vertex_properties={"nx": mn[:, 0], "ny": mn[:, 1], "nz": mn[:, 2]},
    )
    poses = random_poses(2, rng)
    parts = []
    for k, pose in enumerate(poses):  # copy 0 is labelled "widget", copy 1 "crate"
        p, n = cluttered_scene(*compound_object(0.004, rng), [pose], 0.005, 0.001, rng, 0, False)
        parts.append((p, n, np.full(len(p), 9 - k)))
    clutter, cn = cluttered_scene(np.zeros((0, 3)), np.zeros((0, 3)), [], 0.005, 0.001, rng, 4)
    parts.append((clutter, cn, np.full(len(clutter), 1)))
    P, N, L = (np.concatenate([x[i] for x in parts]) for i in range(3))
    props = {"nx": N[:, 0], "ny": N[:, 1], "nz": N[:, 2], "label": L.astype(np.int32)}
    write_ply(tmp_path / "semantic_mesh.ply", P, vertex_properties=props)
    (tmp_path / "labels.csv").write_text(
        "id,name,red,green,blue\n1,floor,1,2,3\n8,crate,4,5,6\n9,widget,7,8,9\n"
    )
    out = tmp_path / "locate.json"
    r = run_cli(
        "locate",
        str(tmp_path / "model.ply"),
        str(tmp_path / "semantic_mesh.ply"),
        "--label",
        "widget",
        "--max-instances",
        "2",
        "--voxel",
        "0.01",
        "--output",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert set(data) >= {"instances", "time_s"}
    assert len(data["instances"]) == 1  # the crate-labelled copy is outside the class
    inst = data["instances"][0]
    assert set(inst) >= {"R", "t", "s", "inliers", "correspondences", "score", "certified"}
    R, t = poses[0]
    assert np.degrees(rotation_angle(np.array(inst["R"]).T @ R)) < 2.0
    assert np.linalg.norm(np.array(inst["t"]) - t) < 0.02
    assert inst["s"] == 1.0 and inst["certified"] is False

    r = run_cli(
        "locate",
        str(tmp_path / "model.ply"),
        str(tmp_path / "semantic_mesh.ply"),
        "--label",
        "sofa",
    )
    one_line_error(r, "unknown label 'sofa'", "labels.csv")


def test_bad_input_gives_one_line_errors(tmp_path):
    pts = np.random.default_rng(0).random((50, 3))
    write_ply(tmp_path / "a.ply", pts)
    (tmp_path / "bad.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\n"
    )
    one_line_error(
        run_cli("locate", str(tmp_path / "missing.ply"), str(tmp_path / "a.ply")),
        "missing.ply",
        "not found",
    )
    one_line_error(run_cli("locate", str(tmp_path / "a.ply"), str(tmp_path / "bad.ply")), "bad.ply")
    one_line_error(
        run_cli("locate", str(tmp_path / "a.ply"), str(tmp_path / "a.ply"), "--label", "box"),
        "label",
    )
    one_line_error(
        run_cli("locate", str(tmp_path / "a.ply"), str(tmp_path / "a.ply"), "--noise-bound", "-1"),
        "--noise-bound",
    )
