"""g2o pose graphs (SE2 and SE3:QUAT) with strict, line-numbered validation.

GTSAM's reader turns a malformed line into a NaN factor without a word, so every line is checked
here: token count, numbers, finite values, unit-normalizable quaternions, positive-definite
information blocks, duplicate vertices, edges to missing vertices and mixed 2D/3D content.

Accepted tags: ``VERTEX_SE2``, ``EDGE_SE2``, ``VERTEX_SE3:QUAT``, ``EDGE_SE3:QUAT``. ``FIX id``
lines (g2o's gauge anchor) are accepted and ignored: the pose-graph cost is gauge invariant and the
solvers choose their own anchor. Blank lines and ``#`` comments are skipped; any other tag is an
error, because silently dropping, e.g., landmark edges would change the problem.

Files that hold only edges (several SE-Sync benchmark graphs do) are accepted: the vertices are the
ids the edges mention and their initial estimate is dead reckoning along a breadth-first spanning
tree of the edges (``PoseGraph.estimate_from_file`` is then False).
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np

from chimera.core.pose_graph import PoseGraph
from chimera.errors import DataError
from chimera.io.atomic import atomic_open
from chimera.io.limits import MAX_ABS_VALUE, shorten
from chimera.io.safe_open import read_text
from chimera.io.tokens import to_float

_VERTEX = {2: "VERTEX_SE2", 3: "VERTEX_SE3:QUAT"}
_EDGE = {2: "EDGE_SE2", 3: "EDGE_SE3:QUAT"}
_DIM_OF_TAG = {"VERTEX_SE2": 2, "EDGE_SE2": 2, "VERTEX_SE3:QUAT": 3, "EDGE_SE3:QUAT": 3}
# number of numeric fields after the tag (ids included)
_FIELDS = {"VERTEX_SE2": 4, "EDGE_SE2": 11, "VERTEX_SE3:QUAT": 8, "EDGE_SE3:QUAT": 30}
_IGNORED_TAGS = {"FIX"}
#: Smallest eigenvalue accepted in an information block: below it float64 products underflow.
MIN_INFORMATION = 1e-30


def _rot2(theta: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _quat_xyzw_to_matrix(q: np.ndarray, path: Path, lines: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        norms = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(~((norms > 1e-9) & (norms < 1e9)))
    if len(bad):
        raise DataError(
            f"quaternion norm {norms[bad[0]]:.3g} cannot be normalized (zero norm or overflow)",
            path,
            int(lines[bad[0]]),
        )
    from scipy.spatial.transform import Rotation  # here: ~0.4 s of imports `chimera vio` skips

    return Rotation.from_quat(q / norms[:, None]).as_matrix()


def _upper_to_full(values: np.ndarray, k: int) -> np.ndarray:
    iu = np.triu_indices(k)
    full = np.zeros((len(values), k, k))
    full[:, iu[0], iu[1]] = values
    full[:, iu[1], iu[0]] = values
    return full


def _check_information(info: np.ndarray, dim: int, tag: str, path: Path, lines: np.ndarray) -> None:
    """The translational and rotational diagonal blocks must be positive definite.

    Only the blocks are required: SE-Sync's weights use nothing else, and the full 6x6 matrix of
    some public benchmark graphs (cubicle) is indefinite through its cross terms.
    """
    for name, block in (
        ("translational", info[:, :dim, :dim]),
        ("rotational", info[:, dim:, dim:]),
    ):
        scale = np.abs(block).max(axis=(1, 2))
        unit = block / np.where(scale > 0, scale, 1.0)[:, None, None]
        try:
            min_eig = np.linalg.eigvalsh(unit)[:, 0] * scale
        except np.linalg.LinAlgError:
            raise DataError(f"{tag}: {name} information block is degenerate", path) from None
        bad = np.flatnonzero(~((min_eig > 1e-12 * scale) & (min_eig > MIN_INFORMATION)))
        if len(bad):
            e = int(bad[0])
            raise DataError(
                f"{tag}: {name} information block is not positive definite "
                f"(smallest eigenvalue {min_eig[e]:.3g})",
                path,
                int(lines[e]),
            )


def _numbers(rows: list[list[str]], lines: list[int], tag: str, path: Path) -> np.ndarray:
    """Tokens → float array, naming the first bad line (wrong count, not a number, not finite)."""
    want = _FIELDS[tag]
    for toks, ln in zip(rows, lines, strict=True):
        if len(toks) != want:
            raise DataError(f"{tag} needs {want} values after the tag, found {len(toks)}", path, ln)
    arr = to_float(path, rows, lines, lambda tok: f"{tag}: {shorten(tok)!r} is not a number")
    arr = arr.reshape(len(rows), want)
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        raise DataError(f"{tag}: non-finite value", path, lines[int(np.argmin(finite))])
    n_ids = 2 if tag.startswith("EDGE") else 1
    ids = arr[:, :n_ids]
    wrong = (ids != np.round(ids)) | (ids < 0) | (ids >= 2.0**63)
    if np.any(wrong):
        bad = int(np.flatnonzero(np.any(wrong, axis=1))[0])
        raise DataError(
            f"{tag}: vertex ids must be non-negative integers below 2^63", path, lines[bad]
        )
    huge = (np.abs(arr[:, n_ids:]) > MAX_ABS_VALUE).any(axis=1)
    if huge.any():
        raise DataError(
            f"{tag}: value larger than {MAX_ABS_VALUE:g} in magnitude",
            path,
            lines[int(np.argmax(huge))],
        )
    return arr


def _int_ids(rows: list[list[str]], lines: list[int], n_ids: int, path: Path) -> np.ndarray:
    """Ids parsed as integers (float parsing loses precision above 2**53, e.g. GTSAM symbols)."""
    ids = [[int(t) if t.isdigit() else int(float(t)) for t in r[:n_ids]] for r in rows]
    for r, ln in zip(ids, lines, strict=True):
        if any(i >= 2**63 for i in r):
            raise DataError("vertex ids must be integers in 0..2^63-1", path, ln)
    return np.array(ids, dtype=np.int64).reshape(len(rows), n_ids)


def read_g2o(path: str | Path) -> PoseGraph:
    """Read a 2D or 3D g2o pose graph; any problem is a DataError naming the file and line."""
    path = Path(path)
    text = read_text(path)
    groups: dict[str, tuple[list[list[str]], list[int]]] = {t: ([], []) for t in _FIELDS}
    dim: int | None = None
    dim_line = 0
    for ln, raw in enumerate(text.splitlines(), start=1):
        toks = raw.split()
        if not toks or toks[0].startswith("#"):
            continue
        tag = toks[0]
        if tag in _IGNORED_TAGS:
            continue
        if tag not in _FIELDS:
            raise DataError(f"unsupported g2o tag {shorten(tag)!r}", path, ln)
        tdim = _DIM_OF_TAG[tag]
        if dim is None:
            dim, dim_line = tdim, ln
        elif tdim != dim:
            raise DataError(
                f"mixed 2D and 3D content: {tag} after a {dim}D element on line {dim_line}",
                path,
                ln,
            )
        groups[tag][0].append(toks[1:])
        groups[tag][1].append(ln)
    if dim is None:
        raise DataError("no vertices or edges found", path)

    vtag, etag = _VERTEX[dim], _EDGE[dim]
    vrows, vlines = groups[vtag]
    erows, elines = groups[etag]
    if not erows and not vrows:
        raise DataError("no vertices or edges found", path)
    varr = _numbers(vrows, vlines, vtag, path) if vrows else np.zeros((0, _FIELDS[vtag]))
    earr = _numbers(erows, elines, etag, path) if erows else np.zeros((0, _FIELDS[etag]))
    vids = _int_ids(vrows, vlines, 1, path)[:, 0] if vrows else np.zeros(0, np.int64)
    eids = _int_ids(erows, elines, 2, path) if erows else np.zeros((0, 2), np.int64)
    vlines_a = np.asarray(vlines, dtype=np.int64)
    elines_a = np.asarray(elines, dtype=np.int64)

    # edges
    k = 3 if dim == 2 else 6
    if dim == 2:
        edge_t = earr[:, 2:4].copy()
        edge_R = _rot2(earr[:, 4])
        info = _upper_to_full(earr[:, 5:11], 3)
    else:
        edge_t = earr[:, 2:5].copy()
        edge_R = _quat_xyzw_to_matrix(earr[:, 5:9], path, elines_a)
        info = _upper_to_full(earr[:, 9:30], 6)
    if len(info):
        _check_information(info, dim, etag, path, elines_a)
    self_loops = np.flatnonzero(eids[:, 0] == eids[:, 1])
    if len(self_loops):
        raise DataError(f"{etag}: edge from a vertex to itself", path, int(elines_a[self_loops[0]]))

    # vertices
    estimate_from_file = len(vids) > 0
    if estimate_from_file:
        order = np.argsort(vids, kind="stable")
        sorted_ids = vids[order]
        dup = np.flatnonzero(sorted_ids[1:] == sorted_ids[:-1])
        if len(dup):
            first, second = sorted(vlines_a[order[dup[0] : dup[0] + 2]])
            raise DataError(
                f"duplicate vertex id {sorted_ids[dup[0]]} (first on line {first})",
                path,
                int(second),
            )
        if dim == 2:
            trans = varr[order, 1:3]
            rots = _rot2(varr[order, 3])
        else:
            trans = varr[order, 1:4]
            rots = _quat_xyzw_to_matrix(varr[order, 4:8], path, vlines_a[order])
        if len(eids):
            pos = np.searchsorted(sorted_ids, eids)
            known = sorted_ids[np.minimum(pos, len(sorted_ids) - 1)] == eids
            if not known.all():
                e, c = np.argwhere(~known)[0]
                raise DataError(
                    f"{etag}: edge to vertex {eids[e, c]}, which the file does not define",
                    path,
                    int(elines_a[e]),
                )
    else:
        sorted_ids = np.unique(eids)
        rots = np.broadcast_to(np.eye(dim), (len(sorted_ids), dim, dim)).copy()
        trans = np.zeros((len(sorted_ids), dim))

    graph = PoseGraph(
        dim=dim,
        vertex_ids=sorted_ids,
        rotations=rots,
        translations=trans,
        edge_i=eids[:, 0].copy(),
        edge_j=eids[:, 1].copy(),
        edge_R=edge_R,
        edge_t=edge_t,
        information=info.reshape(-1, k, k),
        estimate_from_file=estimate_from_file,
        source=path,
        edge_lines=elines_a,
    )
    if not estimate_from_file:
        R, t = spanning_tree_estimate(graph)
        graph.rotations, graph.translations = R, t
    return graph


def spanning_tree_estimate(graph: PoseGraph) -> tuple[np.ndarray, np.ndarray]:
    """Dead reckoning along a breadth-first spanning tree of the edges (each component rooted at
    its smallest id, at the identity). Lowest-index edges are preferred, so the odometry chain of
    a typical SLAM graph is followed before loop closures."""
    n, d = graph.num_poses, graph.dim
    ei, ej = graph.edge_index()
    adj: list[list[tuple[int, int, bool]]] = [[] for _ in range(n)]
    for e, (a, b) in enumerate(zip(ei.tolist(), ej.tolist(), strict=True)):
        adj[a].append((b, e, True))
        adj[b].append((a, e, False))
    R = np.broadcast_to(np.eye(d), (n, d, d)).copy()
    t = np.zeros((n, d))
    seen = np.zeros(n, bool)
    for root in range(n):
        if seen[root]:
            continue
        seen[root] = True
        queue = deque([root])
        while queue:
            a = queue.popleft()
            for b, e, forward in adj[a]:
                if seen[b]:
                    continue
                seen[b] = True
                Re, te = graph.edge_R[e], graph.edge_t[e]
                if forward:  # T_b = T_a * T_e
                    R[b] = R[a] @ Re
                    t[b] = t[a] + R[a] @ te
                else:  # T_b = T_a * T_e^-1
                    R[b] = R[a] @ Re.T
                    t[b] = t[a] - R[b] @ te
                queue.append(b)
    return R, t


def _fmt(values: np.ndarray) -> list[str]:
    return [" ".join(repr(float(x)) for x in row) for row in values]


def write_g2o(path: str | Path, graph: PoseGraph) -> None:
    """Write vertices (current estimate) then edges, every float at full precision, atomically."""
    d = graph.dim
    iu = np.triu_indices(3 if d == 2 else 6)
    ids = [str(int(x)) for x in graph.vertex_ids]
    if d == 2:
        th = np.arctan2(graph.rotations[:, 1, 0], graph.rotations[:, 0, 0])
        vvals = np.column_stack([graph.translations, th])
        eth = np.arctan2(graph.edge_R[:, 1, 0], graph.edge_R[:, 0, 0])
        evals = np.column_stack([graph.edge_t, eth, graph.information[:, iu[0], iu[1]]])
    else:
        from scipy.spatial.transform import Rotation  # here: ~0.4 s of imports

        vq = (
            Rotation.from_matrix(graph.rotations).as_quat() if graph.num_poses else np.zeros((0, 4))
        )
        vvals = np.column_stack([graph.translations, vq])
        eq = Rotation.from_matrix(graph.edge_R).as_quat() if graph.num_edges else np.zeros((0, 4))
        evals = np.column_stack([graph.edge_t, eq, graph.information[:, iu[0], iu[1]]])
    vtag, etag = _VERTEX[d], _EDGE[d]
    with atomic_open(path) as f:
        for vid, vals in zip(ids, _fmt(vvals), strict=True):
            f.write(f"{vtag} {vid} {vals}\n")
        for a, b, vals in zip(
            graph.edge_i.tolist(), graph.edge_j.tolist(), _fmt(evals), strict=True
        ):
            f.write(f"{etag} {a} {b} {vals}\n")
