"""Property-based tests of every reader: for ANY input, a result or a ChimeraError, fast.

Inputs are built from each format's own vocabulary (tags, keywords, separators) mixed with
hostile numbers (1e300, 2^63, nan, -3, 0xFFFFFFFF), markup, long tokens and raw bytes, so that
hypothesis reaches the validation paths rather than failing at the first token. The default
profile runs few examples (the fast suite); ``HYPOTHESIS_PROFILE=thorough`` runs many.
"""

from __future__ import annotations

import io
import os
import resource
import tempfile
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from chimera.cli.register_cmd import read_correspondences
from chimera.config import load_yaml
from chimera.errors import ChimeraError
from chimera.io import read_camera_yaml, read_g2o, read_labels_csv, read_ply, read_tum
from chimera.io.csv_table import read_filename_csv, read_numeric_csv
from chimera.io.gt_points import read_gt_points

settings.register_profile(
    "default", max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("thorough", max_examples=2000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

#: Per-input bounds: generous for a loaded machine, tiny next to the unbounded failures.
MAX_SECONDS = 30.0  # a hang or a blow-up, not load spikes of a shared 2-core machine
MAX_RSS_GROWTH_KB = 300 << 10

NUMBERS = st.sampled_from(
    ["0", "1", "-1", "-3", "0.5", "1e300", "-1e300", "1e-300", "1e200", "nan", "inf", "-0",
     str(2**63), str(2**64), "4294967295", "1e20", "3.0000001", "0x1F", "1_000", "٣"]
) | st.integers(-(2**70), 2**70).map(str) | st.floats(allow_nan=True).map(repr)  # fmt: skip
WEIRD = st.sampled_from(["[/a]", "[red]", "#", ",", " ", "\t", "\r", "\x00", ":", "é", "\ufeff"])


def _lines(vocab: list[str], sep: str = " ") -> st.SearchStrategy[str]:
    token = st.sampled_from(vocab) | NUMBERS | WEIRD | st.text(max_size=8)
    line = st.lists(token, max_size=32).map(sep.join)
    return st.lists(line, max_size=12).map("\n".join)


G2O_TEXT = _lines(["VERTEX_SE3:QUAT", "EDGE_SE3:QUAT", "VERTEX_SE2", "EDGE_SE2", "FIX", "#"])
TUM_TEXT = _lines(["#", "1.0", "0", "1"])
CSV_TEXT = _lines(["#timestamp", "1403715273262142976", "1403715273262142977", "0.1"], sep=",")
LABELS_TEXT = _lines(["id", "name", "0", "255", "256", "wall"], sep=",")
YAML_TEXT = _lines(
    ["%YAML:1.0", "a:", "- ", "[", "]", "{", "}", "&x", "*x", "!!python/object:os.system",
     "resolution:", "T_BS:", "data:", "rate_hz:", "intrinsics:", "mapping:", "voxel_size:"]
)  # fmt: skip
PLY_HEADER = _lines(
    ["ply", "format", "ascii", "binary_little_endian", "binary_big_endian", "1.0", "element",
     "vertex", "face", "property", "float", "uchar", "int", "uint", "list", "x", "y", "z",
     "vertex_indices", "end_header", "comment"]
)  # fmt: skip


def _bounded(reader: Callable[[Path], object], data: bytes, suffix: str) -> None:
    """Run ``reader`` on ``data``: success or ChimeraError, within time and memory bounds."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"input{suffix}"
        path.write_bytes(data)
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t0 = time.perf_counter()
        try:
            reader(path)
        except ChimeraError as e:
            msg = str(e)
            assert str(path) in msg or "index" in msg, msg  # errors name the file
            assert len(msg) < 2000, "error messages never echo the whole input"
        elapsed = time.perf_counter() - t0
        assert elapsed < MAX_SECONDS, f"{elapsed:.1f} s"
        growth = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0
        assert growth < MAX_RSS_GROWTH_KB, f"peak RSS grew by {growth} kB"


def _text_or_bytes(text: st.SearchStrategy[str]) -> st.SearchStrategy[bytes]:
    return text.map(lambda s: s.encode("utf-8", "surrogatepass")) | st.binary(max_size=512)


#: Every text format: its input vocabulary, its readers, and the file suffix they expect.
TEXT_READERS: dict[str, tuple[st.SearchStrategy[str], list[Callable[[Path], object]], str]] = {
    "g2o": (G2O_TEXT, [read_g2o], ".g2o"),
    "tum": (TUM_TEXT, [read_tum], ".tum"),
    "euroc_csv_tables": (
        CSV_TEXT,
        [
            lambda p: read_numeric_csv(p, 7, "imu"),
            lambda p: read_numeric_csv(p, (17, 8), "ground truth"),
            read_filename_csv,
        ],
        ".csv",
    ),
    "labels_csv": (LABELS_TEXT, [read_labels_csv], ".csv"),
    "yaml": (YAML_TEXT, [load_yaml, read_camera_yaml], ".yaml"),
    "correspondences": (CSV_TEXT, [lambda p: read_correspondences(p, 10, 10)], ".csv"),
}


@pytest.mark.parametrize("fmt", list(TEXT_READERS))
@given(data=st.data())
def test_text_reader(fmt: str, data: st.DataObject) -> None:
    vocabulary, readers, suffix = TEXT_READERS[fmt]
    raw = data.draw(_text_or_bytes(vocabulary))
    for reader in readers:
        _bounded(reader, raw, suffix)


@given(PLY_HEADER, st.binary(max_size=256), st.booleans())
def test_ply(header: str, body: bytes, ascii_body: bool) -> None:
    head = header.encode("utf-8", "surrogatepass")
    if "end_header" not in header:
        head += b"\nend_header\n"
    data = head + (body.decode("latin-1").encode("ascii", "replace") if ascii_body else body)
    _bounded(read_ply, b"ply\n" + data, ".ply")


def _npz(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


ARRAYS = st.sampled_from(
    [np.zeros((3, 3)), np.zeros(3), np.array(["a", "b", "c"]), np.full((3, 3), 1e300),
     np.array([-1, 2, 300]), np.array([0.5, 1, 2]), np.zeros((0, 3)), np.zeros((3, 3), "f2"),
     np.array([1, 2, 3], "u1"), np.array([True, False, True])]
)  # fmt: skip


@given(
    st.dictionaries(st.sampled_from(["points", "labels", "other"]), ARRAYS, max_size=3),
    st.lists(st.tuples(st.integers(0, 4096), st.integers(0, 255)), max_size=8),
)
def test_gt_points_npz(arrays: dict[str, np.ndarray], flips: list[tuple[int, int]]) -> None:
    data = bytearray(_npz(arrays))
    for pos, value in flips:  # corrupt bytes: headers, sizes, CRCs
        if data:
            data[pos % len(data)] = value
    _bounded(read_gt_points, bytes(data), ".npz")


def test_npz_members_are_size_checked_before_decoding(tmp_path: Path) -> None:
    """A member whose .npy header claims 10^12 points costs nothing."""
    header = np.lib.format.header_data_from_array_1_0(np.zeros((1, 3)))
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w") as zf:
        with zf.open("points.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, {**header, "shape": (10**12, 3)})
        zf.writestr("labels.npy", b"")
    with pytest.raises(ChimeraError, match="larger than its data"):
        read_gt_points(path)
