"""Engraved piece numbers (``--labels``, issue 20): where each number goes and the boxes that cut it.

The one definition of the digit geometry. :func:`plan_labels` returns, per piece, an :class:`Engraving`: the
piece's number in a blocky 3 x 5 pixel font, each glyph made of axis-aligned boxes, placed on one face the
piece shares with another piece. Every exporter subtracts the same boxes with its own kernel: manifold3d for
the meshes (STL, 3MF, pictures, viewer, :func:`engrave_mesh`), OCP's Boolean cut for the STEP solids
(:func:`engrave_solid`), ``difference() { piece; boxes }`` in ``puzzle.scad`` and a ``Part::Cut`` in the
FreeCAD macro (both read the parametric form, :meth:`Engraving.terms`).

Where (design notes)
--------------------
* A *contact face* of piece P is the face of one of P's cells whose neighbour across it belongs to another
  piece Q. Once assembled such a face is covered by Q (2 * clearance away), so an engraving there is hidden,
  as puzzlecad's labels are. On each plane (axis, sign, cell boundary) the contact faces form a 2D mask; its
  maximal rectangles (histogram method) are the candidate places. Inside such a rectangle every cell is P's
  and its face is exposed, so the eroded piece is flat there, inset by at most ``clearance`` at the
  rectangle's edges: digits kept :data:`LABEL_MARGIN_MM` further in lie wholly on that flat face.
* Printable walls: behind every cell of the rectangle the piece must go on (a run of P's cells along the
  inward normal) for at least ``depth + min_wall + 2 * clearance``, so the engraving never cuts into a wall
  thinner than ``min_wall`` (the make option that bounds walls behind cuts).
* Size: the pixel edge is as large as fits, up to :data:`LABEL_PIXEL_MAX_MM`; a rectangle where it would be
  below :data:`LABEL_PIXEL_MIN_MM` does not fit. The text runs along the rectangle's longer way (the larger
  pixel), reading the right way round seen from outside the face, with its top towards +z on a vertical face
  (+y on a horizontal one) when both ways give the same size.
* Choice (deterministic): the fitting rectangle of the largest area, then the larger pixel, then the lowest
  (axis, sign, plane, corner, way up). A piece with no fitting rectangle is skipped (the caller warns).

Why it is safe
--------------
Each box spans, along the face normal, from the cell boundary (in the 2 * clearance gap, where the piece has no
material) to ``depth`` below the eroded face, and in the face's plane lies inside the rectangle: the cut removes
exactly ``depth`` x (box area) of material, only from a hidden contact face (:meth:`Engraving.volume`).
Engraving only removes material, so it never blocks a slide: it reduces contact area, not blocking. Blocking
and the disassembly are decided on the voxels (:mod:`interlock.core.verify`), which the engraving does not
change, so ``puzzle.json`` is the same with or without labels (it only records that they were cut).

Cost (measured, demo model at 20 voxels, 30 pieces, one core): placing all numbers 0.4 s (a 100^3 grid in 60
pieces: 2 s; planes are tried largest first and stop once none can beat the best rectangle), the mesh cuts 0.3 s,
the OCP cuts of the STEP solids about 0.5 s per piece (0.3 s for a 100-face piece, 1.2 s for a 600-face one; the
Boolean scales with the piece's faces), so ``--labels`` mostly adds to the STEP stage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import ndimage

__all__ = [
    "LABEL_DEPTH_MM",
    "LABEL_MARGIN_MM",
    "LABEL_PIXEL_MAX_MM",
    "LABEL_PIXEL_MIN_MM",
    "GLYPHS",
    "Engraving",
    "text_boxes",
    "plan_labels",
    "engrave_mesh",
    "engrave_solid",
    "engrave_all",
]

#: How deep the numbers are cut (mm): shallow, a couple of layers.
LABEL_DEPTH_MM = 0.4
#: Largest pixel edge of the 3 x 5 font (mm): digits at most 5 mm tall.
LABEL_PIXEL_MAX_MM = 1.0
#: Smallest pixel edge that still prints as a readable stroke (mm).
LABEL_PIXEL_MIN_MM = 0.5
#: Free border (mm) between the digits and the edge of the flat contact face (on top of the clearance inset).
LABEL_MARGIN_MM = 0.4

#: The 3 x 5 pixel font, rows top to bottom ('#' is cut).
GLYPHS: dict[str, tuple[str, ...]] = {
    "0": ("###", "#.#", "#.#", "#.#", "###"),
    "1": (".#.", "##.", ".#.", ".#.", "###"),
    "2": ("###", "..#", "###", "#..", "###"),
    "3": ("###", "..#", "###", "..#", "###"),
    "4": ("#.#", "#.#", "###", "..#", "..#"),
    "5": ("###", "#..", "###", "..#", "###"),
    "6": ("###", "#..", "###", "#.#", "###"),
    "7": ("###", "..#", "..#", "..#", "..#"),
    "8": ("###", "#.#", "###", "#.#", "###"),
    "9": ("###", "#.#", "###", "..#", "###"),
}
_ROWS = 5


def text_columns(text: str) -> int:
    """Pixel columns of ``text``: 3 per glyph and one blank column between glyphs."""
    return 4 * len(text) - 1


def text_boxes(text: str) -> np.ndarray:
    """The pixels of ``text`` as disjoint rectangles in pixel units, ``(m, 4)`` rows ``(col0, col1, row0, row1)``.

    Rows count from the top; each rectangle is a run of set pixels along a row, merged with the equal runs of
    the rows below it. Deterministic order (by top row, then column).

    Raises
    ------
    ValueError
        For a character that has no glyph.
    """
    bitmap = np.zeros((_ROWS, text_columns(text)), dtype=bool)
    for n, char in enumerate(text):
        glyph = GLYPHS.get(char)
        if glyph is None:
            raise ValueError(f"no glyph for {char!r}: labels are digits")
        for row, line in enumerate(glyph):
            for col, mark in enumerate(line):
                bitmap[row, 4 * n + col] = mark == "#"
    open_runs: dict[tuple[int, int], list[int]] = {}
    rects: list[list[int]] = []
    for row in range(_ROWS):
        padded = np.concatenate([[False], bitmap[row], [False]]).astype(np.int8)
        step = np.diff(padded)
        runs = list(zip(np.flatnonzero(step == 1).tolist(), np.flatnonzero(step == -1).tolist()))
        for c0, c1 in runs:
            rect = open_runs.get((c0, c1))
            if rect is not None and rect[3] == row:
                rect[3] = row + 1
            else:
                rect = [c0, c1, row, row + 1]
                rects.append(rect)
                open_runs[(c0, c1)] = rect
    return np.array(sorted(rects, key=lambda r: (r[2], r[0])), dtype=np.int64).reshape(-1, 4)


@dataclass(frozen=True)
class Engraving:
    """One piece's engraved number: where it is and the boxes that cut it.

    Every box coordinate is ``origin + pitch * half / 2 + clearance * sign + offset`` (arrays of shape
    (m, 2, 3): box, min / max corner, axis), so CAD files keep it live in ``pitch`` and ``clearance``.

    Attributes
    ----------
    piece : int
        The piece id; ``text`` is its number.
    text : str
        The digits cut.
    axis, normal : int
        The face's normal axis (0, 1, 2) and outward sign (+1 / -1).
    boundary : int
        Cell boundary index of the contact plane along ``axis`` (the face lies at
        ``pitch * boundary - clearance * normal``).
    rect : tuple of int
        The contact rectangle ``(u0, u1, v0, v1)`` in cells along axes ``(axis + 1) % 3`` and ``(axis + 2) % 3``.
    other : tuple of int
        The pieces across the rectangle (that hide the number).
    pixel : float
        Pixel edge in mm.
    depth : float
        Cut depth in mm.
    """

    piece: int
    text: str
    axis: int
    normal: int
    boundary: int
    rect: tuple[int, int, int, int]
    other: tuple[int, ...]
    pixel: float
    depth: float
    half: np.ndarray
    sign: np.ndarray
    offset: np.ndarray

    def __len__(self) -> int:
        return int(self.half.shape[0])

    def boxes(self, pitch: float, clearance: float, origin: ArrayLike = (0.0, 0.0, 0.0)) -> np.ndarray:
        """The cutting boxes in mm, ``(m, 2, 3)``: ``[:, 0]`` min corner, ``[:, 1]`` max corner."""
        o = np.asarray(origin, dtype=np.float64)
        return o + pitch * self.half.astype(np.float64) / 2 + clearance * self.sign.astype(np.float64) + self.offset

    def volume(self, pitch: float, clearance: float) -> float:
        """The material the cut removes (mm^3): ``depth`` times the area of every box (boxes are disjoint)."""
        b = self.boxes(pitch, clearance)
        size = b[:, 1] - b[:, 0]
        u, v = (self.axis + 1) % 3, (self.axis + 2) % 3
        return float(np.sum(size[:, u] * size[:, v]) * self.depth)

    def terms(self) -> list[tuple[tuple[tuple[int, int, float], ...], tuple[tuple[int, int, float], ...]]]:
        """Per box ``(lo, hi)``, each three ``(half, sign, offset)`` terms: the parametric form for CAD files."""
        out = []
        for m in range(len(self)):
            corners = tuple(tuple((int(self.half[m, k, a]), int(self.sign[m, k, a]), float(self.offset[m, k, a]))
                                  for a in range(3)) for k in range(2))
            out.append(corners)
        return out

    def describe(self) -> str:
        """E.g. ``"-y face towards piece 4"``."""
        axis = "xyz"[self.axis]
        others = ", ".join(str(p) for p in self.other)
        return f"{'+' if self.normal > 0 else '-'}{axis} face towards piece{'s' if len(self.other) > 1 else ''} {others}"


def _maximal_rectangles(mask: np.ndarray) -> set[tuple[int, int, int, int]]:
    """A superset of the maximal all-True rectangles ``(u0, u1, v0, v1)`` of a 2D mask (histogram method:
    for every row, each bar of the histogram of True runs ending there, widened as far as it stays as high)."""
    nu, nv = mask.shape
    heights = np.zeros(nu, dtype=np.int64)
    found: set[tuple[int, int, int, int]] = set()
    for v in range(nv):
        heights = np.where(mask[:, v], heights + 1, 0)
        bars = heights.tolist() + [0]
        stack: list[int] = []  # columns of increasing height
        for u, h in enumerate(bars):
            while stack and bars[stack[-1]] >= h:
                height = bars[stack.pop()]
                left = stack[-1] + 1 if stack else 0
                if height > 0:
                    found.add((left, u, v - height + 1, v + 1))
            stack.append(u)
    return found


def _fit(width: float, height: float, columns: int, axis: int) -> tuple[float, int]:
    """(pixel edge, rank) for text of ``columns`` x 5 pixels on a face with normal ``axis``, in a ``width`` (along
    u = (axis + 1) % 3) x ``height`` (along v = (axis + 2) % 3) area in mm; pixel 0 when nothing fits.

    Rank 0 is the preferred way up (+z on a vertical face, +y on a horizontal one), rank 1 the other; the text
    takes the way that gives the larger pixel, the preferred one on a tie (see :func:`_up_axis`)."""
    u, v = (axis + 1) % 3, (axis + 2) % 3
    pixels = {v: min(LABEL_PIXEL_MAX_MM, width / columns, height / _ROWS),  # up along v: the text runs along u
              u: min(LABEL_PIXEL_MAX_MM, height / columns, width / _ROWS)}
    preferred = 2 if axis != 2 else 1
    other = u if preferred == v else v
    rank = 0 if pixels[preferred] >= pixels[other] else 1
    pixel = pixels[preferred if rank == 0 else other]
    return (pixel, rank) if pixel >= LABEL_PIXEL_MIN_MM else (0.0, rank)


def _up_axis(axis: int, rank: int) -> int:
    """The in-plane axis the text's up points along (positive way) for a :func:`_fit` rank."""
    preferred = 2 if axis != 2 else 1
    return preferred if rank == 0 else 3 - axis - preferred


