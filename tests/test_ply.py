"""PLY: binary round trip with colours, faces and extra properties; ascii/binary readers; errors."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from chimera.errors import DataError
from chimera.io import read_ply, write_ply


def _mesh(n: int = 40, m: int = 70, seed: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return (
        rng.normal(size=(n, 3)),
        rng.integers(0, n, (m, 3)),
        rng.integers(0, 256, (n, 3)).astype(np.uint8),
    )


def test_round_trip_mesh_with_colours_and_properties(tmp_path: Path) -> None:
    v, f, c = _mesh()
    rng = np.random.default_rng(3)
    props = {
        "confidence": rng.random(len(v)).astype(np.float32),
        "label": rng.integers(0, 20, len(v)).astype(np.uint8),
        "segment": rng.integers(-5, 1000, len(v)),  # int64 → stored as int32
        "observed": rng.random(len(v)) > 0.5,  # bool → uchar
    }
    path = tmp_path / "sub" / "mesh.ply"
    write_ply(path, v, f, c, props)
    assert path.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
    back = read_ply(path)
    np.testing.assert_array_equal(back.vertices, v)  # float64 is written as double
    np.testing.assert_array_equal(back.faces, f)
    np.testing.assert_array_equal(back.colors, c)
    assert list(back.vertex_properties) == list(props)
    np.testing.assert_array_equal(back.vertex_properties["confidence"], props["confidence"])
    np.testing.assert_array_equal(back.vertex_properties["label"], props["label"])
    np.testing.assert_array_equal(back.vertex_properties["segment"], props["segment"])
    np.testing.assert_array_equal(back.vertex_properties["observed"], props["observed"])
    assert back.vertex_properties["label"].dtype == np.uint8
    expected_size = len(v) * (3 * 8 + 3 + 4 + 1 + 4 + 1) + len(f) * 13
    assert path.stat().st_size - path.read_bytes().index(b"end_header\n") - 11 == expected_size


def test_round_trip_float32_point_cloud(tmp_path: Path) -> None:
    v = np.random.default_rng(4).normal(size=(100, 3)).astype(np.float32)
    write_ply(tmp_path / "c.ply", v)
    assert b"property float x" in (tmp_path / "c.ply").read_bytes()
    back = read_ply(tmp_path / "c.ply")
    assert back.faces is None and back.colors is None and back.vertex_properties == {}
    np.testing.assert_array_equal(back.vertices, v.astype(np.float64))


def test_empty_mesh(tmp_path: Path) -> None:
    write_ply(tmp_path / "e.ply", np.zeros((0, 3)), np.zeros((0, 3), dtype=int))
    back = read_ply(tmp_path / "e.ply")
    assert back.vertices.shape == (0, 3) and back.faces is not None and back.faces.shape == (0, 3)


ASCII_QUAD = """ply
format ascii 1.0
comment a unit square as one quad and a triangle, with colours as floats
element vertex 5
property double x
property double y
property double z
property float red
property float green
property float blue
property float nx
element face 2
property list uchar int vertex_indices
element edge 1
property int vertex1
property int vertex2
end_header
0 0 0 1 0 0 0.5
1 0 0 0 1 0 0.25
1 1 0 0 0 1 0.125
0 1 0 1 1 1 0
0.123456789012345678 2 3 0 0 0 1

