"""Textured, semantically labelled 3D scenes made of axis-aligned boxes inside a closed shell.

A scene is the inside of a box (floor, ceiling, walls) plus solid object boxes (table tops and
legs, shelf boards, crates, pillars, ...). Every face of every box is a surface with its own
label, seed and texture parameters, so the renderer, the ground-truth point sampler and the
trajectory planner all work from the same flat arrays. A uniform 3D grid of box indices
accelerates ray casting and point-in-solid queries.

Layouts are random per seed but always leave a free patrol corridor (``patrol_loop``) that the
trajectory generator flies around, at least ``clearance`` metres away from every obstacle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from chimera.datasets.texture import LAYER_FIELDS, N_LAYERS, SURFACE_FIELDS

# (id, name, RGB) — id 0 is void/unknown, as in semantics/labels.csv.
LABELS: tuple[tuple[int, str, tuple[int, int, int]], ...] = (
    (0, "void", (0, 0, 0)),
    (1, "floor", (128, 64, 128)),
    (2, "ceiling", (70, 130, 180)),
    (3, "wall", (190, 153, 153)),
    (4, "table", (255, 180, 0)),
    (5, "chair", (220, 20, 60)),
    (6, "shelf", (0, 150, 80)),
    (7, "cabinet", (140, 90, 40)),
    (8, "crate", (250, 110, 20)),
    (9, "box", (0, 200, 255)),
    (10, "pillar", (160, 160, 160)),
)
LABEL_ID = {name: i for i, name, _ in LABELS}
SCENES = ("room", "warehouse")

# Directional light for flat shading; every axis direction gets a different brightness.
_LIGHT = np.array([0.35, 0.55, 0.76]) / np.linalg.norm([0.35, 0.55, 0.76])
# Texture layer cell sizes [m], coarse to fine (scaled per surface).
_LAYER_SCALES = (1.5, 0.5, 0.18, 0.065)


@dataclass(frozen=True)
class Scene:
    """Flat-array scene description shared by the renderer, point sampler and planner.

    Face ``f`` of the shell is ``2 * axis + side`` (side 0: the min plane); face of box ``b`` is
    ``6 + 6 * b + 2 * axis + side``. ``face_layers`` holds the texture layers
    (see :mod:`chimera.datasets.texture`).
    """

    name: str
    seed: int
    bounds_min: np.ndarray
    bounds_max: np.ndarray
    box_min: np.ndarray  # (B, 3)
    box_max: np.ndarray  # (B, 3)
    box_label: np.ndarray  # (B,) uint8
    face_label: np.ndarray  # (F,) uint8
    face_seed: np.ndarray  # (F,) uint64
    face_surface: np.ndarray  # (F, SURFACE_FIELDS) gain, contrast
    face_layers: np.ndarray  # (F, N_LAYERS, LAYER_FIELDS)
    grid_origin: np.ndarray  # (3,)
    grid_cell: float
    grid_dims: np.ndarray  # (3,) int64
    cell_start: np.ndarray  # (C + 1,) int64, CSR offsets into cell_items
    cell_items: np.ndarray  # (M,) int64 box indices
    patrol_loop: np.ndarray  # (K, 2) closed polygon (xy) through free space
    fly_height: tuple[float, float]
    speed: float  # nominal cruise speed along the patrol loop [m/s]
    clearance: float = 0.5

    @property
    def n_boxes(self) -> int:
        return len(self.box_min)

    @property
    def size(self) -> np.ndarray:
        return self.bounds_max - self.bounds_min

    def distance_to_obstacles(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points → (N,) Euclidean distance to the nearest wall, floor, ceiling or box."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        d = np.minimum(p - self.bounds_min, self.bounds_max - p).min(axis=1)
        for i in range(0, len(p), 4096):  # blocks of 4096 points x 256 boxes: ~25 MB at most
            q = p[i : i + 4096, None]
            for start in range(0, self.n_boxes, 256):
                lo = self.box_min[None, start : start + 256]
                hi = self.box_max[None, start : start + 256]
                gap = np.maximum(np.maximum(lo - q, q - hi), 0.0)
                d[i : i + 4096] = np.minimum(
                    d[i : i + 4096], np.sqrt((gap * gap).sum(axis=2)).min(axis=1)
                )
        return d

    def face_normals(self) -> np.ndarray:
        """(F, 3) normals of the visible side of each face (shell faces point into the room)."""
        return _face_normals(len(self.face_label))

    def gt_points(self, spacing: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
        """Labelled points on a ``spacing`` grid over every exposed surface of the scene.

        Face grids are sampled at cell centres; samples buried inside another solid or pressed
        against one (a box's bottom on the floor, the floor under a box) are dropped, so the
        result is exactly the surface a perfect map would contain.
        """
        normals = self.face_normals()
        points, labels = [], []
        for f in range(len(self.face_label)):
            lo, hi = self._face_rect(f)
            axis = (f % 6) // 2
            a1, a2 = (axis + 1) % 3, (axis + 2) % 3
            n1 = max(1, round((hi[a1] - lo[a1]) / spacing))
            n2 = max(1, round((hi[a2] - lo[a2]) / spacing))
            g1 = lo[a1] + (np.arange(n1) + 0.5) * (hi[a1] - lo[a1]) / n1
            g2 = lo[a2] + (np.arange(n2) + 0.5) * (hi[a2] - lo[a2]) / n2
            pts = np.empty((n1 * n2, 3))
            pts[:, axis] = lo[axis]
            pts[:, a1] = np.repeat(g1, n2)
            pts[:, a2] = np.tile(g2, n1)
            keep = ~_solid_at(pts + normals[f] * 0.004, *self._grid_args())
            points.append(pts[keep].astype(np.float32))
            labels.append(np.full(int(keep.sum()), self.face_label[f], dtype=np.uint8))
        return np.concatenate(points), np.concatenate(labels)

    def _face_rect(self, f: int) -> tuple[np.ndarray, np.ndarray]:
        axis, side = (f % 6) // 2, f % 2
        if f < 6:
            lo, hi = self.bounds_min.copy(), self.bounds_max.copy()
        else:
            b = (f - 6) // 6
            lo, hi = self.box_min[b].copy(), self.box_max[b].copy()
        plane = hi[axis] if side == 1 else lo[axis]
        lo[axis] = hi[axis] = plane
        return lo, hi

    def _grid_args(self) -> tuple:
        return (
            self.bounds_min,
            self.bounds_max,
            self.box_min,
            self.box_max,
            self.grid_origin,
            self.grid_cell,
            self.grid_dims,
            self.cell_start,
            self.cell_items,
        )


def _face_normals(n_faces: int) -> np.ndarray:
    f = np.arange(n_faces)
    axis, side = (f % 6) // 2, f % 2
    sign = np.where(side == 1, 1.0, -1.0) * np.where(f < 6, -1.0, 1.0)
    n = np.zeros((n_faces, 3))
    n[f, axis] = sign
    return n


@njit(cache=True)
def _solid_at(q, bmin, bmax, box_min, box_max, origin, cell, dims, cell_start, cell_items):
    """True where a point is outside the shell or strictly inside some box."""
    out = np.zeros(len(q), dtype=np.bool_)
    for n in range(len(q)):
        inside_shell = True
        idx = np.empty(3, dtype=np.int64)
        for a in range(3):
            if q[n, a] <= bmin[a] or q[n, a] >= bmax[a]:
                inside_shell = False
            idx[a] = min(max(np.int64((q[n, a] - origin[a]) / cell), 0), dims[a] - 1)
        if not inside_shell:
            out[n] = True
            continue
        c = (idx[0] * dims[1] + idx[1]) * dims[2] + idx[2]
        for k in range(cell_start[c], cell_start[c + 1]):
            b = cell_items[k]
            if (
                box_min[b, 0] < q[n, 0] < box_max[b, 0]
                and box_min[b, 1] < q[n, 1] < box_max[b, 1]
                and box_min[b, 2] < q[n, 2] < box_max[b, 2]
            ):
                out[n] = True
                break
    return out


# ---------------------------------------------------------------------------------------------
# Scene assembly


class _Builder:
    """Collects labelled boxes; furniture helpers take world xy rectangles (x0, x1, y0, y1)."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.boxes: list[tuple[tuple[float, ...], tuple[float, ...], int]] = []
        # Furniture item of each box: a scene built around a recorded path drops whole items.
        self.groups: list[int] = []
        self.group = 0

    def box(self, lo, hi, label: str) -> None:
        lo, hi = tuple(float(v) for v in lo), tuple(float(v) for v in hi)
        if all(h - l > 1e-3 for l, h in zip(lo, hi, strict=True)):
            self.boxes.append((lo, hi, LABEL_ID[label]))
            self.groups.append(self.group)

    def cabinet(self, r, height: float) -> None:
        x0, x1, y0, y1 = r
        self.box((x0, y0, 0.0), (x1, y1, height), "cabinet")

    def crates(self, r, z0: float = 0.0, max_levels: int = 3, label: str = "crate") -> None:
        """Stacks of slightly shrinking, jittered crates filling the rectangle."""
        x0, x1, y0, y1 = r
        columns = 1 if max(x1 - x0, y1 - y0) < 0.9 else 2
        along_x = (x1 - x0) >= (y1 - y0)
        for c in range(columns):
            if along_x:
                cx0, cx1 = x0 + (x1 - x0) * c / columns, x0 + (x1 - x0) * (c + 1) / columns
                cy0, cy1 = y0, y1
            else:
                cx0, cx1 = x0, x1
                cy0, cy1 = y0 + (y1 - y0) * c / columns, y0 + (y1 - y0) * (c + 1) / columns
            z = z0
            levels = int(self.rng.integers(1, max_levels + 1))
            shrink = 0.02
            for _ in range(levels):
                h = self.rng.uniform(0.3, 0.65)
                j = self.rng.uniform(-0.03, 0.03, size=2)
                self.box(
                    (cx0 + shrink + j[0], cy0 + shrink + j[1], z),
                    (cx1 - shrink + j[0], cy1 - shrink + j[1], z + h),
                    label,
                )
                z += h
                shrink += self.rng.uniform(0.02, 0.08)

    def table(self, r, height: float, items: bool = True) -> None:
        x0, x1, y0, y1 = r
        top = 0.05
        self.box((x0, y0, height - top), (x1, y1, height), "table")
        leg = 0.06
        for lx in (x0 + 0.03, x1 - 0.03 - leg):
            for ly in (y0 + 0.03, y1 - 0.03 - leg):
                self.box((lx, ly, 0.0), (lx + leg, ly + leg, height - top), "table")
        if items and self.rng.random() < 0.8:
            w = min(x1 - x0, y1 - y0)
            s = self.rng.uniform(0.25, 0.45) * w
            cx = self.rng.uniform(x0 + s, x1 - s)
            cy = self.rng.uniform(y0 + s, y1 - s)
            self.crates(
                (cx - s / 2, cx + s / 2, cy - s / 2, cy + s / 2),
                z0=height,
                max_levels=2,
                label="box",
            )

    def chair(self, r, back_side: str) -> None:
        """A seat, four legs and a backrest on ``back_side`` ('x0', 'x1', 'y0' or 'y1')."""
        x0, x1, y0, y1 = r
        seat = 0.45
        self.box((x0, y0, seat - 0.04), (x1, y1, seat), "chair")
        leg = 0.04
        for lx in (x0, x1 - leg):
            for ly in (y0, y1 - leg):
                self.box((lx, ly, 0.0), (lx + leg, ly + leg, seat - 0.04), "chair")
        t = 0.04
        bx0, bx1, by0, by1 = {
            "x0": (x0, x0 + t, y0, y1),
            "x1": (x1 - t, x1, y0, y1),
            "y0": (x0, x1, y0, y0 + t),
            "y1": (x0, x1, y1 - t, y1),
        }[back_side]
        self.box((bx0, by0, seat), (bx1, by1, seat + 0.45), "chair")

    def shelf(self, r, height: float, back_side: str, levels: int) -> None:
        """Open shelf: side panels, back panel, boards, and boxes standing on the boards."""
        x0, x1, y0, y1 = r
        t = 0.03
        along_x = back_side in ("y0", "y1")
        if along_x:
            self.box((x0, y0, 0.0), (x0 + t, y1, height), "shelf")
            self.box((x1 - t, y0, 0.0), (x1, y1, height), "shelf")
            by = (y0, y0 + 0.02) if back_side == "y0" else (y1 - 0.02, y1)
            self.box((x0, by[0], 0.0), (x1, by[1], height), "shelf")
        else:
            self.box((x0, y0, 0.0), (x1, y0 + t, height), "shelf")
            self.box((x0, y1 - t, 0.0), (x1, y1, height), "shelf")
            bx = (x0, x0 + 0.02) if back_side == "x0" else (x1 - 0.02, x1)
            self.box((bx[0], y0, 0.0), (bx[1], y1, height), "shelf")
        for k in range(levels):
            z = 0.08 + k * (height - 0.08) / levels
            self.box((x0, y0, z), (x1, y1, z + t), "shelf")
            self._goods(
                (x0 + t, x1 - t, y0 + t, y1 - t),
                z + t,
                min((height - 0.08) / levels - 0.08, 0.45),
                along_x,
            )
        self.box((x0, y0, height - t), (x1, y1, height), "shelf")

    def _goods(self, r, z: float, max_h: float, along_x: bool) -> None:
        x0, x1, y0, y1 = r
        length = (x1 - x0) if along_x else (y1 - y0)
        pos = self.rng.uniform(0.0, 0.2)
        while True:
            w = self.rng.uniform(0.12, 0.45)
            if pos + w > length:
                break
            if self.rng.random() < 0.75:
                h = self.rng.uniform(0.1, max(max_h, 0.11))
                d = self.rng.uniform(0.5, 0.95)
                if along_x:
                    depth = (y1 - y0) * d
                    self.box((x0 + pos, y0, z), (x0 + pos + w, y0 + depth, z + h), "box")
                else:
                    depth = (x1 - x0) * d
                    self.box((x0, y0 + pos, z), (x0 + depth, y0 + pos + w, z + h), "box")
            pos += w + self.rng.uniform(0.02, 0.25)


def _wall_items(b: _Builder, room: tuple[float, float], band: float) -> None:
    """Line every wall with furniture, each item inside the ``band`` next to its wall."""
    W, D = room
    rng = b.rng
    # (span start, span end, constant coordinate of the wall, wall is at min side?, along x?)
    walls = (
        (0.1, W - 0.1, 0.0, True, True),
        (0.1, W - 0.1, D, False, True),
        (band + 0.15, D - band - 0.15, 0.0, True, False),
        (band + 0.15, D - band - 0.15, W, False, False),
    )
    for start, end, wall, at_min, along_x in walls:
        pos = start + rng.uniform(0.0, 0.4)
        while True:
            kind = rng.choice(
                ["shelf", "cabinet", "crates", "table", "gap"], p=[0.32, 0.2, 0.26, 0.14, 0.08]
            )
            width = {
                "shelf": rng.uniform(0.9, 1.6),
                "cabinet": rng.uniform(0.6, 1.2),
                "crates": rng.uniform(0.5, 1.2),
                "table": rng.uniform(1.0, 1.6),
                "gap": rng.uniform(0.3, 0.8),
            }[kind]
            if pos + width > end:
                break
            b.group += 1
            depth = {
                "shelf": rng.uniform(0.35, 0.5),
                "cabinet": rng.uniform(0.45, 0.65),
                "crates": rng.uniform(0.5, band - 0.05),
                "table": rng.uniform(0.6, 0.8),
                "gap": 0.0,
            }[kind]
            off = rng.uniform(0.02, 0.08)
            n0, n1 = (
                (wall + off, wall + off + depth) if at_min else (wall - off - depth, wall - off)
            )
            r = (pos, pos + width, n0, n1) if along_x else (n0, n1, pos, pos + width)
            back = ("y0" if at_min else "y1") if along_x else ("x0" if at_min else "x1")
            if kind == "shelf":
                b.shelf(r, rng.uniform(1.7, 2.3), back, int(rng.integers(3, 6)))
            elif kind == "cabinet":
                b.cabinet(r, rng.uniform(0.8, 2.1))
            elif kind == "crates":
                b.crates(r)
            elif kind == "table":
                b.table(r, rng.uniform(0.72, 0.8))
            pos += width + rng.uniform(0.15, 0.7)


def _room(seed: int, min_size=(0.0, 0.0, 0.0)) -> tuple[_Builder, dict]:
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x524F4F4D]))
    b = _Builder(rng)
    W, D, H = 10.0 + rng.uniform(-0.4, 0.4), 8.0 + rng.uniform(-0.4, 0.4), rng.uniform(3.6, 4.2)
    W, D, H = max(W, min_size[0]), max(D, min_size[1]), max(H, min_size[2])
    band = 0.9
    _wall_items(b, (W, D), band)
    # Central island: a pillar between two tables with chairs along their long sides.
    cx, cy = W / 2 + rng.uniform(-0.2, 0.2), D / 2 + rng.uniform(-0.15, 0.15)
    hx, hy = 1.6, 0.9
    b.group += 1
    b.box((cx - 0.28, cy - 0.28, 0.0), (cx + 0.28, cy + 0.28, H), "pillar")
    for sgn in (-1.0, 1.0):
        xa, xb = sorted((cx + sgn * 0.45, cx + sgn * hx))
        b.group += 1
        b.table((xa, xb, cy - 0.45, cy + 0.45), rng.uniform(0.72, 0.78))
        for side in ("y0", "y1"):
            if rng.random() < 0.7:
                b.group += 1
                w = 0.42
                x = rng.uniform(xa, xb - w)
                y = (cy - hy, cy - hy + w) if side == "y0" else (cy + hy - w, cy + hy)
                b.chair((x, x + w, *y), side)
    xa = (band + cx - hx) / 2 + rng.uniform(-0.1, 0.1)
    xb = (W - band + cx + hx) / 2 + rng.uniform(-0.1, 0.1)
    ya = (band + cy - hy) / 2 + rng.uniform(-0.1, 0.1)
    yb = (D - band + cy + hy) / 2 + rng.uniform(-0.1, 0.1)
    loop = np.array([[xa, ya], [xb, ya], [xb, yb], [xa, yb]])
    return b, dict(
        size=(W, D, H), loop=loop, fly_height=(1.1, 1.7), speed=1.0, cell=1.0, layer_gain=1.0
    )