def _axes_of_text(axis: int, normal: int, up_axis: int) -> tuple[np.ndarray, np.ndarray]:
    """(right, up) unit vectors of the text on a face with outward ``normal`` along ``axis``: up is +``up_axis``
    and right = up x outward, so right x up is the outward normal and the digits read the right way round
    seen from outside the face."""
    up = np.zeros(3, dtype=np.int64)
    up[up_axis] = 1
    outward = np.zeros(3, dtype=np.int64)
    outward[axis] = normal
    return np.cross(up, outward), up


def _candidates(window: np.ndarray, corner: np.ndarray, piece: int, pitch: float, clearance: float,
                min_wall: float, depth: float, columns: int):
    """The fitting places of ``piece``'s number that may be the best: tuples sortable into the order of
    preference (places smaller than one already found are left out).

    ``window`` is the labels around the piece's bounding box with one more cell on every side (0 beyond the
    grid); its index 0 is grid cell ``corner``. The places are in grid coordinates.
    """
    mine = window == piece
    need = depth + min_wall + 2.0 * clearance  # material behind the face, along the inward normal
    cells_needed = int(np.ceil(need / pitch - 1e-12))
    inset = 2.0 * (clearance + LABEL_MARGIN_MM)
    out = []
    planes = []
    for axis in range(3):
        for normal in (1, -1):
            # the label across each face at +normal; the roll wraps only on the border, where mine is False
            across = np.roll(window, -normal, axis=axis)
            contact = mine & (across > 0) & (across != piece)
            if not contact.any():
                continue
            # run of the piece's cells from each cell along -normal (the wall behind a face at +normal)
            run = np.zeros(window.shape, dtype=np.int64)
            order = range(window.shape[axis]) if normal > 0 else range(window.shape[axis] - 1, -1, -1)
            previous = None
            for k in order:
                sl = [slice(None)] * 3
                sl[axis] = k
                here = mine[tuple(sl)].astype(np.int64)
                run[tuple(sl)] = here if previous is None else here * (previous + 1)
                previous = run[tuple(sl)]
            usable = contact & (run >= cells_needed)
            for k in np.flatnonzero(usable.any(axis=tuple(a for a in range(3) if a != axis))):
                sl = [slice(None)] * 3
                sl[axis] = int(k)
                plane = usable[tuple(sl)]
                # the 2D slice keeps the other two axes in increasing order; put them as (u, v)
                planes.append((axis, normal, int(k), plane if axis != 1 else plane.T))
    # largest planes first: a plane with fewer contact cells than the best rectangle found cannot hold the choice
    planes.sort(key=lambda item: (-int(item[3].sum()), item[0], -item[1], item[2]))
    best = 0
    for axis, normal, k, mask in planes:
        if int(mask.sum()) < best:
            break
        u_ax, v_ax = (axis + 1) % 3, (axis + 2) % 3
        layer = k + int(corner[axis])
        boundary = layer + 1 if normal > 0 else layer
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        du, dv = int(rows[0]), int(cols[0])  # the mask cropped to its contact cells
        for a0, a1, b0, b1 in _maximal_rectangles(mask[du:int(rows[-1]) + 1, dv:int(cols[-1]) + 1]):
            area = (a1 - a0) * (b1 - b0)
            if area < best:
                continue
            u0, u1 = a0 + du + int(corner[u_ax]), a1 + du + int(corner[u_ax])
            v0, v1 = b0 + dv + int(corner[v_ax]), b1 + dv + int(corner[v_ax])
            pixel, rank = _fit((u1 - u0) * pitch - inset, (v1 - v0) * pitch - inset, columns, axis)
            if pixel <= 0.0:
                continue
            best = max(best, area)
            out.append((-area, -pixel, axis, -normal, boundary, u0, v0, u1, v1, rank))
    return out


