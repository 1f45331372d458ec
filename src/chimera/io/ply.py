"""PLY meshes and point clouds: binary little-endian writer, ascii/binary reader.

The reader handles what mapping and registration meet in practice (Stanford scans, Open3D,
VCGLIB/MeshLab, TEASER benchmarks): any scalar vertex properties, ``red/green/blue`` colours,
triangle or polygon faces (fan-triangulated), other elements skipped. Problems name the file and,
for the header and ascii bodies, the line.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from chimera.errors import DataError
from chimera.io.atomic import atomic_open
from chimera.io.limits import LIMITS, MAX_ABS_VALUE, shorten
from chimera.io.safe_open import check_line_lengths, read_bytes
from chimera.io.tokens import to_float

#: PLY scalar type names (both spellings) → numpy type codes (endianness added later).
PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
#: numpy kind+size → the PLY name the writer uses.
NUMPY_TO_PLY = {
    "i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort",
    "i4": "int", "u4": "uint", "f4": "float", "f8": "double",
}  # fmt: skip
STRUCT_CODES = {
    "i1": "b",
    "u1": "B",
    "i2": "h",
    "u2": "H",
    "i4": "i",
    "u4": "I",
    "f4": "f",
    "f8": "d",
}
COLOR_NAMES = (
    ("red", "green", "blue"),
    ("r", "g", "b"),
    ("diffuse_red", "diffuse_green", "diffuse_blue"),
)
FACE_LIST_NAMES = ("vertex_indices", "vertex_index")
MAX_HEADER_BYTES = 1 << 20


@dataclass(frozen=True)
class PlyData:
    """A PLY's vertices (N,3) float64, triangles (M,3) int64 or None, colours (N,3) uint8 or None,
    and every other per-vertex scalar property by name (e.g. normals, confidence, label)."""

    vertices: np.ndarray
    faces: np.ndarray | None = None
    colors: np.ndarray | None = None
    vertex_properties: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.vertices)


@dataclass
class _Property:
    name: str
    dtype: str  # numpy code without endianness
    count_dtype: str | None = None  # set for list properties


@dataclass
class _Element:
    name: str
    count: int
    line: int
    properties: list[_Property] = field(default_factory=list)

    @property
    def has_lists(self) -> bool:
        return any(p.count_dtype is not None for p in self.properties)


# -- header -----------------------------------------------------------------------------


def _parse_header(path: Path, data: bytes) -> tuple[str, list[_Element], int, int]:
    """→ (format, elements, body byte offset, number of header lines)."""
    if not data.startswith(b"ply"):
        raise DataError("not a PLY file (does not start with 'ply')", path, 1)
    end = -1
    for marker in (b"end_header\n", b"end_header\r\n"):
        i = data.find(marker, 0, MAX_HEADER_BYTES)
        if i >= 0 and (end < 0 or i < end):
            end, body_start = i, i + len(marker)
    if end < 0:
        raise DataError("header has no 'end_header' line", path)
    try:
        header = data[:end].decode("ascii")
    except UnicodeDecodeError:
        raise DataError("header is not ASCII text", path) from None
    lines = header.splitlines()
    fmt = None
    elements: list[_Element] = []
    for lineno, raw in enumerate(lines[1:], start=2):
        tok = raw.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) != 3 or tok[1] not in (
                "ascii",
                "binary_little_endian",
                "binary_big_endian",
            ):
                raise DataError(f"unsupported format line {shorten(raw.strip())!r}", path, lineno)
            fmt = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3 or not (tok[2].isascii() and tok[2].isdigit()) or len(tok[2]) > 18:
                raise DataError(f"bad element line {shorten(raw.strip())!r}", path, lineno)
            if int(tok[2]) > LIMITS.max_ply_elements:
                raise DataError(
                    f"element '{shorten(tok[1])}' declares {tok[2]} items, more than the limit "
                    f"of {LIMITS.max_ply_elements}",
                    path,
                    lineno,
                )
            if any(e.name == tok[1] for e in elements):
                raise DataError(f"duplicate element '{shorten(tok[1])}'", path, lineno)
            elements.append(_Element(tok[1], int(tok[2]), lineno))
        elif tok[0] == "property":
            if not elements:
                raise DataError("property before any element", path, lineno)
            prop = _parse_property(path, tok, raw, lineno)
            if any(p.name == prop.name for p in elements[-1].properties):
                raise DataError(f"duplicate property '{shorten(prop.name)}'", path, lineno)
            if len(prop.name) > LIMITS.max_name_chars:
                raise DataError("property name is too long", path, lineno)
            elements[-1].properties.append(prop)
        else:
            raise DataError(f"unknown header keyword {shorten(tok[0])!r}", path, lineno)
    if fmt is None:
        raise DataError("header has no 'format' line", path)
    return fmt, elements, body_start, len(lines) + 1


def _parse_property(path: Path, tok: list[str], raw: str, lineno: int) -> _Property:
    if len(tok) == 5 and tok[1] == "list":
        if tok[2] not in PLY_TYPES or tok[3] not in PLY_TYPES:
            raise DataError(f"unknown type in {shorten(raw.strip())!r}", path, lineno)
        if PLY_TYPES[tok[2]][0] not in "iu":
            raise DataError("a list's count type must be an integer type", path, lineno)
        return _Property(tok[4], PLY_TYPES[tok[3]], PLY_TYPES[tok[2]])
    if len(tok) != 3 or tok[1] not in PLY_TYPES:
        raise DataError(f"bad property line {shorten(raw.strip())!r}", path, lineno)
    return _Property(tok[2], PLY_TYPES[tok[1]])


# -- bodies -------------------------------------------------------------------------------

# An element's rows: scalar properties → (count,) arrays; list properties → list of arrays.
_Rows = dict[str, "np.ndarray | list[np.ndarray]"]


def _read_binary(
    path: Path, data: bytes, offset: int, el: _Element, endian: str
) -> tuple[_Rows, int]:
    if not el.has_lists:
        dtype = np.dtype([(p.name, endian + p.dtype) for p in el.properties])
        need = el.count * dtype.itemsize
        if len(data) - offset < need:
            raise DataError(
                f"file ends early: element '{el.name}' needs {need} bytes, "
                f"{len(data) - offset} left",
                path,
            )
        arr = np.frombuffer(data, dtype, el.count, offset)
        return {p.name: arr[p.name] for p in el.properties}, offset + need
    fast = _read_binary_fixed_lists(data, offset, el, endian)
    if fast is not None:
        return fast
    return _read_binary_rows(path, data, offset, el, endian)


def _read_binary_fixed_lists(
    data: bytes, offset: int, el: _Element, endian: str
) -> tuple[_Rows, int] | None:
    """Vectorized path when every row's lists have the first row's lengths (all-triangle meshes)."""
    if el.count == 0:
        return {p.name: [] for p in el.properties}, offset
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    pos = offset
    for p in el.properties:
        if p.count_dtype is None:
            fields.append((p.name, endian + p.dtype))
            pos += np.dtype(p.dtype).itemsize
            continue
        csize = np.dtype(p.count_dtype).itemsize
        if pos + csize > len(data):
            return None
        n = int(np.frombuffer(data, endian + p.count_dtype, 1, pos)[0])
        if n < 0 or pos + csize + n * np.dtype(p.dtype).itemsize > len(data):
            return None
        fields.append((f"{p.name}__count", endian + p.count_dtype))
        fields.append((p.name, endian + p.dtype, (n,)))
        pos += csize + n * np.dtype(p.dtype).itemsize
    dtype = np.dtype(fields)
    if len(data) - offset < el.count * dtype.itemsize:
        return None
    arr = np.frombuffer(data, dtype, el.count, offset)
    out: _Rows = {}
    for p in el.properties:
        if p.count_dtype is None:
            out[p.name] = arr[p.name]
        else:
            lists = arr[p.name]
            if (arr[f"{p.name}__count"] != lists.shape[1]).any():
                return None
            out[p.name] = lists.reshape(el.count, -1)
    return out, offset + el.count * dtype.itemsize


def _read_binary_rows(
    path: Path, data: bytes, offset: int, el: _Element, endian: str
) -> tuple[_Rows, int]:
    """Row-by-row path for variable-length lists (polygon meshes)."""
    out: dict[str, list] = {p.name: [] for p in el.properties}
    try:
        for _ in range(el.count):
            for p in el.properties:
                if p.count_dtype is None:
                    size = np.dtype(p.dtype).itemsize
                    value = struct.unpack_from(endian + STRUCT_CODES[p.dtype], data, offset)[0]
                    out[p.name].append(value)
                    offset += size
                else:
                    (n,) = struct.unpack_from(endian + STRUCT_CODES[p.count_dtype], data, offset)
                    if n < 0:
                        raise DataError(
                            f"list '{p.name}' of element '{el.name}' has a negative count {n}",
                            path,
                        )
                    offset += np.dtype(p.count_dtype).itemsize
                    item = np.dtype(endian + p.dtype)
                    if offset + n * item.itemsize > len(data):
                        raise struct.error("short")
                    out[p.name].append(np.frombuffer(data, item, n, offset))
                    offset += n * item.itemsize
    except struct.error:
        raise DataError(f"file ends early inside element '{el.name}'", path) from None
    rows: _Rows = {}
    for p in el.properties:
        rows[p.name] = out[p.name] if p.count_dtype else np.asarray(out[p.name], dtype=p.dtype)
    return rows, offset


def _read_ascii(
    path: Path, lines: list[str], pos: int, el: _Element, first_line: int
) -> tuple[_Rows, int]:
    """Parse ``el.count`` non-empty lines from ``lines[pos:]``; floats are kept as float64
    because ascii files often carry more digits than their declared type."""
    rows: list[list[str]] = []
    line_numbers: list[int] = []
    while len(rows) < el.count:
        if pos >= len(lines):
            raise DataError(
                f"file ends early: element '{el.name}' needs {el.count} lines, found {len(rows)}",
                path,
            )
        tok = lines[pos].split()
        pos += 1
        if tok:
            rows.append(tok)
            line_numbers.append(first_line + pos - 1)
    out: _Rows = {}
    if not el.has_lists:
        n = len(el.properties)
        for tok, ln in zip(rows, line_numbers, strict=True):
            if len(tok) != n:
                raise DataError(f"expected {n} values for '{el.name}', got {len(tok)}", path, ln)
        table = to_float(path, rows, line_numbers).reshape(el.count, n)
        for j, p in enumerate(el.properties):
            out[p.name] = _ascii_cast(table[:, j], p.dtype)
        return out, pos
    fixed = _ascii_fixed_lists(path, rows, line_numbers, el)
    if fixed is not None:
        return fixed, pos
    lists: dict[str, list[np.ndarray]] = {p.name: [] for p in el.properties if p.count_dtype}
    scalars: dict[str, list[float]] = {p.name: [] for p in el.properties if not p.count_dtype}
    for tok, ln in zip(rows, line_numbers, strict=True):
        vals = to_float(path, [tok], [ln])
        i = 0
        for p in el.properties:
            if i >= len(vals):
                raise DataError(f"too few values for '{el.name}'", path, ln)
            if p.count_dtype is None:
                scalars[p.name].append(vals[i])
                i += 1
            else:
                n = int(vals[i]) if abs(vals[i]) < 2**31 else -1
                if n < 0 or n != vals[i] or i + 1 + n > len(vals):
                    raise DataError(f"list '{p.name}' says {n} items, line has fewer", path, ln)
                lists[p.name].append(vals[i + 1 : i + 1 + n].astype(p.dtype))
                i += 1 + n
        if i != len(vals):
            raise DataError(f"{len(vals) - i} extra values for '{el.name}'", path, ln)
    for p in el.properties:
        out[p.name] = (
            lists[p.name] if p.count_dtype else _ascii_cast(np.asarray(scalars[p.name]), p.dtype)
        )
    return out, pos


def _ascii_fixed_lists(
    path: Path, rows: list[list[str]], line_numbers: list[int], el: _Element
) -> _Rows | None:
    """Vectorized path when every row has the first row's list lengths (all-triangle meshes)."""
    if not rows or len({len(r) for r in rows}) != 1:
        return None
    first = to_float(path, rows[:1], line_numbers[:1])
    layout: list[tuple[_Property, int, int]] = []  # property, column, list length (-1: scalar)
    col = 0
    for p in el.properties:
        if col >= len(first):
            return None
        if p.count_dtype is not None and not 0 <= first[col] < len(first):
            return None
        n = -1 if p.count_dtype is None else int(first[col])
        layout.append((p, col, n))
        col += 1 + max(n, 0)
    if col != len(first):
        return None
    table = to_float(path, rows, line_numbers).reshape(len(rows), -1)
    out: _Rows = {}
    for p, c, n in layout:
        if n < 0:
            out[p.name] = _ascii_cast(table[:, c], p.dtype)
        elif (table[:, c] != n).any():
            return None
        else:
            out[p.name] = table[:, c + 1 : c + 1 + n].astype(p.dtype)
    return out


