"""Exact erosion of a polycube piece by the print clearance, in a form that does not depend on the clearance.

Every exposed face of a piece moves inward by ``clearance`` (also at concave edges and corners), so two
different pieces end up at least ``2 * clearance`` apart everywhere. Each cell is split along every axis at
``pitch * i + {0, c, pitch - c, pitch}`` into 3 x 3 x 3 sub-boxes; a sub-box is kept iff every cell it
touches belongs to the piece (the centre sub-box touches only its cell, a face sub-box two cells, an edge
sub-box four, a corner sub-box eight).

Coordinates are kept *parametric*: a refined boundary index ``b`` stands for the plane
``pitch * cell + clearance * sign`` with ``(cell, sign) = (b // 3, (0, +1, -1)[b % 3])`` (``b % 3 == 2``
names the plane ``c`` below the next cell boundary, so its cell is ``b // 3 + 1``). The kept set, its box
decomposition and its boundary faces are the same for every ``0 < clearance < pitch / 2``; only
:meth:`ParametricBoxes.evaluate` and :func:`refined_to_mm` need the numbers.

The kept set is a manifold solid: inside any 2 x 2 x 2 block of sub-boxes it is a down-set of a product of
chains (a sub-box touching fewer cells is kept whenever a neighbour touching more is), so it never pinches
along an edge or at a vertex. Face-adjacent cells stay connected (through their face sub-boxes); cells of a
piece that meet only along an edge or at a corner come apart by ``2 * clearance`` (a self-contact slit).
:func:`contact_fills` (notes at the end of this module) looks at the whole puzzle and gives the extra sub-boxes
that close such slits where no other piece needs the space; every function below takes them as ``fills``.
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d
import numpy as np
import trimesh
from numpy.typing import ArrayLike
from scipy import ndimage

__all__ = [
    "ParametricBoxes",
    "ParametricFace",
    "refined_occupancy",
    "eroded_boxes",
    "eroded_volume",
    "boundary_faces",
    "refined_to_mm",
    "PolygonFace",
    "shoelace",
    "piece_polygons",
    "piece_mesh",
    "polygon_mesh",
    "contact_fills",
    "contact_slits",
]

#: sign of the clearance offset for refined boundary index ``b % 3``.
_SIGN_OF_REMAINDER = np.array([0, 1, -1], dtype=np.int8)
#: cell of refined boundary index ``b`` is ``b // 3 + _CELL_SHIFT[b % 3]``.
_CELL_SHIFT = np.array([0, 0, 1], dtype=np.int64)


def _split_boundary(b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Refined boundary indices -> (cell, sign) arrays."""
    b = np.asarray(b, dtype=np.int64)
    r = b % 3
    return b // 3 + _CELL_SHIFT[r], _SIGN_OF_REMAINDER[r]