def _engraving(labels: np.ndarray, piece: int, choice: tuple, depth: float) -> Engraving:
    _, neg_pixel, axis, neg_normal, boundary, u0, v0, u1, v1, rank = choice
    normal, pixel = -neg_normal, -neg_pixel
    text = str(piece)
    u_ax, v_ax = (axis + 1) % 3, (axis + 2) % 3
    right, up = _axes_of_text(axis, normal, _up_axis(axis, rank))
    rects = text_boxes(text)
    width, height = text_columns(text) * pixel, _ROWS * pixel
    m = len(rects)
    half = np.zeros((m, 2, 3), dtype=np.int64)
    sign = np.zeros((m, 2, 3), dtype=np.int64)
    offset = np.zeros((m, 2, 3), dtype=np.float64)
    centre_half = {u_ax: u0 + u1, v_ax: v0 + v1}
    for n, (c0, c1, r0, r1) in enumerate(rects):
        # the rectangle in text coordinates (x right, y up) around the text's centre
        x0, x1 = -width / 2 + c0 * pixel, -width / 2 + c1 * pixel
        y0, y1 = height / 2 - r1 * pixel, height / 2 - r0 * pixel
        for a in (u_ax, v_ax):
            ends = (x0 * right[a] + y0 * up[a], x1 * right[a] + y1 * up[a])
            half[n, :, a] = centre_half[a]
            offset[n, 0, a], offset[n, 1, a] = min(ends), max(ends)
        # along the normal: from the cell boundary (in the gap) to `depth` below the eroded face
        outer = (2 * boundary, 0, 0.0)
        inner = (2 * boundary, -normal, -normal * depth)
        low, high = (inner, outer) if normal > 0 else (outer, inner)
        half[n, 0, axis], sign[n, 0, axis], offset[n, 0, axis] = low
        half[n, 1, axis], sign[n, 1, axis], offset[n, 1, axis] = high
    # the pieces across the rectangle
    sl = [slice(None)] * 3
    sl[axis] = boundary - 1 if normal > 0 else boundary
    sl[u_ax] = slice(u0, u1)
    sl[v_ax] = slice(v0, v1)
    across = [slice(None)] * 3
    across[axis] = sl[axis] + normal
    across[u_ax], across[v_ax] = sl[u_ax], sl[v_ax]
    other = tuple(int(p) for p in np.unique(labels[tuple(across)]))
    return Engraving(piece=piece, text=text, axis=axis, normal=normal, boundary=boundary, rect=(u0, u1, v0, v1),
                     other=other, pixel=float(pixel), depth=depth, half=half, sign=sign, offset=offset)