def _ascii_cast(values: np.ndarray, code: str) -> np.ndarray:
    return values if code[0] == "f" else values.astype(code)


# -- assembling -----------------------------------------------------------------------------


def _triangles(path: Path, rows: _Rows, el: _Element, n_vertices: int) -> np.ndarray:
    name = next((p.name for p in el.properties if p.name in FACE_LIST_NAMES), None)
    if name is None:
        raise DataError(f"face element has no '{FACE_LIST_NAMES[0]}' list property", path, el.line)
    lists = rows[name]
    if isinstance(lists, np.ndarray) and lists.ndim == 2 and lists.shape[1] == 3:
        tris = lists.astype(np.int64)
    else:
        tris_list = []
        for k, poly in enumerate(lists):
            if len(poly) < 3:
                raise DataError(f"face {k} has {len(poly)} vertices (need >= 3)", path)
            idx = np.asarray(poly, dtype=np.int64)
            fan = np.column_stack([np.full(len(idx) - 2, idx[0]), idx[1:-1], idx[2:]])
            tris_list.append(fan)
        tris = np.concatenate(tris_list) if tris_list else np.zeros((0, 3), np.int64)
    bad = np.flatnonzero((tris < 0).any(axis=1) | (tris >= n_vertices).any(axis=1))
    if bad.size:
        raise DataError(
            f"triangle {int(bad[0])} references vertex {tris[bad[0]].tolist()} but there are "
            f"only {n_vertices} vertices",
            path,
        )
    return tris