def _warehouse(seed: int, min_size=(0.0, 0.0, 0.0)) -> tuple[_Builder, dict]:
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x57415245]))
    b = _Builder(rng)
    W, D, H = max(30.0, min_size[0]), max(20.0, min_size[1]), max(8.0, min_size[2])
    depth, pitch = 1.1, 3.6
    rows = [3.0 + i * pitch for i in range(5)]
    block, cross = 5.6, 2.8
    x0 = (W - (3 * block + 2 * cross)) / 2
    blocks = [x0 + k * (block + cross) for k in range(3)]
    for y in rows:
        for bx in blocks:
            b.group += 1
            _rack(b, (bx, bx + block, y - depth / 2, y + depth / 2))
    # Pillars and pallets in the open areas along the front and back walls.
    for px in (x0 + block + cross / 2 - 3.5, W / 2 + 0.3, W - x0 - block - cross / 2 + 3.5):
        for py in (1.0, D - 1.0):
            b.group += 1
            b.box((px - 0.3, py - 0.3, 0.0), (px + 0.3, py + 0.3, H), "pillar")
    for wall_y, lo in ((0.05, True), (D - 0.05, False)):
        pos = rng.uniform(0.5, 1.5)
        while pos < W - 2.0:
            w = rng.uniform(0.8, 1.4)
            d = rng.uniform(0.6, 0.7)
            y0, y1 = (wall_y, wall_y + d) if lo else (wall_y - d, wall_y)
            b.group += 1
            b.crates((pos, pos + w, y0, y1), max_levels=3)
            pos += w + rng.uniform(0.8, 3.0)
    # Patrol around one inner block: along its two aisles and the cross aisles at its ends.
    row = rows[int(rng.integers(1, 4))]
    k = int(rng.integers(0, 3))
    left = blocks[k] - (cross / 2 if k > 0 else x0 / 2)
    right = blocks[k] + block + (cross / 2 if k < 2 else x0 / 2)
    loop = np.array(
        [
            [left, row - pitch / 2],
            [right, row - pitch / 2],
            [right, row + pitch / 2],
            [left, row + pitch / 2],
        ]
    )
    return b, dict(
        size=(W, D, H), loop=loop, fly_height=(1.4, 2.4), speed=1.1, cell=1.0, layer_gain=1.6
    )