def plan_labels(labels: ArrayLike, pitch: float, clearance: float, min_wall: float,
                depth: float = LABEL_DEPTH_MM) -> tuple[dict[int, Engraving], list[int]]:
    """Where every piece's number is engraved (see the module notes).

    Parameters
    ----------
    labels : (X, Y, Z) int array
        Piece id per cell (0: empty), as :attr:`interlock.puzzle.Puzzle.labels`.
    pitch, clearance : float
        Cell edge and clearance per face (mm), ``0 < clearance < pitch / 2``.
    min_wall : float
        The thinnest wall (mm) that may stay behind the engraving.
    depth : float
        Cut depth (mm).

    Returns
    -------
    (dict, list)
        Piece id -> :class:`Engraving` for the pieces that have room, and the ids of those skipped.

    Raises
    ------
    ValueError
        For a clearance outside ``(0, pitch / 2)`` or a depth or wall that is not positive.
    """
    labels = np.asarray(labels)
    if not 0.0 < clearance < pitch / 2.0:
        raise ValueError(f"clearance {clearance} must lie strictly between 0 and pitch/2 = {pitch / 2}")
    if not (depth > 0 and min_wall > 0):
        raise ValueError("the label depth and the minimum wall must be positive")
    engravings: dict[int, Engraving] = {}
    skipped: list[int] = []
    padded = np.pad(labels, 1)  # 0 beyond the grid: nobody
    for index, box in enumerate(ndimage.find_objects(np.asarray(labels, dtype=np.int64))):
        if box is None:
            continue
        piece = index + 1
        window = padded[tuple(slice(b.start, b.stop + 2) for b in box)]  # the box and one more cell around it
        corner = np.array([b.start - 1 for b in box], dtype=np.int64)
        found = _candidates(window, corner, piece, pitch, clearance, min_wall, depth, text_columns(str(piece)))
        if not found:
            skipped.append(piece)
            continue
        engravings[piece] = _engraving(labels, piece, min(found), depth)
    return engravings, skipped