def _assemble(path: Path, elements: list[_Element], rows: dict[str, _Rows]) -> PlyData:
    vertex_el = next((e for e in elements if e.name == "vertex"), None)
    if vertex_el is None:
        raise DataError("no 'vertex' element", path)
    v = rows["vertex"]
    names = [p.name for p in vertex_el.properties]
    if not {"x", "y", "z"} <= set(names):
        raise DataError("vertex element lacks x, y, z properties", path, vertex_el.line)
    if vertex_el.has_lists:
        raise DataError("list properties on vertices are not supported", path, vertex_el.line)
    xyz = np.column_stack([np.asarray(v[c], dtype=np.float64) for c in "xyz"])
    bad = np.flatnonzero(~(np.abs(xyz) <= MAX_ABS_VALUE).all(axis=1))
    if bad.size:
        raise DataError(
            f"vertex {int(bad[0])} has a NaN, infinite or huge (> {MAX_ABS_VALUE:g}) coordinate "
            f"({bad.size} such vertices)",
            path,
        )
    used = {"x", "y", "z"}
    colors = None
    for trio in COLOR_NAMES:
        if set(trio) <= set(names):
            cols = np.column_stack([np.asarray(v[c]) for c in trio])
            if cols.dtype.kind == "f":
                cols = np.round(np.clip(cols, 0.0, 1.0) * 255.0)
            colors = np.clip(cols, 0, 255).astype(np.uint8)
            used |= set(trio)
            break
    extra = {n: np.asarray(v[n]) for n in names if n not in used}
    extra = {n: a.astype(a.dtype.newbyteorder("=")) for n, a in extra.items()}
    faces = None
    face_el = next((e for e in elements if e.name == "face"), None)
    if face_el is not None:
        faces = _triangles(path, rows["face"], face_el, len(xyz))
    return PlyData(xyz, faces, colors, extra)