def _rack(b: _Builder, r) -> None:
    """Double-sided pallet rack: uprights, boards at four levels, crates and boxes on them."""
    x0, x1, y0, y1 = r
    post = 0.09
    n_bays = max(1, round((x1 - x0) / 1.9))
    xs = np.linspace(x0, x1 - post, n_bays + 1)
    height = 5.2
    for x in xs:
        for y in (y0, y1 - post):
            b.box((x, y, 0.0), (x + post, y + post, height), "shelf")
    levels = (0.12, 1.45, 2.8, 4.15)
    for z in levels:
        b.box((x0, y0, z), (x1, y1, z + 0.06), "shelf")
    for i in range(n_bays):
        bx0, bx1 = xs[i] + post, xs[i + 1]
        for z in levels:
            pos = bx0 + b.rng.uniform(0.02, 0.2)
            while True:
                w = b.rng.uniform(0.35, 0.9)
                if pos + w > bx1 - 0.02:
                    break
                if b.rng.random() < 0.8:
                    d0 = b.rng.uniform(0.0, 0.15)
                    d1 = b.rng.uniform(0.0, 0.15)
                    h = b.rng.uniform(0.3, 1.1)
                    label = "crate" if b.rng.random() < 0.6 else "box"
                    b.box((pos, y0 + d0, z + 0.06), (pos + w, y1 - d1, z + 0.06 + h), label)
                pos += w + b.rng.uniform(0.03, 0.3)