def engrave_mesh(mesh, engraving: Engraving | None, pitch: float, clearance: float, origin: ArrayLike):
    """``mesh`` (a watertight trimesh in model coordinates) with the engraving cut out (manifold3d, float64).

    Returns the mesh itself when ``engraving`` is None.

    Raises
    ------
    ValueError
        When manifold3d does not accept the mesh as a closed manifold.
    """
    if engraving is None:
        return mesh
    import manifold3d
    import trimesh

    body = manifold3d.Manifold(manifold3d.Mesh64(vert_properties=np.ascontiguousarray(mesh.vertices, dtype=np.float64),
                                                 tri_verts=np.ascontiguousarray(mesh.faces, dtype=np.uint32)))
    if body.status() != manifold3d.Error.NoError:
        raise ValueError(f"piece {engraving.piece}: its mesh is not a closed manifold ({body.status()})")
    cutters = [manifold3d.Manifold.cube(tuple(float(s) for s in box[1] - box[0])).translate(
        tuple(float(t) for t in box[0])) for box in engraving.boxes(pitch, clearance, origin)]
    out = (body - manifold3d.Manifold.batch_boolean(cutters, manifold3d.OpType.Add)).to_mesh64()
    return trimesh.Trimesh(vertices=np.asarray(out.vert_properties, dtype=np.float64)[:, :3],
                           faces=np.asarray(out.tri_verts, dtype=np.int64), process=False)


