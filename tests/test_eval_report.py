"""report.md / report.html carry the same numbers and figures; the HTML is self-contained."""

from __future__ import annotations

import base64
import re
from pathlib import Path

import numpy as np

from chimera.core.geometry import make_pose, so3_exp
from chimera.core.trajectory import Trajectory
from chimera.eval import ate, evaluate_map, perturb_trajectory, rpe
from chimera.eval.report import write_report


def test_report_markdown_and_html(tmp_path: Path) -> None:
    t = np.arange(0.0, 40.0, 0.05)
    pos = np.stack([np.cos(0.2 * t), np.sin(0.3 * t), 0.1 * t], axis=1)
    gt = Trajectory.from_poses(t, make_pose(so3_exp(np.outer(t, [0, 0, 0.1])), pos))
    est = perturb_trajectory(gt, seed=3)
    trajectories = [("vio", ate(gt, est)), ("vio drift", rpe(gt, est, 1.0, "s"))]
    grid = np.stack(np.meshgrid(np.arange(10.0), np.arange(10.0)), -1).reshape(-1, 2) * 0.02
    pts = np.column_stack([grid, np.zeros(len(grid))])
    labels = np.ones(len(pts), dtype=int)
    map_metrics = evaluate_map(pts, labels, pts, labels, class_names={1: "wall"})
    files = write_report(
        tmp_path,
        metrics={"map": map_metrics.summary(), "note": "a <synthetic> run"},
        trajectories=trajectories,
        timing={"frontend": 3.0, "backend": 1.0},
        info={"dataset": "room_seed3", "frames": 800},
    )
    md = files.markdown.read_text()
    page = files.html.read_text()
    rmse = f"{trajectories[0][1].stats['rmse']:.6g}"
    assert f"| vio | ATE | se3 | {rmse} |" in md
    assert rmse in page
    assert "| class_iou.1:wall | 1 |" in md and "| frontend | 3.000 | 75.0 % |" in md
    for png in files.images:
        assert png.read_bytes()[:4] == b"\x89PNG"
        assert f"]({png.name})" in md
    embedded = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(embedded) == len(files.images) == 3
    assert base64.b64decode(embedded[0])[:4] == b"\x89PNG"
    assert "a &lt;synthetic&gt; run" in page and "<synthetic>" not in page