def make_scene(name: str = "room", seed: int = 0) -> Scene:
    """Scene ``name`` ('room' ~10x8x4 m or 'warehouse' 30x20x8 m) with layout seed ``seed``."""
    builders = {"room": _room, "warehouse": _warehouse}
    if name not in builders:
        raise ValueError(f"unknown scene {name!r}; choose one of {', '.join(SCENES)}")
    b, p = builders[name](seed)
    return scene_from_boxes(
        p["size"],
        b.boxes,
        name=name,
        seed=seed,
        patrol_loop=p["loop"],
        fly_height=p["fly_height"],
        speed=p["speed"],
        cell=p["cell"],
        layer_gain=p["layer_gain"],
    )


#: Depth of the furniture band along the walls plus a margin: a recorded path keeps this far
#: (plus the clearance) from every wall, so the walls stay furnished.
_WALL_BAND = 1.0


def scene_around_path(
    name: str, seed: int, points: np.ndarray, clearance: float = 0.5
) -> tuple[Scene, np.ndarray]:
    """Scene ``name`` grown (if needed) and shifted so that a recorded path fits inside it.

    ``points`` (N, 3) are the path's body and camera positions in their own world frame. The
    scene is at least ``extent + 2 (wall band + clearance)`` wide and long and keeps
    ``clearance`` + 0.3 m above and below the path; every furniture item that comes closer than
    ``clearance`` to a point is removed whole. Returns the scene and the offset that maps the
    path into it (``scene point = path point + offset``); heights are kept when they fit.
    """
    builders = {"room": _room, "warehouse": _warehouse}
    if name not in builders:
        raise ValueError(f"unknown scene {name!r}; choose one of {', '.join(SCENES)}")
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    lo, hi = p.min(axis=0), p.max(axis=0)
    need = hi - lo + 2.0 * (clearance + np.array([_WALL_BAND, _WALL_BAND, 0.3]))
    b, params = builders[name](seed, tuple(need.tolist()))
    size = np.array(params["size"], dtype=float)
    offset = size / 2.0 - (lo + hi) / 2.0
    if lo[2] >= clearance + 0.3 and hi[2] <= size[2] - clearance - 0.3:
        offset[2] = 0.0  # real heights above the floor fit: keep them
    q = p + offset
    box_lo = np.array([lo_ for lo_, _, _ in b.boxes]).reshape(-1, 3)
    box_hi = np.array([hi_ for _, hi_, _ in b.boxes]).reshape(-1, 3)
    near = np.zeros(len(b.boxes), dtype=bool)
    for i in range(0, len(q), 2048):
        qq = q[i : i + 2048, None]
        gap = np.maximum(np.maximum(box_lo[None] - qq, qq - box_hi[None]), 0.0)
        near |= (np.sqrt((gap * gap).sum(axis=2)) < clearance).any(axis=0)
    groups = np.array(b.groups)
    dropped = set(groups[near].tolist())
    kept = [box for box, g in zip(b.boxes, b.groups, strict=True) if g not in dropped]
    xy_lo, xy_hi = lo[:2] + offset[:2], hi[:2] + offset[:2]
    loop = np.array([xy_lo, [xy_hi[0], xy_lo[1]], xy_hi, [xy_lo[0], xy_hi[1]]])
    scene = scene_from_boxes(
        size,
        kept,
        name=name,
        seed=seed,
        patrol_loop=loop,
        fly_height=(float(q[:, 2].min()), float(q[:, 2].max())),
        speed=params["speed"],
        cell=params["cell"],
        layer_gain=params["layer_gain"],
    )
    return scene, offset


