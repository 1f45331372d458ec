"""``chimera info``: JSON keys and values, reported problems, fatal errors (run as a subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tiny_euroc import write_tiny_euroc

REQUIRED_KEYS = {
    "cam0_frames",
    "cam1_frames",
    "stereo_pairs",
    "imu_samples",
    "duration_s",
    "has_ground_truth",
    "has_depth",
    "has_semantics",
    "problems",
}


def run_info(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "chimera", "info", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_info_json_on_real_micro_dataset(euroc_micro: Path) -> None:
    r = run_info(euroc_micro, "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert REQUIRED_KEYS <= set(s)
    assert (s["cam0_frames"], s["cam1_frames"], s["stereo_pairs"]) == (95, 95, 95)
    assert s["imu_samples"] == 29120
    assert abs(s["duration_s"] - 94 * 0.05) < 1e-6
    assert s["has_ground_truth"] and s["ground_truth_columns"] == 8
    assert s["frames_in_ground_truth"] == 74
    assert not s["has_depth"] and not s["has_semantics"]
    assert s["problems"] == []


def test_info_reports_problems_and_prints_a_table(tmp_path: Path) -> None:
    t = write_tiny_euroc(tmp_path)
    (tmp_path / "mav0" / "cam1" / "data" / f"{t.frame_stamps[1]}.png").unlink()
    r = run_info(tmp_path, "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert (s["cam0_frames"], s["cam1_frames"], s["stereo_pairs"]) == (6, 6, 5)
    assert s["has_depth"] and s["has_semantics"] and s["labels"] == 4 and s["gt_points"] == 50
    assert s["ground_truth_columns"] == 17
    csv = tmp_path / "mav0" / "cam1" / "data.csv"
    assert (
        f"{csv}:3: image data/{t.frame_stamps[1]}.png does not exist (frame skipped)"
        in (s["problems"])
    )
    r = run_info(tmp_path)
    assert r.returncode == 0
    assert "stereo pairs" in r.stdout and "5" in r.stdout
    assert "does not exist" in r.stderr


def test_info_fatal_problem_exits_1_naming_file_and_line(tmp_path: Path) -> None:
    write_tiny_euroc(tmp_path, depth=False, semantic=False)
    imu = tmp_path / "mav0" / "imu0" / "data.csv"
    lines = imu.read_text().splitlines()
    lines[3] = lines[3] + ",1.0"
    imu.write_text("\n".join(lines) + "\n")
    r = run_info(tmp_path, "--json")
    assert r.returncode == 1
    assert r.stdout == ""
    assert f"{imu}:4: expected 7 columns" in r.stderr
    assert "Traceback" not in r.stderr


def test_info_check_images_finds_unreadable_png(tmp_path: Path) -> None:
    t = write_tiny_euroc(tmp_path, depth=False, semantic=False)
    png = tmp_path / "mav0" / "cam0" / "data" / f"{t.frame_stamps[4]}.png"
    png.write_bytes(b"\x89PNG broken")
    assert run_info(tmp_path, "--json").returncode == 0  # images are not decoded by default
    r = run_info(tmp_path, "--check-images")
    assert r.returncode == 1
    assert f"{png}: unreadable image" in r.stderr