def engrave_solid(solid, engraving: Engraving | None, pitch: float, clearance: float, origin: ArrayLike):
    """A build123d ``Solid`` with the engraving cut out of ``solid`` (an OCP shape or a build123d object; OCP
    Boolean cut, coplanar faces unified).

    Returns the solid itself when ``engraving`` is None.

    Raises
    ------
    ValueError
        When the cut is not one valid solid.
    """
    if engraving is None:
        return solid
    from build123d import Solid
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Cut
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox
    from OCP.collections import List_TopoDS_Shape
    from OCP.gp import gp_Pnt
    from OCP.ShapeUpgrade import ShapeUpgrade_UnifySameDomain
    from OCP.TopAbs import TopAbs_SOLID
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    from .brep import occ_shape

    arguments, tools = List_TopoDS_Shape(), List_TopoDS_Shape()
    arguments.Append(occ_shape(solid))
    for lo, hi in engraving.boxes(pitch, clearance, origin):
        tools.Append(BRepPrimAPI_MakeBox(gp_Pnt(*(float(t) for t in lo)), gp_Pnt(*(float(t) for t in hi))).Shape())
    cut = BRepAlgoAPI_Cut()
    cut.SetArguments(arguments)
    cut.SetTools(tools)
    cut.SetRunParallel(False)  # pieces run in parallel processes instead (engrave_all)
    cut.SetUseOBB(True)  # skip the faces far from the boxes early: about 1.5x faster on big pieces
    cut.Build()
    if not cut.IsDone():
        raise ValueError(f"piece {engraving.piece}: the engraving cut failed")
    unify = ShapeUpgrade_UnifySameDomain(cut.Shape(), True, True, False)
    unify.Build()
    explorer = TopExp_Explorer(unify.Shape(), TopAbs_SOLID)
    found = []
    while explorer.More():
        found.append(TopoDS.Solid(explorer.Current()))
        explorer.Next()
    if len(found) != 1 or not BRepCheck_Analyzer(found[0]).IsValid():
        raise ValueError(f"piece {engraving.piece}: the engraved solid is not one valid solid ({len(found)} solids)")
    return Solid(found[0])


def engrave_all(engrave, shapes: dict, engravings: dict, puzzle, clearance: float, jobs: int | None = None) -> dict:
    """``engrave(shape, engravings.get(piece), ...)`` for every piece of ``shapes`` (id -> mesh or solid), on up
    to ``jobs`` processes (:func:`interlock.parallel.map_ordered`: the same results as one process)."""
    from ..parallel import map_ordered

    pieces = sorted(shapes)
    done = map_ordered(lambda piece: engrave(shapes[piece], engravings.get(piece), puzzle.pitch, clearance,
                                             puzzle.origin), pieces, jobs=jobs)
    return dict(zip(pieces, done))


def labels_record(engravings: dict[int, Engraving], skipped: list[int], min_wall: float,
                  depth: float = LABEL_DEPTH_MM) -> dict:
    """What puzzle.json records of the labels (under ``generator.labels``): enough for
    :func:`recorded_engravings` to re-derive every engraving from the puzzle alone."""
    return {"depth": float(depth), "min_wall": float(min_wall), "pieces": sorted(int(p) for p in engravings)}


def recorded_engravings(record: dict | None, labels: ArrayLike, pitch: float, clearance: float) -> dict[int, Engraving]:
    """The engravings a puzzle.json ``generator.labels`` record stands for (empty without one).

    Raises
    ------
    ValueError
        When the record is malformed or names other pieces than the plan gives (the file was edited, or made
        by a version that placed labels differently).
    """
    if not record:
        return {}
    try:
        depth, min_wall = float(record["depth"]), float(record["min_wall"])
        pieces = sorted(int(p) for p in record["pieces"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"generator.labels is not a labels record ({err})") from None
    engravings, _ = plan_labels(labels, pitch, clearance, min_wall, depth)
    if sorted(engravings) != pieces:
        raise ValueError(f"generator.labels lists pieces {pieces} but their placement gives {sorted(engravings)}")
    return engravings


def labels_summary(engravings: dict[int, Engraving], skipped: list[int], pitch: float,
                   clearance: float) -> tuple[dict, list[str]]:
    """The run summary's ``labels`` entry and one warning line per skipped piece."""
    rows = [{"piece": p, "text": e.text, "face": e.describe(), "digit_height_mm": round(5 * e.pixel, 3),
             "depth_mm": e.depth, "volume_mm3": round(e.volume(pitch, clearance), 6)}
            for p, e in sorted(engravings.items())]
    warnings = [f"piece {p}: no hidden contact face has room for its engraved number (digits at least "
                f"{5 * LABEL_PIXEL_MIN_MM:g} mm tall, walls behind them at least the minimum wall), so it is not "
                f"labelled" for p in skipped]
    return {"engraved": rows, "skipped": list(skipped)}, warnings