def scene_from_boxes(
    size,
    boxes,
    *,
    name: str = "custom",
    seed: int = 0,
    patrol_loop=None,
    fly_height: tuple[float, float] = (1.0, 1.5),
    speed: float = 0.8,
    cell: float = 1.0,
    layer_gain: float = 1.0,
) -> Scene:
    """A scene from a shell of ``size`` (x, y, z metres, min corner at the origin) and solid
    ``boxes`` given as (min xyz, max xyz, label id); textures are seeded by ``seed``.

    Useful for tests that need an exactly known geometry (e.g. an empty room).
    """
    bmin = np.zeros(3)
    bmax = np.array(size, dtype=float)
    box_min = np.array([lo for lo, _, _ in boxes], dtype=float).reshape(-1, 3)
    box_max = np.array([hi for _, hi, _ in boxes], dtype=float).reshape(-1, 3)
    box_label = np.array([lab for _, _, lab in boxes], dtype=np.uint8)
    shell_labels = [LABEL_ID["wall"]] * 4 + [LABEL_ID["floor"], LABEL_ID["ceiling"]]
    face_label = np.concatenate([np.array(shell_labels, np.uint8), np.repeat(box_label, 6)])
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x54455854, len(face_label)]))
    face_seed, face_surface, face_layers = _surface_params(rng, len(face_label), layer_gain)
    face_surface[:, 0] *= 0.8 + 0.2 * _face_normals(len(face_label)) @ _LIGHT  # flat shading
    origin, cell, dims, start, items = _build_grid(bmin, bmax, box_min, box_max, cell)
    if patrol_loop is None:  # a rectangle 1 m inside the walls
        patrol_loop = np.array(
            [[1.0, 1.0], [bmax[0] - 1, 1.0], [bmax[0] - 1, bmax[1] - 1], [1.0, bmax[1] - 1]]
        )
    return Scene(
        name=name,
        seed=seed,
        bounds_min=bmin,
        bounds_max=bmax,
        box_min=box_min,
        box_max=box_max,
        box_label=box_label,
        face_label=face_label,
        face_seed=face_seed,
        face_surface=face_surface,
        face_layers=face_layers,
        grid_origin=origin,
        grid_cell=cell,
        grid_dims=dims,
        cell_start=start,
        cell_items=items,
        patrol_loop=np.asarray(patrol_loop, dtype=float),
        fly_height=fly_height,
        speed=speed,
    )


