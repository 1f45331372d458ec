"""Every reproduction of issue 13 (hostile and broken inputs), shrunk to small generated files.

CLI cases run as a subprocess and assert: exit code 1, one ``error:`` line naming the file, no
traceback, and the child's peak RSS (``os.wait4``) under 1 GB. Big inputs are faked with sparse
files or crafted headers: the limits act on sizes and headers, before anything is read.
"""

from __future__ import annotations

import os
import re
import struct
import subprocess
import sys
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
import yaml

from chimera.config import load_section, load_yaml
from chimera.errors import ChimeraError, DataError
from chimera.io import read_g2o, read_labels_csv, read_ply, read_tum
from chimera.io.gt_points import read_gt_points
from chimera.io.limits import LIMITS
from chimera.semantics.budget import check_map_budget
from chimera.semantics.config import MappingConfig
from tiny_euroc import write_tiny_euroc

MAX_RSS_KB = 1 << 20  # 1 GB
#: Wall-time cap per CLI call; generous because the suite runs on a loaded 2-core machine.
TIMEOUT_S = 120

VERTEX = "VERTEX_SE3:QUAT {} 0 0 0 0 0 0 1\n"
INFO6 = " ".join(["1", "0", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0", "0", "0"])
INFO6 += " 1 0 0 1 0 1"


def _edge(a: str = "0", b: str = "1", q: str = "0 0 0 1", info: str = INFO6) -> str:
    return f"EDGE_SE3:QUAT {a} {b} 1 0 0 {q} {info}\n"


def run_cli(*args: str | Path, env: dict[str, str] | None = None) -> tuple[int, str, str, int]:
    """(exit code, stdout, stderr, peak RSS in kB) of ``chimera ARGS``."""
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "chimera", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "COLUMNS": "400", **(env or {})},
    )
    # the outputs are small (one error line, a table): they fit the pipes while we poll
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        if time.monotonic() - t0 > TIMEOUT_S:
            proc.kill()
            proc.wait()
            raise AssertionError(f"chimera {args} hung for {TIMEOUT_S} s")
        time.sleep(0.02)
    assert proc.stdout is not None and proc.stderr is not None
    out, err = proc.stdout.read(), proc.stderr.read()
    proc.stdout.close()
    proc.stderr.close()
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, out, err, usage.ru_maxrss


def assert_one_line_error(args: tuple, needle: str, env: dict[str, str] | None = None) -> str:
    code, out, err, rss = run_cli(*args, env=env)
    assert code == 1, (code, out, err)
    assert "Traceback" not in err and "Traceback" not in out, err
    lines = [ln for ln in err.splitlines() if ln.startswith("error: ")]  # (progress bars aside)
    assert len(lines) == 1, err
    assert needle in lines[0], lines[0]
    assert rss < MAX_RSS_KB, f"peak RSS {rss} kB"
    return lines[0]