def refined_to_mm(b: ArrayLike, pitch: float, clearance: float, origin: ArrayLike = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Model coordinates (mm) of refined boundary indices ``b`` of shape (..., 3)."""
    cell, sign = _split_boundary(np.asarray(b))
    return np.asarray(origin, dtype=np.float64) + pitch * cell.astype(np.float64) + clearance * sign.astype(np.float64)


@dataclass(frozen=True)
class ParametricBoxes:
    """Axis-aligned boxes whose faces lie at pitch*n + clearance*s, s in {-1, 0, +1}; valid for any 0 < clearance < pitch/2."""

    lo_cell: np.ndarray  # (m, 3) int64
    lo_sign: np.ndarray  # (m, 3) int8: +1 for a face moved inward at the low side, 0 for a shared face
    hi_cell: np.ndarray  # (m, 3) int64
    hi_sign: np.ndarray  # (m, 3) int8: -1 for an inset at the high side, 0 for a shared face

    def __len__(self) -> int:
        return int(self.lo_cell.shape[0])

    def evaluate(self, pitch: float, clearance: float, origin: ArrayLike = (0, 0, 0)) -> np.ndarray:
        """The boxes in mm as an (m, 2, 3) array: ``[:, 0]`` is the min corner, ``[:, 1]`` the max corner."""
        if not 0.0 < clearance < pitch / 2.0:
            raise ValueError(f"clearance {clearance} must lie strictly between 0 and pitch/2 = {pitch / 2}")
        o = np.asarray(origin, dtype=np.float64)
        lo = o + pitch * self.lo_cell.astype(np.float64) + clearance * self.lo_sign.astype(np.float64)
        hi = o + pitch * self.hi_cell.astype(np.float64) + clearance * self.hi_sign.astype(np.float64)
        return np.stack([lo, hi], axis=1)

    def volumes(self, pitch: float, clearance: float) -> np.ndarray:
        """The volume of every box in mm^3."""
        b = self.evaluate(pitch, clearance)
        return np.prod(b[:, 1] - b[:, 0], axis=1)


def _triple_axis(g: np.ndarray, axis: int, combine) -> np.ndarray:
    """Triple the boolean grid ``g`` along ``axis``: sub-index 0 is ``combine(cell, low neighbour)``, 1 the cell,
    2 ``combine(cell, high neighbour)`` (neighbours past the grid are False)."""
    g = np.moveaxis(g, axis, 0)
    prev = np.zeros_like(g)
    prev[1:] = g[:-1]
    nxt = np.zeros_like(g)
    nxt[:-1] = g[1:]
    out = np.stack([combine(g, prev), g, combine(g, nxt)], axis=1).reshape((3 * g.shape[0],) + g.shape[1:])
    return np.moveaxis(out, 0, axis)


def _refine_axis(g: np.ndarray, axis: int) -> np.ndarray:
    """Triple ``g`` along ``axis``: sub-index 0 needs the cell and its low neighbour, 1 the cell, 2 the cell and its high neighbour."""
    return _triple_axis(g, axis, np.logical_and)


def _as_cells(cells: ArrayLike) -> np.ndarray:
    c = np.asarray(cells, dtype=np.int64).reshape(-1, 3)
    if c.shape[0] == 0:
        raise ValueError("a piece needs at least one cell")
    return c


def refined_occupancy(cells: ArrayLike, fills: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The kept sub-boxes of one piece on its 3x-refined grid.

    ``fills`` are extra sub-boxes (refined indices ``3 * cell + sub-index``, (m, 3)) that close the piece's
    self-contact slits, from :func:`contact_fills`; None or empty gives the plain erosion.

    Returns ``(kept, offset)``: ``kept[r]`` is the sub-box whose refined index is ``r + offset`` (so its
    faces lie at refined boundaries ``r + offset`` and ``r + offset + 1``). The grid has one empty cell of
    padding on every side, so the outer layer of ``kept`` is always False.
    """
    c = _as_cells(cells)
    lo = c.min(axis=0) - 1
    shape = c.max(axis=0) - lo + 2
    occ = np.zeros(tuple(int(s) for s in shape), dtype=bool)
    idx = c - lo
    occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    kept = occ
    for axis in range(3):
        kept = _refine_axis(kept, axis)
    if fills is not None and len(fills):
        f = np.asarray(fills, dtype=np.int64).reshape(-1, 3) - 3 * lo
        if f.min() < 1 or np.any(f >= np.array(kept.shape) - 1):
            raise ValueError("a fill sub-box lies outside the cells next to the piece")
        kept[f[:, 0], f[:, 1], f[:, 2]] = True
    return kept, 3 * lo


def _boxes_from_grid(kept: np.ndarray) -> np.ndarray:
    """Disjoint boxes covering ``kept``: runs along x, equal runs merged along y, then along z.

    Returns an (m, 2, 3) int array of [lo, hi) refined indices, sorted (z, y, x of the low corner).
    """
    # runs along x for every (y, z) line
    pad = np.zeros((1,) + kept.shape[1:], dtype=bool)
    d = np.diff(np.concatenate([pad, kept, pad], axis=0).astype(np.int8), axis=0)
    starts = np.argwhere(d == 1)  # (x0, y, z)
    ends = np.argwhere(d == -1)  # (x1, y, z) with the same (y, z) order
    order_s = np.lexsort((starts[:, 0], starts[:, 1], starts[:, 2]))
    order_e = np.lexsort((ends[:, 0], ends[:, 1], ends[:, 2]))
    starts, ends = starts[order_s], ends[order_e]
    runs = [(int(x0), int(x1), int(y), int(z)) for (x0, y, z), (x1, _, _) in zip(starts, ends)]

    # merge runs with equal x extent along consecutive y (same z)
    open_y: dict[tuple[int, int, int], list[int]] = {}
    rects: list[list[int]] = []  # [x0, x1, y0, y1, z]
    for x0, x1, y, z in sorted(runs, key=lambda r: (r[3], r[2], r[0])):
        key = (x0, x1, z)
        rect = open_y.get(key)
        if rect is not None and rect[3] == y:
            rect[3] = y + 1
        else:
            rect = [x0, x1, y, y + 1, z]
            rects.append(rect)
            open_y[key] = rect

    # merge rectangles with equal (x, y) extent along consecutive z
    open_z: dict[tuple[int, int, int, int], list[int]] = {}
    boxes: list[list[int]] = []  # [x0, x1, y0, y1, z0, z1]
    for x0, x1, y0, y1, z in sorted(rects, key=lambda r: (r[4], r[2], r[0])):
        key = (x0, x1, y0, y1)
        box = open_z.get(key)
        if box is not None and box[5] == z:
            box[5] = z + 1
        else:
            box = [x0, x1, y0, y1, z, z + 1]
            boxes.append(box)
            open_z[key] = box

    arr = np.array(boxes, dtype=np.int64).reshape(-1, 6)
    out = np.stack([arr[:, [0, 2, 4]], arr[:, [1, 3, 5]]], axis=1)
    order = np.lexsort((out[:, 0, 0], out[:, 0, 1], out[:, 0, 2]))  # disjoint boxes: low corners differ
    return out[order]


def eroded_boxes(cells: np.ndarray, fills: ArrayLike | None = None) -> ParametricBoxes:
    """The eroded piece as few disjoint parametric boxes (deterministic order: by low corner z, y, x).

    ``cells`` is the (n, 3) integer array of ONE piece's cells; the plain erosion depends on the piece
    alone, ``fills`` (:func:`contact_fills`) add the sub-boxes that close its self-contact slits.
    """
    kept, offset = refined_occupancy(cells, fills)
    boxes = _boxes_from_grid(kept)
    lo = boxes[:, 0] + offset
    hi = boxes[:, 1] + offset
    lo_cell, lo_sign = _split_boundary(lo)
    hi_cell, hi_sign = _split_boundary(hi)
    return ParametricBoxes(lo_cell=lo_cell, lo_sign=lo_sign, hi_cell=hi_cell, hi_sign=hi_sign)


def eroded_volume(cells: np.ndarray, pitch: float, clearance: float, fills: ArrayLike | None = None) -> float:
    """The exact volume (mm^3) of the eroded piece (with ``fills``): the sum of its disjoint box volumes."""
    return float(eroded_boxes(cells, fills).volumes(pitch, clearance).sum())


@dataclass(frozen=True)
class ParametricFace:
    """One planar face of the eroded piece: a 4-connected region of one boundary plane.

    ``axis`` is the normal axis, ``normal`` its sign (+1 / -1, outward), ``plane`` the refined boundary index
    of the plane along ``axis``. ``loops`` hold (k, 3) refined boundary indices of the polygon corners
    (collinear points only where another face needs the vertex), wound counter-clockwise seen from
    outside; ``loops[0]`` is the outer boundary, the rest are holes (wound clockwise).
    """

    axis: int
    normal: int
    plane: int
    loops: tuple[np.ndarray, ...]


# direction index -> (du, dv): 0 east, 1 north, 2 west, 3 south (counter-clockwise order)
_DIRS = ((1, 0), (0, 1), (-1, 0), (0, -1))


def _plane_loops(mask: np.ndarray) -> list[tuple[list[tuple[int, int]], tuple[int, int]]]:
    """Trace the boundary of a 2D mask as loops with the region on the left.

    Returns ``(points, cell)`` per loop: every unit-step vertex (u, v) of the loop in order, and one mask cell
    of the loop's component. At a pinch vertex the loop turns left, so every loop stays on one 4-connected
    component; a loop that still meets itself there (a ring closed through a vertex) is split in two.
    """
    m = np.pad(mask, 1)
    # outgoing edges from each vertex, keyed by vertex; (direction, cell on the left)
    out: dict[tuple[int, int], list[tuple[int, tuple[int, int]]]] = {}
    core = m[1:-1, 1:-1]
    # bottom edges: cell (i, j) filled, (i, j-1) empty -> (i, j) east
    for (i, j) in np.argwhere(core & ~m[1:-1, :-2]):
        out.setdefault((int(i), int(j)), []).append((0, (int(i), int(j))))
    # right edges: (i+1, j) empty -> (i+1, j) north
    for (i, j) in np.argwhere(core & ~m[2:, 1:-1]):
        out.setdefault((int(i) + 1, int(j)), []).append((1, (int(i), int(j))))
    # top edges: (i, j+1) empty -> (i+1, j+1) west
    for (i, j) in np.argwhere(core & ~m[1:-1, 2:]):
        out.setdefault((int(i) + 1, int(j) + 1), []).append((2, (int(i), int(j))))
    # left edges: (i-1, j) empty -> (i, j+1) south
    for (i, j) in np.argwhere(core & ~m[:-2, 1:-1]):
        out.setdefault((int(i), int(j) + 1), []).append((3, (int(i), int(j))))

    loops = []
    for start in sorted(out):
        while out.get(start):
            d0, cell = out[start].pop(0)
            pts = [start]
            p, d = start, d0
            while True:
                q = (p[0] + _DIRS[d][0], p[1] + _DIRS[d][1])
                cand = [(dd, n) for n, (dd, _) in enumerate(out.get(q, ()))]
                if q == start:
                    cand.append((d0, -1))  # the edge the loop began with
                # at a pinch vertex turn left (then straight, then right) so loops stay on one component
                prefs = ((d + 1) % 4, d, (d + 3) % 4)
                dd, n = min(cand, key=lambda c: prefs.index(c[0]))
                if n < 0:
                    break
                out[q].pop(n)
                pts.append(q)
                p, d = q, dd
            loops.extend((simple, cell) for simple in _split_at_repeats(pts))
    return loops


def _split_at_repeats(pts: list[tuple[int, int]]) -> list[list[tuple[int, int]]]:
    """Split a closed loop that touches itself at a vertex into simple loops (an outer boundary and a hole
    that share that vertex), so every loop is a simple polygon."""
    seen: dict[tuple[int, int], int] = {}
    for j, q in enumerate(pts):
        i = seen.get(q)
        if i is not None:
            return _split_at_repeats(pts[i:j]) + _split_at_repeats(pts[j:] + pts[:i])
        seen[q] = j
    return [pts]


def shoelace(x: np.ndarray, y: np.ndarray) -> float:
    """Signed area of the closed polygon (x, y): positive when counter-clockwise."""
    return 0.5 * float(x[:-1] @ y[1:] - x[1:] @ y[:-1] + x[-1] * y[0] - x[0] * y[-1])


def _face_records(cells: ArrayLike, fills: ArrayLike | None = None) -> list[tuple[int, int, int, list[np.ndarray]]]:
    """Every planar face as (axis, normal, plane, loops of full unit-step 3D refined points)."""
    kept, offset = refined_occupancy(cells, fills)
    records = []
    for axis in range(3):
        u_ax, v_ax = (axis + 1) % 3, (axis + 2) % 3
        k = np.moveaxis(kept, (axis, u_ax, v_ax), (0, 1, 2))
        pos = k[:-1] & ~k[1:]  # normal +axis at boundary r + 1
        neg = ~k[:-1] & k[1:]  # normal -axis
        for normal, faces in ((1, pos), (-1, neg)):
            for r in np.flatnonzero(faces.reshape(faces.shape[0], -1).any(axis=1)):
                mask = faces[r]
                labels, n = ndimage.label(mask)
                per_comp: dict[int, list[np.ndarray]] = {i: [] for i in range(1, n + 1)}
                for pts, cell in _plane_loops(mask):
                    uv = np.array(pts, dtype=np.int64)
                    p3 = np.empty((len(uv), 3), dtype=np.int64)
                    p3[:, axis] = r + 1 + offset[axis]
                    p3[:, u_ax] = uv[:, 0] + offset[u_ax]
                    p3[:, v_ax] = uv[:, 1] + offset[v_ax]
                    if normal < 0:
                        p3 = p3[::-1]
                    # outer loop (counter-clockwise in u, v) first
                    area = shoelace(uv[:, 0], uv[:, 1])
                    comp = per_comp[int(labels[cell])]
                    if area > 0:
                        comp.insert(0, p3)
                    else:
                        comp.append(p3)
                for i in range(1, n + 1):
                    records.append((axis, normal, int(r + 1 + offset[axis]), per_comp[i]))
    return records


def _corner_mask(points: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """True where a closed loop of unit steps turns; loop ``i`` is ``points[bounds[i]:bounds[i + 1]]``."""
    idx = np.arange(len(points))
    loop = np.repeat(np.arange(len(bounds) - 1), np.diff(bounds))
    start, end = bounds[:-1][loop], bounds[1:][loop]
    prev = np.where(idx == start, end - 1, idx - 1)
    nxt = np.where(idx == end - 1, start, idx + 1)
    return np.any(points - points[prev] != points[nxt] - points, axis=1)


def _key(points: np.ndarray) -> np.ndarray:
    """One int64 per 3D refined point (refined indices stay far below 2**20 in magnitude)."""
    p = points + (1 << 20)
    return (p[:, 0] << 42) | (p[:, 1] << 21) | p[:, 2]


def boundary_faces(cells: ArrayLike, fills: ArrayLike | None = None) -> list[ParametricFace]:
    """The merged planar faces of the eroded piece: one face per flat 4-connected region.

    Loops keep their corners plus the collinear points where another face has a corner, so faces sharing an
    edge list the same vertices along it (no T-junctions). Order: axis, normal (+ then -), plane, component.
    """
    records = _face_records(cells, fills)
    loops = [loop for _, _, _, ls in records for loop in ls]
    if not loops:
        return []
    points = np.concatenate(loops)
    bounds = np.cumsum([0] + [len(loop) for loop in loops])
    corners = _corner_mask(points, bounds)
    keys = _key(points)
    keep = np.isin(keys, np.unique(keys[corners]))
    faces = []
    n = 0
    for axis, normal, plane, ls in records:
        kept_loops = []
        for loop in ls:
            kept_loops.append(loop[keep[bounds[n]:bounds[n + 1]]])
            n += 1
        faces.append(ParametricFace(axis=axis, normal=normal, plane=plane, loops=tuple(kept_loops)))
    return faces


@dataclass(frozen=True)
class PolygonFace:
    """One planar face in an indexed polygon surface: outward ``normal`` (unit axis vector) and vertex-id loops.

    ``loops[0]`` is the outer boundary, counter-clockwise seen from outside; the others are holes (clockwise).
    """

    axis: int
    normal: int
    loops: tuple[np.ndarray, ...]

    @property
    def normal_vector(self) -> np.ndarray:
        n = np.zeros(3)
        n[self.axis] = float(self.normal)
        return n


def piece_polygons(
    cells: np.ndarray, pitch: float, clearance: float, origin: ArrayLike = (0.0, 0.0, 0.0),
    fills: ArrayLike | None = None,
) -> tuple[np.ndarray, list[PolygonFace]]:
    """The eroded piece as an indexed polygon surface in mm: ``(vertices (N, 3), faces)``.

    Faces share vertex ids along common edges, so an exporter that writes polygons (OpenSCAD ``polyhedron``,
    a B-rep shell) gets a closed, crack-free surface with one polygon per flat region.
    """
    if not 0.0 < clearance < pitch / 2.0:
        raise ValueError(f"clearance {clearance} must lie strictly between 0 and pitch/2 = {pitch / 2}")
    pfaces = boundary_faces(cells, fills)
    all_pts = np.concatenate([loop for f in pfaces for loop in f.loops])
    keys, inverse = np.unique(_key(all_pts), return_inverse=True)
    first = np.zeros(len(keys), dtype=np.int64)
    first[inverse[::-1]] = np.arange(len(inverse))[::-1]
    vertices = refined_to_mm(all_pts[first], pitch, clearance, origin)
    faces = []
    start = 0
    for f in pfaces:
        loops = []
        for loop in f.loops:
            loops.append(inverse[start:start + len(loop)].astype(np.int64))
            start += len(loop)
        faces.append(PolygonFace(axis=f.axis, normal=f.normal, loops=tuple(loops)))
    return vertices, faces


def piece_mesh(
    cells: np.ndarray, pitch: float, clearance: float, origin: ArrayLike = (0.0, 0.0, 0.0),
    fills: ArrayLike | None = None,
) -> trimesh.Trimesh:
    """A watertight, outward-wound, manifold triangle mesh of the eroded piece in model coordinates (mm).

    Each merged planar face is triangulated on its own corners (no interior vertices), and faces share the
    vertices along common edges, so the mesh has no cracks or T-junctions. A piece whose cells meet only
    along an edge or at a corner yields one body per face-connected part.
    """
    return polygon_mesh(*piece_polygons(cells, pitch, clearance, origin, fills))


def _without_slivers(tris: np.ndarray, vertices: np.ndarray, u_ax: int, v_ax: int, tolerance: float) -> np.ndarray:
    """``tris`` (one planar face's triangles, wound one way) with no zero-area triangle left, and no side
    of a triangle running past a corner.

    Along a line through several corners of the face (holes in a row, a hole's side in line with the
    outline, loops touching at a corner) the triangulator may lay slivers: zero-area triangles whose
    sides add uses to the face's edges, so the mesh is not manifold there. Dropping them covers the same
    area; where a remaining triangle's side then runs past a sliver's corner (a T-junction), the triangle is
    split in two at that corner, until no side does. ``tolerance``: twice the area under which a triangle is
    a sliver (:func:`_sliver_tolerance`)."""
    uv = vertices[:, [u_ax, v_ax]]
    a, b, c = uv[tris[:, 0]], uv[tris[:, 1]], uv[tris[:, 2]]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    flat = np.abs(area) <= tolerance
    if not flat.any():
        return tris
    loose = np.unique(tris[flat]).tolist()   # the corners a side may now run past

    def corner_inside(p: int, q: int) -> int | None:
        d = uv[q] - uv[p]
        length2 = float(d @ d)
        for m in loose:
            if m in (p, q):
                continue
            e = uv[m] - uv[p]
            along = float(d @ e)
            if 0.0 < along < length2 and abs(float(d[0] * e[1] - d[1] * e[0])) <= tolerance:
                return m
        return None

    done: list[list[int]] = []
    todo = tris[~flat].tolist()
    while todo:
        t = todo.pop()
        for k in range(3):
            p, q, r = t[k], t[(k + 1) % 3], t[(k + 2) % 3]
            m = corner_inside(p, q)
            if m is not None:
                todo += [[p, m, r], [m, q, r]]   # (p, q, r) split at m on its side p-q, wound the same way
                break
        else:
            done.append(t)
    return np.asarray(done, dtype=np.int64).reshape(-1, 3)


def polygon_mesh(vertices: np.ndarray, faces: list[PolygonFace]) -> trimesh.Trimesh:
    """The triangle mesh of an indexed polygon surface from :func:`piece_polygons` (what :func:`piece_mesh`
    returns): each face triangulated on its own corners, the vertices (and their order) kept as given."""
    tris = []
    for f in faces:
        u_ax, v_ax = (f.axis + 1) % 3, (f.axis + 2) % 3
        polys = []
        for ids in f.loops:
            xy = vertices[ids][:, [u_ax, v_ax]]
            if f.normal < 0:  # loops are CCW seen from outside, i.e. CW in (u, v): mirror u
                xy = xy * np.array([-1.0, 1.0])
            polys.append(np.ascontiguousarray(xy))
        t = np.concatenate(f.loops)[np.asarray(manifold3d.triangulate(polys), dtype=np.int64).reshape(-1, 3)]
        # a hole that touches the outer loop at a vertex lists that vertex twice; the zero-area slivers the
        # triangulator puts between the two copies vanish once they are one vertex again
        keep = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 2] != t[:, 0])
        tris.append(t[keep])
    # slivers between distinct corners are rare: look for them over the whole mesh at once, then mend only
    # the faces that have one
    corners = vertices[np.concatenate(tris)]
    doubled = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    tolerance = _sliver_tolerance(vertices)
    face_of = np.repeat(np.arange(len(tris)), [len(t) for t in tris])
    for n in np.unique(face_of[doubled <= tolerance]).tolist():
        axis = faces[n].axis
        tris[n] = _without_slivers(tris[n], vertices, (axis + 1) % 3, (axis + 2) % 3, tolerance)
    return trimesh.Trimesh(vertices=vertices, faces=np.concatenate(tris), process=False)