def _surface_params(rng: np.random.Generator, n_faces: int, layer_gain: float):
    """Per-face seeds, gain/contrast, and rotated, shifted, rescaled texture layers."""
    face_seed = rng.integers(0, 2**63, size=n_faces, dtype=np.int64).astype(np.uint64)
    surface = np.empty((n_faces, SURFACE_FIELDS))
    surface[:, 0] = rng.uniform(0.7, 1.0, n_faces)  # albedo; shading is multiplied in later
    surface[:, 1] = rng.uniform(1.15, 1.45, n_faces)  # contrast
    layers = np.empty((n_faces, N_LAYERS, LAYER_FIELDS))
    for k, base in enumerate(_LAYER_SCALES):
        angle = rng.uniform(0.0, math.pi / 2, n_faces)
        layers[:, k, 0] = base * layer_gain * rng.uniform(0.75, 1.35, n_faces)
        layers[:, k, 1] = np.cos(angle)
        layers[:, k, 2] = np.sin(angle)
        layers[:, k, 3:5] = rng.uniform(0.0, 1000.0, (n_faces, 2))
    return face_seed, surface, layers


def _build_grid(bmin, bmax, box_min, box_max, cell: float):
    """Uniform grid over the shell; each cell lists the boxes overlapping it (CSR arrays)."""
    dims = np.maximum(np.ceil((bmax - bmin) / cell).astype(np.int64), 1)
    buckets: list[list[int]] = [[] for _ in range(int(np.prod(dims)))]
    lo = np.clip(np.floor((box_min - bmin) / cell).astype(np.int64), 0, dims - 1)
    hi = np.clip(np.floor((box_max - bmin) / cell).astype(np.int64), 0, dims - 1)
    for b in range(len(box_min)):
        for i in range(lo[b, 0], hi[b, 0] + 1):
            for j in range(lo[b, 1], hi[b, 1] + 1):
                for k in range(lo[b, 2], hi[b, 2] + 1):
                    buckets[(i * dims[1] + j) * dims[2] + k].append(b)
    start = np.zeros(len(buckets) + 1, dtype=np.int64)
    start[1:] = np.cumsum([len(x) for x in buckets])
    items = np.array([b for x in buckets for b in x], dtype=np.int64)
    return bmin.astype(float).copy(), float(cell), dims, start, items