4 0 1 2 3
3 1 2 4
0 1
"""


def test_ascii_polygons_float_colours_and_other_elements(tmp_path: Path) -> None:
    path = tmp_path / "quad.ply"
    path.write_text(ASCII_QUAD)
    d = read_ply(path)
    assert len(d) == 5
    assert d.vertices[4, 0] == 0.123456789012345678  # ascii keeps every digit
    np.testing.assert_array_equal(d.faces, [[0, 1, 2], [0, 2, 3], [1, 2, 4]])  # quad fanned
    np.testing.assert_array_equal(d.colors[:4], [[255, 0, 0], [0, 255, 0], [0, 0, 255], [255] * 3])
    np.testing.assert_array_equal(d.vertex_properties["nx"], [0.5, 0.25, 0.125, 0, 1])


def test_big_endian_and_variable_length_binary_faces(tmp_path: Path) -> None:
    v = np.zeros(4, dtype=[("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("label", ">u2")])
    v["x"], v["y"], v["label"] = [0, 1, 1, 0], [0, 0, 1, 1], [7, 300, 0, 65535]
    header = (
        b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty float x\n"
        b"property float y\nproperty float z\nproperty ushort label\nelement face 2\n"
        b"property list uchar int vertex_indices\nproperty uchar flag\nend_header\n"
    )
    faces = (
        bytes([4]) + np.array([0, 1, 2, 3], ">i4").tobytes() + b"\x07"
        + bytes([3]) + np.array([0, 2, 1], ">i4").tobytes() + b"\x01"
    )  # fmt: skip
    path = tmp_path / "be.ply"
    path.write_bytes(header + v.tobytes() + faces)
    d = read_ply(path)
    np.testing.assert_array_equal(d.vertices[:, 0], [0, 1, 1, 0])
    np.testing.assert_array_equal(d.vertices[:, 1], [0, 0, 1, 1])
    np.testing.assert_array_equal(d.faces, [[0, 1, 2], [0, 2, 3], [0, 2, 1]])
    label = d.vertex_properties["label"]
    assert label.dtype == np.uint16 and label.dtype.isnative
    np.testing.assert_array_equal(label, [7, 300, 0, 65535])


# -- errors ------------------------------------------------------------------------------

HEADER = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
BAD_FILES = {
    "not ply": (b"solid stl\n", 1, "not a PLY file"),
    "no end_header": (b"ply\nformat ascii 1.0\nelement vertex 1\n", None, "no 'end_header'"),
    "bad format": (b"ply\nformat binary_middle_endian 1.0\nend_header\n", 2, "unsupported format"),
    "unknown keyword": (
        b"ply\nformat ascii 1.0\nelemnt vertex 1\nend_header\n",
        3,
        "unknown header",
    ),
    "bad count": (b"ply\nformat ascii 1.0\nelement vertex many\nend_header\n", 3, "bad element"),
    "bad type": (
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nend_header\n",
        4,
        "bad property",
    ),
    "no xyz": ((HEADER + "property float w\nend_header\n1 2 3\n4 5 6\n").encode(), 3, "x, y, z"),
    "ascii short row": (
        (HEADER + "property float z\nend_header\n1 2 3\n4 5\n").encode(),
        9,
        "expected 3 values",
    ),
    "ascii text": ((HEADER + "property float z\nend_header\n1 2 3\n4 b 6\n").encode(), 9, "'b'"),
    "ascii truncated": ((HEADER + "property float z\nend_header\n1 2 3\n").encode(), None, "ends"),
    "nan vertex": (
        (HEADER + "property float z\nend_header\n1 2 3\n4 nan 6\n").encode(),
        None,
        "NaN",
    ),
    "no vertex element": (b"ply\nformat ascii 1.0\nend_header\n", None, "no 'vertex'"),
    "binary truncated": (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
        b"property float y\nproperty float z\nend_header\n" + bytes(20),
        None,
        "file ends early",
    ),
    "face out of range": (
        (
            HEADER + "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
            "end_header\n1 2 3\n4 5 6\n3 0 1 2\n"
        ).encode(),
        None,
        "references vertex [0, 1, 2] but there are only 2",
    ),
    "face list too short": (
        (
            HEADER + "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
            "end_header\n1 2 3\n4 5 6\n3 0 1\n"
        ).encode(),
        12,
        "says 3 items",
    ),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_malformed_file_names_file_and_line(tmp_path: Path, case: str) -> None:
    content, line, message = BAD_FILES[case]
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(DataError) as info:
        read_ply(path)
    assert info.value.path == path and info.value.line == line
    assert message in str(info.value)


def test_missing_file() -> None:
    with pytest.raises(DataError, match=r"nope\.ply: file not found"):
        read_ply("nope.ply")


def test_writer_rejects_bad_arrays(tmp_path: Path) -> None:
    v, f, c = _mesh()
    with pytest.raises(ValueError, match="vertices must be"):
        write_ply(tmp_path / "x.ply", v[:, :2])
    with pytest.raises(ValueError, match="faces reference vertices"):
        write_ply(tmp_path / "x.ply", v, f + len(v))
    with pytest.raises(ValueError, match="colors must be"):
        write_ply(tmp_path / "x.ply", v, f, c[:5])
    with pytest.raises(ValueError, match="must have shape"):
        write_ply(tmp_path / "x.ply", v, vertex_properties={"a": np.zeros(3)})
    with pytest.raises(ValueError, match="reserved"):
        write_ply(tmp_path / "x.ply", v, vertex_properties={"x": np.zeros(len(v))})
    assert not (tmp_path / "x.ply").exists()


# -- real files --------------------------------------------------------------------------


def test_stanford_bunny(shared_data: Callable[..., Path]) -> None:
    d = read_ply(shared_data("registration", "bunny", "bun_zipper_res3.ply"))
    assert d.vertices.shape == (1889, 3) and d.faces is not None and d.faces.shape == (3851, 3)
    np.testing.assert_allclose(d.vertices[0], [-0.0369122, 0.127512, 0.00276757])
    np.testing.assert_allclose(d.vertex_properties["confidence"][0], 0.850855)
    assert d.faces.max() < 1889


def test_teaser_benchmark_clouds(shared_data: Callable[..., Path]) -> None:
    folder = shared_data("registration", "teaser_benchmark_synthetic", "benchmark_1")
    src, dst = read_ply(folder / "src.ply"), read_ply(folder / "dst.ply")
    assert src.vertices.shape == dst.vertices.shape == (10, 3) and src.faces is None
    first = (folder / "src.ply").read_text().split("end_header\n")[1].split()
    np.testing.assert_array_equal(src.vertices[0], [float(x) for x in first[:3]])


def test_binary_mesh_with_colours(shared_data: Callable[..., Path], tmp_path: Path) -> None:
    d = read_ply(shared_data("rgbd_tsdf", "replica_office0_nvblox", "office0_mesh.ply"))
    assert d.vertices.shape == (25149, 3) and d.faces is not None and d.faces.shape == (50000, 3)
    assert d.colors is not None and "alpha" in d.vertex_properties
    write_ply(tmp_path / "copy.ply", d.vertices, d.faces, d.colors)
    back = read_ply(tmp_path / "copy.ply")
    np.testing.assert_array_equal(back.faces, d.faces)
    np.testing.assert_array_equal(back.colors, d.colors)