def _png_header(width: int, height: int, depth: int = 16, color: int = 6) -> bytes:
    """A PNG signature + IHDR (+ a tiny IDAT and IEND): a decoder would allocate w x h."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", width, height, depth, color, 0, 0, 0)
    idat = zlib.compress(b"\0" * 1024)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


@pytest.fixture()
def dataset(tmp_path: Path) -> Path:
    root = tmp_path / "ds"
    write_tiny_euroc(root, n_frames=4)
    return root


# -- 1. unbounded memory: the map budget -------------------------------------------------------


def test_tiny_voxels_are_refused_before_mapping(dataset: Path, tmp_path: Path) -> None:
    for size, needle in (("1e-5", "voxel_size"), ("1e-3", "--voxel-size")):
        args = ("map", dataset, "--ground-truth-poses", "--voxel-size", size)
        assert_one_line_error((*args, "--output-dir", tmp_path / "m"), needle)


def test_budget_estimate_scales_with_the_cube_of_the_voxel_size() -> None:
    positions = np.array([[0.0, 0.0, 0.0], [2.0, 1.0, 0.5]])
    cfg = MappingConfig(voxel_size=0.05, block_size=8, max_ray_length=1.0)
    need = check_map_budget(positions, cfg, num_classes=3)
    # box 4 x 3 x 2.5 m rounded out to 0.4 m blocks: 4.0 x 3.2 x 2.8 m; 32 bytes per voxel
    assert need == pytest.approx(4.0 * 3.2 * 2.8 / 0.05**3 * 32 / 2**20, rel=1e-9)
    with pytest.raises(ChimeraError, match="max_map_memory_mb"):
        check_map_budget(positions, cfg.model_copy(update={"voxel_size": 0.001}), 3)


def test_budget_of_a_long_loop_counts_the_visited_cells_not_the_box() -> None:
    from chimera.semantics.budget import estimate_map_bytes

    side = np.linspace(0.0, 500.0, 1000)
    zeros, full = np.zeros_like(side), np.full_like(side, 500.0)
    square = np.concatenate(
        [np.column_stack(c) for c in
         ((side, zeros, zeros), (full, side, zeros), (side, full, zeros), (zeros, side, zeros))]
    )  # fmt: skip
    cfg = MappingConfig(voxel_size=0.1, block_size=8, max_ray_length=5.0)
    need, extent = estimate_map_bytes(square, cfg, num_classes=0)
    volume = need / 20 * cfg.voxel_size**3  # 5 float32 fields per voxel
    swept = 4 * 500.0 * (2 * 5.0) ** 2  # a 10 m x 10 m tube around the path, a lower bound
    assert swept < volume < 0.5 * float(np.prod(extent))


def test_config_check_rejects_an_absurd_voxel_size(tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text("mapping:\n  voxel_size: 1.0e-6\n")
    assert_one_line_error(("config", "check", cfg), "mapping.voxel_size")


# -- 2. decompression bombs --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("w", "h", "depth", "color", "needle"),
    [
        (17000, 17000, 16, 6, "more than the limit"),  # 16-bit RGBA
        (30000, 30000, 8, 0, "more than the limit"),  # grey
        (60000, 60000, 8, 0, "more than the limit"),
        (100, 100, 16, 0, "sensor.yaml says"),
    ],
)
def test_png_size_is_read_from_the_header(dataset: Path, w, h, depth, color, needle) -> None:
    png = sorted((dataset / "mav0" / "depth0" / "data").iterdir())[0]
    png.write_bytes(_png_header(w, h, depth, color))
    line = assert_one_line_error(("info", dataset, "--check-images"), needle)
    assert str(png) in line


def test_huge_sensor_resolution_is_refused(dataset: Path) -> None:
    yml = dataset / "mav0" / "cam0" / "sensor.yaml"
    text = yml.read_text()
    start = text.index("resolution:")
    end = text.index("\n", start)
    yml.write_text(text[:start] + "resolution: [20000, 20000]" + text[end:])
    assert_one_line_error(("info", dataset), "'resolution' 20000x20000 is more than the limit")


def _npz_with_member(path: Path, name: str, payload: bytes) -> None:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(f"{name}.npy", payload)


def test_npz_bomb_and_lying_headers(dataset: Path) -> None:
    npz = dataset / "semantics" / "gt_labeled_points.npz"
    header = np.lib.format.header_data_from_array_1_0(np.zeros((1, 3)))
    with zipfile.ZipFile(npz, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("points.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, {**header, "shape": (200_000, 3)})
            f.write(bytes(200_000 * 3 * 8))  # 4.8 MB of zeros, ~5 kB compressed
        zf.writestr("labels.npy", b"")
    env = {"CHIMERA_MAX_NPZ_MEMBER_BYTES": "1000000"}
    assert_one_line_error(("info", dataset), "more than the limit of 1000000", env=env)
    with zipfile.ZipFile(npz, "w") as zf:
        with zf.open("points.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, {**header, "shape": (10**12, 3)})
        zf.writestr("labels.npy", b"")
    assert_one_line_error(("info", dataset), "larger than its data")


def test_npz_string_labels_and_pickles(tmp_path: Path) -> None:
    npz = tmp_path / "p.npz"
    np.savez(npz, points=np.zeros((2, 3)), labels=np.array(["a", "b"]))
    with pytest.raises(DataError, match="expected numbers"):
        read_gt_points(npz)
    np.savez(npz, points=np.zeros((2, 3)), labels=np.array([{}, 1], dtype=object))
    with pytest.raises(DataError, match="expected numbers"):
        read_gt_points(npz)
    np.savez(npz, points=np.full((2, 3), 1e300), labels=np.zeros(2))
    with pytest.raises(DataError, match="huge"):
        read_gt_points(npz)
    np.savez(npz, points=np.zeros((2, 3)), labels=np.array([1.0, 2.0]))
    pts, labels = read_gt_points(npz)
    assert pts.dtype == np.float64 and labels.dtype == np.int64 and labels.tolist() == [1, 2]


# -- 3. hangs: only regular files are opened -----------------------------------------------------


def test_fifo_gt_points_does_not_hang_info(dataset: Path) -> None:
    npz = dataset / "semantics" / "gt_labeled_points.npz"
    npz.unlink()
    os.mkfifo(npz)
    assert_one_line_error(("info", dataset), "is a FIFO")


def test_fifo_and_dev_zero_are_refused(tmp_path: Path) -> None:
    fifo = tmp_path / "graph.g2o"
    os.mkfifo(fifo)
    assert_one_line_error(("pgo", fifo), "is a FIFO")
    assert_one_line_error(("config", "check", fifo), "is a FIFO")
    zero = tmp_path / "zero.yaml"
    zero.symlink_to("/dev/zero")
    assert_one_line_error(("config", "check", zero), "is a device")
    (tmp_path / "zero.g2o").symlink_to("/dev/zero")
    assert_one_line_error(("pgo", tmp_path / "zero.g2o"), "is a device")


# -- 6. markup injection -------------------------------------------------------------------------


def test_markup_in_paths_is_printed_literally(tmp_path: Path) -> None:
    assert_one_line_error(("info", "x[/a]y"), "x[/a]y")
    red = tmp_path / "[red]data"
    assert_one_line_error(("info", red), f"{red}: dataset folder not found")


def test_markup_in_a_g2o_tag(tmp_path: Path) -> None:
    g2o = tmp_path / "g.g2o"
    g2o.write_text("[/bold]TAG 1 2\n")
    assert_one_line_error(("pgo", g2o), "unsupported g2o tag '[/bold]TAG'")


# -- 7. containment --------------------------------------------------------------------------


def test_data_csv_entries_must_stay_inside_the_dataset(tmp_path: Path) -> None:
    dataset = tmp_path / "ds6"
    write_tiny_euroc(dataset, n_frames=6)  # 4 frames refused, 2 left to pair
    outside = tmp_path / "outside.png"
    outside.write_bytes(b"x")
    cam0 = dataset / "mav0" / "cam0"
    rows = (cam0 / "data.csv").read_text().splitlines()
    stamps = [r.split(",")[0] for r in rows[1:]]
    (cam0 / "data" / "link.png").symlink_to(outside)
    rows[1] = f"{stamps[0]},../../../../outside.png"
    rows[2] = f"{stamps[1]},{outside}"
    rows[3] = f"{stamps[2]},link.png"
    rows[4] = f"{stamps[3]},/nonexistent/abs.png"
    (cam0 / "data.csv").write_text("\n".join(rows) + "\n")
    _code, out, err, _ = run_cli("info", dataset)
    assert "Traceback" not in err
    problems = [ln for ln in err.splitlines() if "outside the dataset folder" in ln]
    assert len(problems) == 4, out
    assert f"{cam0 / 'data.csv'}:2:" in problems[0]


# -- 8/9. silently wrong results and tracebacks: every reader ----------------------------------

G2O_CASES = {
    "id 2^63": (VERTEX.format(2**63) + VERTEX.format(1) + _edge(), "2^63"),
    "id 1e300": (VERTEX.format("1e300") + VERTEX.format(1) + _edge(), "2^63"),
    "quaternion 1e200": (VERTEX.format(0) + VERTEX.format(1) + _edge(q="1e200 0 0 1"), "1e+15"),
    "quaternion 1e-200": (
        VERTEX.format(0) + VERTEX.format(1) + _edge(q="1e-200 0 0 1e-200"),
        "cannot be normalized",
    ),
    "information 1e300": (
        VERTEX.format(0) + VERTEX.format(1) + _edge(info=INFO6.replace("1", "1e300")),
        "1e+15",
    ),
    "information 1e-300": (
        VERTEX.format(0) + VERTEX.format(1) + _edge(info=INFO6.replace("1", "1e-300")),
        "not positive definite",
    ),
}


@pytest.mark.parametrize("case", G2O_CASES)
def test_g2o_numeric_validation(tmp_path: Path, case: str) -> None:
    text, needle = G2O_CASES[case]
    path = tmp_path / "g.g2o"
    path.write_text(text)
    with pytest.raises(DataError, match=re.escape(needle)) as e:
        read_g2o(path)
    assert f"{path}:" in str(e.value) and "\n" not in str(e.value)


def test_long_g2o_token_is_neither_read_whole_nor_echoed(tmp_path: Path) -> None:
    path = tmp_path / "big.g2o"
    with path.open("wb") as f:
        f.write(b"VERTEX_SE3:QUAT 0 ")
        f.truncate(200 << 20)  # a sparse 200 MB single-token line
    line = assert_one_line_error(("pgo", path), "more than the limit")
    assert len(line) < 300
    path.write_text("VERTEX_SE3:QUAT " + "9" * 100_000 + "\n")
    with pytest.raises(DataError, match="line is 100016 characters long") as e:
        read_g2o(path)
    assert len(str(e.value)) < 300


def test_huge_imu_csv_is_refused_by_size(dataset: Path) -> None:
    csv = dataset / "mav0" / "imu0" / "data.csv"
    with csv.open("ab") as f:
        f.truncate(159 << 20)
    assert_one_line_error(("info", dataset), "more than the limit")


@pytest.mark.parametrize(
    ("line", "needle"),
    [
        ("1.0 0 0 0 1e200 0 0 1", "1e+15"),
        ("1.0 0 0 0 1e-200 0 0 0", "cannot be normalized"),
        ("1.0 1e300 0 0 0 0 0 1", "1e+15"),
        ("1.0 [/x] 0 0 0 0 0 1", "not a number"),
    ],
)
def test_tum_numeric_validation(tmp_path: Path, line: str, needle: str) -> None:
    path = tmp_path / "t.tum"
    path.write_text("0.0 0 0 0 0 0 0 1\n" + line + "\n")
    with pytest.raises(DataError, match=re.escape(needle)) as e:
        read_tum(path)
    assert str(e.value).startswith(f"{path}:2:")


def test_eval_refuses_positions_1e300_instead_of_infinite_ate(tmp_path: Path) -> None:
    gt, est = tmp_path / "gt.tum", tmp_path / "est.tum"
    rows = [f"{t}.0 {t} 0 0 0 0 0 1" for t in range(5)]
    gt.write_text("\n".join(rows) + "\n")
    est.write_text("\n".join([*rows[:4], "4.0 1e300 0 0 0 0 0 1"]) + "\n")
    assert_one_line_error(("eval", "ate", gt, est, "-o", tmp_path / "e"), f"{est}:5:")


PLY_HEADER = "ply\nformat {fmt} 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n"
PLY_HEADER += "property float z\n"


def _ply(fmt: str, n: int, extra_header: str = "", body: bytes = b"") -> bytes:
    head = PLY_HEADER.format(fmt=fmt, n=n) + extra_header + "end_header\n"
    return head.encode() + body


PLY_CASES = {
    "binary with ascii body": (
        _ply("binary_little_endian", 1, body=b"0 0 0\n1 1 1\n2 2 2\n"),
        "bytes after the last element",
    ),
    "trailing bytes": (
        _ply("binary_little_endian", 1, body=np.zeros(4, "<f4").tobytes()),
        "bytes after the last element",
    ),
    "list count -3": (
        _ply("ascii", 3, "element face 1\nproperty list char int vertex_indices\n",
             b"0 0 0\n1 0 0\n0 1 0\n-3 0 1 2\n"),
        "says -3 items",
    ),
    "list count 0xFFFFFFFF": (
        _ply("binary_little_endian", 3, "element face 1\nproperty list uint int vertex_indices\n",
             np.zeros(9, "<f4").tobytes() + struct.pack("<I", 0xFFFFFFFF)),
        "ends early",
    ),
    "duplicate property": (_ply("ascii", 1, "property float x\n", b"0 0 0 0\n"), "duplicate"),
    "coordinates 1e300": (_ply("ascii", 1, body=b"1e300 0 0\n"), "huge"),
    "element count 1e12": (
        b"ply\nformat ascii 1.0\nelement vertex 1000000000000\nend_header\n",
        "more than the limit",
    ),
}  # fmt: skip


@pytest.mark.parametrize("case", PLY_CASES)
def test_ply_validation(tmp_path: Path, case: str) -> None:
    data, needle = PLY_CASES[case]
    path = tmp_path / "m.ply"
    path.write_bytes(data)
    with pytest.raises(DataError, match=needle):
        read_ply(path)


def test_binary_and_oversized_labels_csv(tmp_path: Path) -> None:
    path = tmp_path / "labels.csv"
    path.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(DataError, match="not a text file"):
        read_labels_csv(path)
    path.write_text(f"0,{'n' * (LIMITS.max_name_chars + 1)},0,0,0\n")
    with pytest.raises(DataError, match="longer than 255"):
        read_labels_csv(path)
    path.write_text("1e300,x,0,0,0\n")
    with pytest.raises(DataError, match=r"labels.csv:1: id and colour"):
        read_labels_csv(path)


def test_correspondence_index_1e20(tmp_path: Path) -> None:
    ply = tmp_path / "c.ply"
    ply.write_bytes(_ply("ascii", 3, body=b"0 0 0\n1 0 0\n0 1 0\n"))
    corr = tmp_path / "corr.csv"
    corr.write_text("0,0\n1,1\n100000000000000000000,2\n")
    out = tmp_path / "r.json"
    assert_one_line_error(("register", ply, ply, "--correspondences", corr, "--output", out),
                          f"{corr}:3: source index")  # fmt: skip


# -- 9. output paths -----------------------------------------------------------------------------


def test_outputs_that_cannot_be_written_fail_before_the_work(tmp_path: Path) -> None:
    g2o = tmp_path / "g.g2o"
    g2o.write_text(VERTEX.format(0) + VERTEX.format(1) + _edge())
    folder = tmp_path / "folder"
    folder.mkdir()
    afile = tmp_path / "file"
    afile.write_text("x")
    assert_one_line_error(("pgo", g2o, "--output", folder), "existing folder")
    assert_one_line_error(("pgo", g2o, "--report", afile / "r.json"), "existing file")
    assert_one_line_error(("config", "dump", folder), "existing folder")
    tum = tmp_path / "t.tum"
    tum.write_text("0.0 0 0 0 0 0 0 1\n1.0 1 0 0 0 0 0 1\n2.0 2 0 0 0 0 0 1\n")
    assert_one_line_error(("eval", "ate", tum, tum, "-o", afile), "is an existing file")
    ply = tmp_path / "c.ply"
    ply.write_bytes(_ply("ascii", 3, body=b"0 0 0\n1 0 0\n0 1 0\n"))
    assert_one_line_error(("register", ply, ply, "--output", folder), "existing folder")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_output_folder(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o555)
    assert_one_line_error(("config", "dump", ro / "c.yaml"), "not writable")


# -- 11. configuration files ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("mapping:\n  voxel_size: 0.1\n  voxel_size: 0.2\n", ":3: not valid YAML: duplicate key"),
        ("a: [1,\n  b: :\n", ":2: not valid YAML"),
        ("[" * 50_000, "nested too deeply"),
        ("a: &x [1]\nb: *x\n", "aliases"),
        ("!!python/object/apply:os.system ['true']\n", "not valid YAML"),
    ],
)
def test_config_yaml_errors_are_one_line_naming_the_file(tmp_path: Path, text, needle) -> None:
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(ChimeraError) as e:
        load_yaml(path)
    msg = str(e.value)
    assert msg.startswith(str(path)) and needle in msg and "\n" not in msg
    assert "<unicode string>" not in msg


def test_binary_config_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_bytes(bytes(range(256)))
    assert_one_line_error(("config", "check", path), "not a text file")


def test_map_config_accepts_a_config_dump(tmp_path: Path) -> None:
    path = tmp_path / "all.yaml"
    code, _, err, _ = run_cli("config", "dump", path)
    assert code == 0, err
    text = path.read_text().replace("voxel_size: 0.05", "voxel_size: 0.04")
    path.write_text(text)
    cfg = load_section(MappingConfig, path)
    assert cfg.voxel_size == 0.04 and cfg.max_ray_length == MappingConfig().max_ray_length


def test_synth_sensor_yaml_is_standard_yaml() -> None:
    from chimera.datasets import euroc_writer
    from chimera.datasets.generate import _rig

    cam0, _ = _rig(1.0)
    text = euroc_writer.camera_yaml(cam0, "depth", "aligned depth: mm, 0 = no hit, it's")
    data = yaml.safe_load(text.split("\n", 1)[1])  # a standard reader, OpenCV line dropped
    assert data["comment"] == "aligned depth: mm, 0 = no hit, it's"