def read_ply(path: str | Path) -> PlyData:
    """Read an ascii or binary PLY mesh or point cloud; every problem names the file."""
    path = Path(path)
    data = read_bytes(path, LIMITS.max_binary_bytes)
    fmt, elements, offset, n_header_lines = _parse_header(path, data)
    rows: dict[str, _Rows] = {}
    if fmt == "ascii":
        if len(data) > LIMITS.max_text_bytes:
            raise DataError(
                f"ascii PLY is {len(data)} bytes, more than the text limit of "
                f"{LIMITS.max_text_bytes}",
                path,
            )
        check_line_lengths(path, data)
        try:
            lines = data[offset:].decode("ascii").splitlines()
        except UnicodeDecodeError:
            raise DataError("ascii PLY body contains non-ASCII bytes", path) from None
        pos = 0
        for el in elements:
            rows[el.name], pos = _read_ascii(path, lines, pos, el, n_header_lines + 1)
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        for el in elements:
            rows[el.name], offset = _read_binary(path, data, offset, el, endian)
        if offset != len(data):
            raise DataError(
                f"{len(data) - offset} bytes after the last element (a body in another format "
                "than the header's, or a wrong element count)",
                path,
            )
    return _assemble(path, elements, rows)


# -- writing ---------------------------------------------------------------------------------