def _sliver_tolerance(vertices: np.ndarray) -> float:
    """Twice the area under which a triangle of a piece's surface counts as a sliver (zero area up to
    rounding): 1e-9 of the square of the piece's extent."""
    span = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 0.0
    return 1e-9 * max(span, 1.0) ** 2


# --------------------------------------------------------------------------------------------------
# smooth puzzles: the region of a piece eroded against the other pieces only


def _touch_axis(g: np.ndarray, axis: int) -> np.ndarray:
    """Triple ``g`` along ``axis``: sub-index 0 touches the cell or its low neighbour, 1 the cell, 2 the cell or its high neighbour."""
    return _triple_axis(g, axis, np.logical_or)


def region_occupancy(labels: ArrayLike, piece: int, obstacles: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The region of a smooth piece on the 3x-refined grid: its cells minus every other piece's cells grown by the clearance.

    Same sub-boxes and return convention as :func:`refined_occupancy`: a sub-box of one of the piece's cells
    is kept iff none of the cells it touches (the cell itself and, for a face / edge / corner sub-box, its
    neighbours across that face / edge / corner) belongs to another piece. Faces towards unowned cells (label
    0, outside the model) are not moved, so the region is the contract's ``cells(P) - grown(other pieces)``
    for every ``0 < clearance < pitch / 2``; cutting it by the model gives the printed piece. ``obstacles``
    (bool mask like ``labels``) are unowned cells the piece keeps its clearance from as well (the smooth
    pieces' dropped cells and the flanks of edge and corner contacts, :class:`interlock.solids.smooth.SmoothPieces`).
    """
    labels = np.asarray(labels)
    cells = _as_cells(np.argwhere(labels == piece))
    lo = cells.min(axis=0) - 1
    hi = cells.max(axis=0) + 2
    padded = np.pad(labels, 1)  # label 0 around the grid: owned by no piece
    window = padded[lo[0] + 1:hi[0] + 1, lo[1] + 1:hi[1] + 1, lo[2] + 1:hi[2] + 1]
    mine = window == piece
    foreign = (window > 0) & ~mine
    if obstacles is not None:
        foreign |= np.pad(np.asarray(obstacles, dtype=bool), 1)[lo[0] + 1:hi[0] + 1, lo[1] + 1:hi[1] + 1,
                                                                lo[2] + 1:hi[2] + 1] & ~mine
    own = mine
    for axis in range(3):
        own = np.repeat(own, 3, axis=axis)
        foreign = _touch_axis(foreign, axis)
    return own & ~foreign, 3 * lo


def region_boxes(labels: ArrayLike, piece: int, obstacles: ArrayLike | None = None) -> ParametricBoxes:
    """The region of :func:`region_occupancy` as few disjoint parametric boxes (order as :func:`eroded_boxes`)."""
    kept, offset = region_occupancy(labels, piece, obstacles)
    boxes = _boxes_from_grid(kept)
    lo_cell, lo_sign = _split_boundary(boxes[:, 0] + offset)
    hi_cell, hi_sign = _split_boundary(boxes[:, 1] + offset)
    return ParametricBoxes(lo_cell=lo_cell, lo_sign=lo_sign, hi_cell=hi_cell, hi_sign=hi_sign)


# --------------------------------------------------------------------------------------------------
# self-contact slits: closing the gap where two cells of one piece meet only along an edge or at a corner
#
# The erosion above takes one piece alone, so where two of its cells meet only along an edge (or a corner)
# their eroded parts come 2 * clearance apart there: a slit, open to whatever lies in the other cells around
# that edge. ``contact_fills`` looks at the whole puzzle and closes such a slit with sub-boxes of the same
# refined grid wherever the space is not needed for clearance from another piece:
#
# * a fill sub-box lies in a cell of the piece or in an empty cell (never in another piece's cell), holds no
#   material yet, and touches no other piece's material, not even at a corner (so every point of another
#   piece stays at least ``clearance`` away);
# * along each axis, if the next sub-box is a ``clearance``-thick one, the one after it holds no other
#   piece's material (so where faces face each other the gap stays at least ``2 * clearance``; a middle
#   sub-box is ``pitch - 2 clearance > 2 clearance`` thick because the clearance is below a quarter of the
#   pitch);
# * a site (the four edge sub-boxes along one contact edge, or the eight corner sub-boxes around one contact
#   vertex, plus the sub-boxes of the piece's own cells between them and the cells' cores that this closure
#   needs) is filled only as a whole, only if the piece stays well-composed there (no two sub-boxes meeting
#   only along an edge or at a corner, so the solid stays a 2-manifold) and only if the contact is then
#   closed (the piece's parts in the contact's cells are face-connected).
#
# Sites are taken in a fixed order (edges by axis and position, then vertices; pieces in id order), each
# seeing the fills before it, so the result is deterministic. Where the other cells around a contact belong
# to other pieces on both sides the slit stays: any material there would come closer than the clearance to
# one of them. The fills sit on the same parametric planes, so they hold for every clearance below pitch / 4.


def _owner_refined(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(owner, material) on the 3x-refined grid of ``labels`` padded by one empty cell: ``owner`` is the label
    of the cell each sub-box lies in, ``material`` the piece whose plain erosion keeps the sub-box (0: none)."""
    lab = np.pad(np.asarray(labels, dtype=np.int32), 1)
    owner = lab
    mat = lab
    for axis in range(3):
        owner = np.repeat(owner, 3, axis=axis)
        g = np.moveaxis(mat, axis, 0)
        prev = np.zeros_like(g)
        prev[1:] = g[:-1]
        nxt = np.zeros_like(g)
        nxt[:-1] = g[1:]
        out = np.stack([np.where(g == prev, g, 0), g, np.where(g == nxt, g, 0)], axis=1)
        mat = np.moveaxis(out.reshape((3 * g.shape[0],) + g.shape[1:]), 0, axis)
    return owner, mat


def _face_components(block: np.ndarray) -> int:
    """Number of face-connected components of a small boolean array."""
    return int(ndimage.label(block)[1])


def _contact_sites(labels: np.ndarray) -> list[tuple[int, int, tuple[int, ...], tuple[slice, ...]]]:
    """Every self-contact as ``(kind, piece, position, cell window)`` in padded cell coordinates.

    kind 0: an edge along axis ``position[0]`` where the piece holds exactly two diagonal cells of the 2 x 2
    square; kind 1: a 2 x 2 x 2 block whose cells of the piece are not face-connected and no two of which
    meet along an edge (a corner contact). The window is the block of cells of the contact.
    """
    lab = np.pad(np.asarray(labels, dtype=np.int32), 1)
    sites = []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        g = np.moveaxis(lab, (a, b, c), (0, 1, 2))
        p00, p11 = g[:, :-1, :-1], g[:, 1:, 1:]
        p10, p01 = g[:, 1:, :-1], g[:, :-1, 1:]
        for x, y, u, v in ((p00, p11, p10, p01), (p10, p01, p00, p11)):
            hit = (x > 0) & (x == y) & (u != x) & (v != x)
            for i, j, k in np.argwhere(hit):
                pos = [0, 0, 0]
                pos[a], pos[b], pos[c] = int(i), int(j), int(k)
                win = [slice(None)] * 3
                win[a] = slice(pos[a], pos[a] + 1)
                win[b] = slice(pos[b], pos[b] + 2)
                win[c] = slice(pos[c], pos[c] + 2)
                sites.append((0, int(x[i, j, k]), (a, *pos), tuple(win)))
    # corner contacts: two cells of a piece at opposite corners of a 2 x 2 x 2 block, not joined within it
    blocks = [lab[i:lab.shape[0] - 1 + i, j:lab.shape[1] - 1 + j, k:lab.shape[2] - 1 + k]
              for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    for d in range(4):  # the four body diagonals: corner d and 7 - d
        x, y = blocks[d], blocks[7 - d]
        for pos in np.argwhere((x > 0) & (x == y)):
            i, j, k = (int(t) for t in pos)
            piece = int(x[i, j, k])
            cube = lab[i:i + 2, j:j + 2, k:k + 2] == piece
            if _face_components(cube) < 2:
                continue
            # an edge contact inside the block is handled as an edge site
            if any((cube[:, 0, 0] & cube[:, 1, 1]).any() or (cube[:, 1, 0] & cube[:, 0, 1]).any()
                   for cube in (cube, cube.transpose(1, 2, 0), cube.transpose(2, 0, 1))):
                continue
            sites.append((1, piece, (i, j, k), (slice(i, i + 2), slice(j, j + 2), slice(k, k + 2))))
    sites.sort(key=lambda s: (s[0], s[2], s[1]))
    return sites


def _site_subboxes(kind: int, position: tuple[int, ...]) -> np.ndarray:
    """Refined (padded) indices of the sub-boxes at a contact: the edge column or the corner cube."""
    if kind == 0:
        a, *pos = position
        out = []
        for db in (0, 1):
            for dc in (0, 1):
                r = [0, 0, 0]
                b, c = (a + 1) % 3, (a + 2) % 3
                r[a] = 3 * pos[a] + 1
                r[b] = 3 * (pos[b] + db) + (2 if db == 0 else 0)
                r[c] = 3 * (pos[c] + dc) + (2 if dc == 0 else 0)
                out.append(r)
        return np.array(out, dtype=np.int64)
    base = np.array(position, dtype=np.int64)
    return np.array([3 * (base + np.array(o)) + np.where(np.array(o) == 0, 2, 0)
                     for o in np.ndindex(2, 2, 2)], dtype=np.int64)


def _allowed(mat: np.ndarray, owner: np.ndarray, r: np.ndarray, piece: int) -> bool:
    """Whether sub-box ``r`` may hold ``piece`` without coming closer than the clearance to another piece."""
    i, j, k = (int(t) for t in r)
    if mat[i, j, k] != 0 or owner[i, j, k] not in (0, piece):
        return False
    near = mat[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2, max(k - 1, 0):k + 2]
    if np.any((near != 0) & (near != piece)):
        return False
    for axis in range(3):
        for step in (-1, 1):
            nxt = list(r)
            nxt[axis] += step
            if nxt[axis] % 3 == 1:  # a middle sub-box: thicker than 2 * clearance
                continue
            far = list(r)
            far[axis] += 2 * step
            if not 0 <= far[axis] < mat.shape[axis]:
                continue
            q = mat[tuple(far)]
            if q != 0 and q != piece:
                return False
    return True


def _well_composed(m: np.ndarray) -> bool:
    """No two occupied sub-boxes of ``m`` meet only along an edge or at a corner (nor two empty ones), so the
    union of the occupied boxes has a 2-manifold boundary."""
    m = m.astype(bool)
    for a in range(3):
        g = np.moveaxis(m, a, 0)
        for b_ in (1, 2):
            c_ = 3 - b_
            h = np.moveaxis(g, (b_, c_), (1, 2))
            x00, x11 = h[:, :-1, :-1], h[:, 1:, 1:]
            x10, x01 = h[:, 1:, :-1], h[:, :-1, 1:]
            if np.any((x00 == x11) & (x10 == x01) & (x00 != x10)):
                return False
    corners = [m[i:m.shape[0] - 1 + i, j:m.shape[1] - 1 + j, k:m.shape[2] - 1 + k]
               for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    count = sum(c.astype(np.int8) for c in corners)
    for d in range(4):
        x, y = corners[d], corners[7 - d]
        if np.any(((count == 2) & x & y) | ((count == 6) & ~x & ~y)):
            return False
    return True


def _closed(mat: np.ndarray, window: tuple[slice, ...], piece: int) -> bool:
    """Whether the piece's material within the cells of ``window`` (padded cell coordinates) is one
    face-connected part."""
    rw = tuple(slice(3 * s.start, 3 * s.stop) for s in window)
    return _face_components(mat[rw] == piece) <= 1


def _lower(r: np.ndarray) -> list[np.ndarray]:
    """The sub-boxes of the same cell between sub-box ``r`` and the cell's core (some of its off-middle
    sub-indices moved to the middle): each touches a subset of the cells ``r`` touches."""
    out = []
    off = [axis for axis in range(3) if r[axis] % 3 != 1]
    for mask in range(1, 1 << len(off)):
        q = r.copy()
        for n, axis in enumerate(off):
            if mask >> n & 1:
                q[axis] = 3 * (q[axis] // 3) + 1
        out.append(q)
    return out


def contact_slits(labels: ArrayLike, fills: dict[int, np.ndarray] | None = None) -> tuple[int, int]:
    """``(edge, corner)``: how many self-contacts of the puzzle leave a slit (the piece's eroded parts in
    the contact's cells are not face-connected), with the ``fills`` of :func:`contact_fills` (None: without)."""
    labels = np.asarray(labels)
    owner, mat = _owner_refined(labels)
    if fills:
        for piece, r in fills.items():
            if len(r):
                rr = np.asarray(r, dtype=np.int64) + 3
                mat[rr[:, 0], rr[:, 1], rr[:, 2]] = piece
    counts = [0, 0]
    for kind, piece, _, window in _contact_sites(labels):
        if not _closed(mat, window, piece):
            counts[kind] += 1
    return counts[0], counts[1]


def contact_fills(labels: ArrayLike) -> dict[int, np.ndarray]:
    """The sub-boxes that close self-contact slits, per piece (module notes above).

    Parameters
    ----------
    labels : (X, Y, Z) int array
        Piece id per cell (0: empty), as :attr:`interlock.puzzle.Puzzle.labels`.

    Returns
    -------
    dict of int to (m, 3) int64 array
        Piece id -> refined indices (``3 * cell + sub-index``, in the cells' coordinates) of the extra
        sub-boxes, sorted; pieces without fills are left out. Pass them as ``fills`` to
        :func:`refined_occupancy` and the functions built on it.
    """
    labels = np.asarray(labels)
    key = (labels.shape, labels.dtype.str, labels.tobytes())
    hit = _FILL_CACHE.get(key)
    if hit is not None:
        return hit
    owner, mat = _owner_refined(labels)
    base = mat.copy()
    for kind, piece, position, window in _contact_sites(labels):
        if _closed(mat, window, piece):
            continue
        chosen: list[np.ndarray] = []
        seen: set[tuple[int, int, int]] = set()
        for r in _site_subboxes(kind, position):
            if not _allowed(mat, owner, r, piece):
                continue
            for q in [r] + (_lower(r) if owner[tuple(r)] == piece else []):
                t = (int(q[0]), int(q[1]), int(q[2]))
                if t not in seen and (mat[t] == piece or _allowed(mat, owner, q, piece)):
                    seen.add(t)
                    if mat[t] == 0:
                        chosen.append(q)
        if not chosen:
            continue
        pts = np.array(chosen)
        lo = np.maximum(pts.min(axis=0) - 2, 0)
        hi = np.minimum(pts.max(axis=0) + 3, mat.shape)
        box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))
        before = mat[box].copy()
        mat[pts[:, 0], pts[:, 1], pts[:, 2]] = piece
        if not (_well_composed(mat[box] == piece) and _closed(mat, window, piece)):
            mat[box] = before
    result = {}
    for piece in np.unique(mat[(mat != base)]):
        r = np.argwhere((mat == piece) & (base != piece)) - 3
        result[int(piece)] = r[np.lexsort((r[:, 2], r[:, 1], r[:, 0]))]
    if len(_FILL_CACHE) >= 4:
        _FILL_CACHE.pop(next(iter(_FILL_CACHE)))
    _FILL_CACHE[key] = result
    return result


_FILL_CACHE: dict[tuple, dict[int, np.ndarray]] = {}
