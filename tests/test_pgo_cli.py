"""``chimera pgo``: the REPORT.json / OUT.g2o contract and one-line errors on bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from chimera.cli import main
from chimera.io import read_g2o, write_g2o
from chimera.pgo import sesync_objective
from chimera.pgo.synthetic import synthetic_pose_graph

REPORT_KEYS = {
    "solver", "poses", "edges", "dimension", "objective", "certified", "suboptimality_bound",
    "lambda_min", "rank", "iterations", "time_s", "time_total_s",
}  # fmt: skip


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "chimera", "pgo", *args], capture_output=True, text=True, timeout=120
    )


def run_in_process(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """The CLI's own entry point without a new interpreter (faster for the error cases)."""
    try:
        main(["pgo", *args])
        code = 0
    except SystemExit as e:
        code = int(e.code or 0)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def small_graph(tmp_path_factory: pytest.TempPathFactory) -> Path:
    graph, _, _ = synthetic_pose_graph(80, dim=3, rot_sigma=0.05, trans_sigma=0.1, seed=7)
    path = tmp_path_factory.mktemp("pgo") / "small.g2o"
    write_g2o(path, graph)
    return path


@pytest.mark.parametrize("solver", ["sesync", "gtsam-lm"])
def test_report_and_output_contract(
    small_graph: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], solver: str
) -> None:
    out, rep = tmp_path / "out.g2o", tmp_path / "report.json"
    args = [str(small_graph), "--solver", solver, "--output", str(out), "--report", str(rep)]
    if solver == "sesync":  # once through a real interpreter, as a user runs it
        r = run_cli(*args)
        assert r.returncode == 0, r.stderr
        stdout = r.stdout
    else:
        code, stdout, _ = run_in_process(capsys, *args)
        assert code == 0
    report = json.loads(rep.read_text())
    assert REPORT_KEYS <= report.keys()
    assert report["solver"] == solver
    assert (report["poses"], report["edges"], report["dimension"]) == (80, 150, 3)
    assert report["certified"] is True
    assert 0 < report["time_s"] <= report["time_total_s"]
    # OUT.g2o: the optimized vertices, the input edges; its objective is the reported one
    src, opt = read_g2o(small_graph), read_g2o(out)
    np.testing.assert_array_equal(opt.edge_i, src.edge_i)
    np.testing.assert_allclose(opt.edge_t, src.edge_t, rtol=0, atol=1e-15)
    np.testing.assert_allclose(opt.information, src.information)
    F = sesync_objective(opt, opt.rotations, opt.translations)
    assert F == pytest.approx(report["objective"], rel=1e-9)
    assert F < sesync_objective(src, src.rotations, src.translations)
    assert "certified optimal" in stdout


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0 0\nEDGE_SE2 0 1 1 0 zero 1 0 0 1 0 1\n",
         "g.g2o:3: EDGE_SE2: 'zero' is not a number"),
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0 0\nVERTEX_SE2 2 0 0 0\n"
         "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n", "disconnected: 2 components"),
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 0 0 0 0\n", "g.g2o:2: duplicate vertex id 0"),
        ("VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n", "vertex 1, which the file"),
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 -1\n",
         "not positive definite"),
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE3:QUAT 1 0 0 0 0 0 0 1\n", "mixed 2D and 3D"),
    ],
)  # fmt: skip
def test_bad_input_is_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    path = tmp_path / "g.g2o"
    path.write_text(text)
    code, _, err = run_in_process(capsys, str(path))
    assert code == 1
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and message in lines[0], err
    assert "Traceback" not in err