def write_ply(
    path: str | Path,
    vertices: np.ndarray,
    faces: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    vertex_properties: dict[str, np.ndarray] | None = None,
) -> None:
    """Write a binary little-endian PLY atomically.

    Vertices keep their precision (float32 → ``float``, otherwise ``double``); ``faces`` (M,3)
    are triangles; ``colors`` (N,3) uint8; ``vertex_properties`` adds named per-vertex scalars
    (int64/bool are stored as int/uchar).
    """
    v = np.asarray(vertices)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must be (N, 3), got {v.shape}")
    n = len(v)
    vtype = "f4" if v.dtype == np.float32 else "f8"
    fields: list[tuple[str, str]] = [(c, "<" + vtype) for c in "xyz"]
    columns: dict[str, np.ndarray] = {"x": v[:, 0], "y": v[:, 1], "z": v[:, 2]}
    if colors is not None:
        c = np.asarray(colors)
        if c.shape != (n, 3):
            raise ValueError(f"colors must be ({n}, 3), got {c.shape}")
        if c.dtype != np.uint8:
            if c.dtype.kind not in "iu" or c.min(initial=0) < 0 or c.max(initial=0) > 255:
                raise ValueError("colors must be uint8 (0..255)")
            c = c.astype(np.uint8)
        for j, name in enumerate(("red", "green", "blue")):
            fields.append((name, "u1"))
            columns[name] = c[:, j]
    for name, values in (vertex_properties or {}).items():
        a = _storable(name, np.asarray(values), n)
        if name in columns or not name.isidentifier():
            raise ValueError(f"vertex property name {name!r} is reserved or not a plain word")
        fields.append((name, a.dtype.str))
        columns[name] = a
    vert = np.empty(n, dtype=np.dtype(fields))
    for name, values in columns.items():
        vert[name] = values
    f_arr = None
    if faces is not None:
        f_arr = np.asarray(faces)
        if f_arr.ndim != 2 or f_arr.shape[1] != 3 or f_arr.dtype.kind not in "iu":
            raise ValueError(f"faces must be (M, 3) integers, got {f_arr.shape} {f_arr.dtype}")
        if f_arr.size and (f_arr.min() < 0 or f_arr.max() >= n):
            raise ValueError(f"faces reference vertices outside 0..{n - 1}")
    header = ["ply", "format binary_little_endian 1.0", "comment written by chimera"]
    header.append(f"element vertex {n}")
    header += [f"property {NUMPY_TO_PLY[np.dtype(t).str[1:]]} {name}" for name, t in fields]
    if f_arr is not None:
        header += [f"element face {len(f_arr)}", "property list uchar int vertex_indices"]
    header.append("end_header")
    with atomic_open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(vert.tobytes())
        if f_arr is not None:
            tri = np.empty(len(f_arr), dtype=np.dtype([("n", "u1"), ("i", "<i4", (3,))]))
            tri["n"] = 3
            tri["i"] = f_arr
            f.write(tri.tobytes())


def _storable(name: str, a: np.ndarray, n: int) -> np.ndarray:
    """A per-vertex column as a little-endian type PLY can hold."""
    if a.shape != (n,):
        raise ValueError(f"vertex property {name!r} must have shape ({n},), got {a.shape}")
    if a.dtype == np.bool_:
        return a.astype("u1")
    if a.dtype.kind in "iu" and a.dtype.itemsize == 8:
        if a.size and (a.min() < np.iinfo(np.int32).min or a.max() > np.iinfo(np.int32).max):
            raise ValueError(f"vertex property {name!r} does not fit in 32-bit PLY integers")
        return a.astype("<i4")
    if a.dtype.kind not in "iuf" or a.dtype.str[1:] not in NUMPY_TO_PLY:
        raise ValueError(f"vertex property {name!r} has unsupported dtype {a.dtype}")
    return a.astype(a.dtype.newbyteorder("<"), copy=False)
