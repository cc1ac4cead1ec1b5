"""Geometric checks of a smooth puzzle folder: the printed piece meshes themselves, not their cells.

A smooth puzzle (``puzzle.json`` has ``"surface": "smooth"``) keeps the model's own surface on the outside
of its pieces, so the voxel-mesh comparisons of :mod:`interlock.core.verify` no longer describe what is
printed. This module checks the printed meshes against the model and against each other, from the
definitions alone (it shares no code with the generator that made them), so a mirrored, moved, grown or
substituted piece fails with the check that it breaks named.

Definitions (the contract of smooth puzzles; grid frame as everywhere: cell (i, j, k) spans
``origin + pitch * [i, i+1] x [j, j+1] x [k, k+1]``):

- ``S`` is the model, ``source.stl`` in the folder (puzzle coordinates, a closed manifold).
- ``cells(P)`` is the union of the boxes of the cells piece ``P`` owns (its ``voxels``); ``grown(Q)``
  the union of the boxes of the cells of another piece ``Q``, each grown by ``clearance`` on all sides.
- The region of ``P`` is ``R(P) = cells(P) - union of grown(Q) over Q != P`` and the printed piece is
  ``P' = S ∩ R(P)``, minus any fragment of it not connected to its main body (volume lost).

Checks (each one :class:`~interlock.core.verify.Check`; volumes in mm^3, lengths in mm):

``model``
    ``source.stl`` loads as a closed, oriented 2-manifold of positive volume.
``solids``
    every piece STL loads as a closed, oriented 2-manifold (manifold3d accepts it) of one body
    (``decompose`` gives one part).
``inside model``
    ``vol(P - S) <= tol(P)`` for every piece.
``inside cells``
    ``vol(P - R(P)) <= tol(P)``: the voxel labels really describe the piece, and its faces towards other
    pieces are eroded by at least ``clearance``. ``R(P)`` is the piece's cells minus, grown by ``clearance``,
    the cells of the other pieces, the cells owned by none that hold model material (dropped cells,
    ``vol(S ∩ cell) > MATERIAL_SHARE * pitch^3``) and the cells owned by none that flank an edge or corner
    contact of two pieces (``interlock.puzzle.diagonal_flank_cells``). A mirrored, rotated, moved or substituted piece sticks out
    of its region (or of the model) and fails here.
``cover``
    ``vol(S - union of all owned cells) <= tol(S) + lost_volume``: the owned cells cover the model but for
    cells dropped (label 0) whose volume ``puzzle.json`` reports as lost (``lost_volume``, mm^3, 0 if absent).
``coverage``
    for every piece, the parts of ``S ∩ R(P)`` (``decompose``) that the piece meets are filled by it:
    ``vol(part - P) <= tol(P)``; the parts it does not meet are the dropped fragments. The reported
    ``lost_volume`` must equal the fragments plus the uncovered model (``vol(S - owned cells)``) to the sum of
    the tolerances. Reported with the balance ``vol(S) = sum vol(P') + gaps + fragments + uncovered``.
``gaps``
    every pair of pieces whose cells are neighbours (26-neighbourhood) or whose bounding boxes come within
    ``2 * clearance`` is at least ``2 * clearance - gap_tol`` apart (manifold3d ``min_gap``). Under the
    definitions the gap is exactly ``2 * clearance`` across a face shared by two pieces and at least that
    where two pieces' cells meet along an edge or at a corner (both sides are eroded against the unowned
    cells beside such a contact too: the model's surface alone need not keep them apart there, it may reach
    the shared edge).
``slides``
    each disassembly step moves its piece to infinity without collision. The swept volume of ``P`` along
    ``d`` is exact: ``sweep(P) = P ∪ {x + t d: x on a triangle of P facing +d, t >= 0}`` (a point of the
    sweep outside ``P`` lies on a segment from ``P`` along ``d`` that leaves ``P`` through a triangle facing
    ``+d``). The triangles facing ``+d`` are grouped into edge-connected patches; a patch whose projection
    along ``d`` is one-to-one (its projected triangles' areas add up to the area of their union, to 1e-6
    relative: manifold3d's 2-D unions round to 1e-8 mm) is swept as
    one closed solid (the patch, its copy on a plane beyond every remaining piece, and vertical walls on its
    boundary edges), any other patch triangle by triangle. A step collides when the union of these solids
    and ``P`` meets a piece still in place (one whose bounding box meets the sweep's) with volume above
    ``block_tol``.
``interlocking (geometry)``
    the directional blocking graphs of the printed pieces: an edge ``A -> B`` in ``G(d)`` when ``A``
    translated by ``delta`` along ``d`` meets ``B`` with volume above ``block_tol``, tested for the pairs
    whose cells touch across a face normal to ``d`` (with every piece inside its cells and ``delta`` below
    the pitch no other pair can meet) and whose bounding boxes meet after that shift; ``delta = max(pitch / 4, 4 * clearance)`` (at most
    ``pitch / 2``), well above the ``2 * clearance`` gap, so an edge means real material in the way within a
    quarter cell. The same strongly-connected-components test as the voxel check
    (:func:`interlock.core.verify.stages_interlocking_check`) then runs at every stage. A missing edge only
    makes a group look movable, so a pass is sound: every group of pieces except the key (and its
    complement) collides when nudged by ``delta`` along any of the six directions.

Tolerances. STL stores float32 coordinates: a vertex the generator computed exactly is off by at most
``|x| * 2^-24`` per coordinate, ``|x| * 2^-24 * sqrt(3)`` in all. Where the piece's surface should lie on
the model's surface or on a cell plane, that leaves slivers of thickness at most that, so the volume of
``P - S`` or ``P - R(P)`` of an exact piece is at most ``area(P) * extent * 2^-24 * sqrt(3)``, ``extent``
being the largest coordinate magnitude. ``tol(P) = area(P) * extent * 2^-22 + 1e-9 * pitch^3`` (2.3 times
that bound); ``gap_tol = extent * 2^-21`` (both meshes rounded, 2.3 times the bound); ``block_tol = 1e-6 *
pitch^3``, far above the noise of an intersection of disjoint meshes (0) and far below the overlap of a
real collision (at least ``(delta - 2 * clearance)`` times a contact area).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import manifold3d
import numpy as np
import scipy.sparse
from scipy import ndimage
from scipy.sparse.csgraph import connected_components

from ..puzzle import DIRECTION_VECTORS, MATERIAL_SHARE, DisassemblyStep, diagonal_flank_cells
from ..puzzle_file import PuzzleRecord
from .verify import Check, stages_interlocking_check

__all__ = [
    "SOURCE_STL",
    "is_smooth",
    "load_solid",
    "cells_solid",
    "piece_region",
    "unowned_material_cells",
    "sweep_solids",
    "verify_smooth",
    "GEOMETRY_CHECKS",
]

#: The model file of a smooth puzzle folder (S in puzzle coordinates).
SOURCE_STL = "source.stl"
#: Names of the geometric checks, in the order :func:`verify_smooth` returns them.
GEOMETRY_CHECKS: tuple[str, ...] = ("model", "solids", "inside model", "inside cells", "cover", "coverage",
                                    "gaps", "slides", "interlocking (geometry)")
_NO_ERROR = manifold3d.Error.NoError
_BLOCK_FRACTION = 0.25
_BLOCK_VOLUME = 1e-6


def is_smooth(record: PuzzleRecord) -> bool:
    """Whether a ``puzzle.json`` describes a smooth puzzle (``"surface": "smooth"``)."""
    return record.raw.get("surface") == "smooth"


# --------------------------------------------------------------------------------------------------
# meshes


def load_solid(path: Path) -> tuple[manifold3d.Manifold | None, float, str]:
    """A mesh file as a manifold3d solid: ``(solid, surface area, problem)``.

    ``solid`` is None and ``problem`` one line when the file is missing, unreadable, empty, not a closed
    oriented 2-manifold or of non-positive volume; ``problem`` is ``""`` otherwise. Never raises.
    """
    path = Path(path)
    if not path.is_file():
        return None, 0.0, "file not found"
    try:
        import trimesh

        mesh = trimesh.load(str(path), force="mesh")
    except Exception as err:  # noqa: BLE001 - any loader failure is a failed check, never a crash
        return None, 0.0, f"cannot be loaded ({type(err).__name__}: {' '.join(str(err).split())[:80]})"
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        return None, 0.0, "holds no triangles"
    if not mesh.is_watertight:
        return None, 0.0, f"not closed ({len(mesh.faces)} triangles, some edges not shared by two)"
    if not mesh.is_winding_consistent:
        return None, 0.0, "inconsistent triangle winding"
    solid = manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
                                                tri_verts=np.asarray(mesh.faces, dtype=np.uint32)))
    if solid.status() != _NO_ERROR:
        return None, 0.0, f"not a 2-manifold ({solid.status().name})"
    if not solid.volume() > 0:
        return None, 0.0, f"volume {solid.volume():.6g} is not positive (inside out?)"
    return solid, float(solid.surface_area()), ""


def _runs(cells: np.ndarray) -> np.ndarray:
    """Cells merged into runs along x: rows ``(i0, j, k, i1)`` with cells ``i0..i1-1`` all present."""
    cells = np.unique(np.asarray(cells, dtype=np.int64).reshape(-1, 3), axis=0)
    order = np.lexsort((cells[:, 0], cells[:, 2], cells[:, 1]))
    c = cells[order]
    new = np.ones(len(c), dtype=bool)
    new[1:] = (c[1:, 1] != c[:-1, 1]) | (c[1:, 2] != c[:-1, 2]) | (c[1:, 0] != c[:-1, 0] + 1)
    starts = np.flatnonzero(new)
    stops = np.append(starts[1:], len(c))
    return np.column_stack([c[starts], c[stops - 1, 0] + 1])


def cells_solid(cells: np.ndarray, pitch: float, origin: Sequence[float], grow: float = 0.0) -> manifold3d.Manifold:
    """The union of the boxes of ``cells`` ((n, 3) indices), each grown by ``grow`` mm on all sides."""
    o = np.asarray(origin, dtype=np.float64)
    boxes = []
    for i0, j, k, i1 in _runs(cells):
        lo = o + pitch * np.array([i0, j, k], dtype=np.float64) - grow
        size = pitch * np.array([i1 - i0, 1, 1], dtype=np.float64) + 2 * grow
        boxes.append(manifold3d.Manifold.cube(size.tolist()).translate(lo.tolist()))
    if not boxes:
        return manifold3d.Manifold()
    return manifold3d.Manifold.batch_boolean(boxes, manifold3d.OpType.Add)


def piece_region(labels: np.ndarray, piece: int, pitch: float, origin: Sequence[float],
                 clearance: float, unowned_material: np.ndarray | None = None,
                 flanks: np.ndarray | None = None) -> manifold3d.Manifold:
    """``R(P)``: the piece's cells minus, grown by ``clearance``, every cell owned by another piece, every
    cell of ``unowned_material`` (owned by none but holding model material) and every unowned cell flanking an
    edge or corner contact of two pieces (:func:`interlock.puzzle.diagonal_flank_cells`; ``flanks`` is that mask
    when the caller already has it).

    Only cells among the 26 neighbours of the piece's cells can reach it (``clearance`` is below half the
    pitch).
    """
    labels = np.asarray(labels)
    mine = labels == piece
    others = (labels > 0) | (diagonal_flank_cells(labels) if flanks is None else flanks)
    if unowned_material is not None:
        others |= unowned_material
    near = ndimage.binary_dilation(mine, structure=np.ones((3, 3, 3), dtype=bool)) & others & ~mine
    own = cells_solid(np.argwhere(mine), pitch, origin)
    if not near.any():
        return own
    return own - cells_solid(np.argwhere(near), pitch, origin, grow=clearance)


def unowned_material_cells(model: manifold3d.Manifold, labels: np.ndarray, pitch: float,
                           origin: Sequence[float]) -> np.ndarray:
    """The cells next to an owned cell (26-neighbourhood) that no piece owns but that hold model material:
    ``vol(S ∩ cell) > MATERIAL_SHARE * pitch^3`` (:data:`interlock.puzzle.MATERIAL_SHARE`). Boolean mask."""
    labels = np.asarray(labels)
    owned = labels > 0
    candidates = ndimage.binary_dilation(owned, structure=np.ones((3, 3, 3), dtype=bool)) & ~owned
    out = np.zeros(labels.shape, dtype=bool)
    origin = np.asarray(origin, dtype=np.float64)
    for cell in np.argwhere(candidates):
        box = manifold3d.Manifold.cube([pitch] * 3).translate(tuple(float(v) for v in origin + pitch * cell))
        if (model ^ box).volume() > MATERIAL_SHARE * pitch**3:
            out[tuple(cell)] = True
    return out


# --------------------------------------------------------------------------------------------------
# sweeps


def _frame(direction: str) -> np.ndarray:
    """A rotation (signed permutation, det +1) taking ``direction`` to +z."""
    d = np.array(DIRECTION_VECTORS[direction], dtype=np.float64)
    axis = int(np.flatnonzero(d)[0])
    rows = {2: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], 0: [[0, 1, 0], [0, 0, 1], [1, 0, 0]],
            1: [[0, 0, 1], [1, 0, 0], [0, 1, 0]]}[axis]
    m = np.array(rows, dtype=np.float64)
    if d[axis] < 0:
        m = np.diag([1.0, -1.0, -1.0]) @ m  # turn half a turn about the new x axis
    return m


def _affine(m: np.ndarray) -> list[list[float]]:
    return np.column_stack([m, np.zeros(3)]).tolist()


def _extruded(verts: np.ndarray, tris: np.ndarray, height: float) -> manifold3d.Manifold:
    """The solid between a surface patch facing +z (one-to-one over the xy plane) and the plane z = height."""
    used, local = np.unique(tris, return_inverse=True)
    t = local.reshape(-1, 3)
    n = len(used)
    bottom = verts[used]
    top = bottom.copy()
    top[:, 2] = height
    # boundary edges: directed edges whose reverse is not in the patch
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    codes = e[:, 0] * n + e[:, 1]
    reverse = e[:, 1] * n + e[:, 0]
    boundary = e[~np.isin(codes, reverse)]
    a, b = boundary[:, 0], boundary[:, 1]
    walls = np.concatenate([np.column_stack([a, b, b + n]), np.column_stack([a, b + n, a + n])])
    faces = np.concatenate([t[:, ::-1], t + n, walls])
    mesh = manifold3d.Mesh(vert_properties=np.concatenate([bottom, top]).astype(np.float32),
                           tri_verts=faces.astype(np.uint32))
    return manifold3d.Manifold(mesh)


def sweep_solids(solid: manifold3d.Manifold, direction: str, reach: float) -> list[manifold3d.Manifold]:
    """Closed solids whose union with ``solid`` is its sweep along ``direction`` up to ``reach``.

    ``reach`` is the coordinate along ``direction`` (signed: for ``-x`` it is ``-x``) beyond which nothing
    matters; the solids end on that plane. See the module docstring for why the union is the exact sweep.
    """
    m = _frame(direction)
    mesh = solid.to_mesh()
    verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3] @ m.T
    tris = np.asarray(mesh.tri_verts, dtype=np.int64)
    p0, p1, p2 = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    nz = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
    forward = np.flatnonzero(nz > 0)
    if len(forward) == 0:
        return []
    height = max(float(reach), float(verts[:, 2].max())) + 1.0
    ft = tris[forward]
    # edge-connected patches of forward triangles
    e = np.concatenate([ft[:, [0, 1]], ft[:, [1, 2]], ft[:, [2, 0]]])
    owner = np.tile(np.arange(len(ft)), 3)
    key = np.minimum(e[:, 0], e[:, 1]) * len(verts) + np.maximum(e[:, 0], e[:, 1])
    order = np.argsort(key, kind="stable")
    same = np.flatnonzero(key[order][1:] == key[order][:-1])
    graph = scipy.sparse.coo_matrix((np.ones(len(same)), (owner[order][same], owner[order][same + 1])),
                                    shape=(len(ft), len(ft)))
    count, patch = connected_components(graph, directed=False)
    out = []
    back = _affine(m.T)
    for p in range(count):
        members = ft[patch == p]
        area_sum = 0.5 * float(nz[forward][patch == p].sum())
        polys = [verts[tri][:, :2] for tri in members]
        union = manifold3d.CrossSection(polys).area() if len(members) > 1 else area_sum
        pieces = [members] if abs(union - area_sum) <= 1e-6 * area_sum else \
            [members[n:n + 1] for n in range(len(members))]
        for group in pieces:
            ext = _extruded(verts, group, height)
            if ext.status() != _NO_ERROR:
                ext = manifold3d.Manifold.batch_boolean(
                    [_extruded(verts, group[n:n + 1], height) for n in range(len(group))], manifold3d.OpType.Add)
            out.append(ext.transform(back))
    return out


# --------------------------------------------------------------------------------------------------
# the checks


@dataclass
class _Piece:
    id: int
    solid: manifold3d.Manifold
    area: float
    lo: np.ndarray
    hi: np.ndarray


def _bounds(solid: manifold3d.Manifold) -> tuple[np.ndarray, np.ndarray]:
    box = np.asarray(solid.bounding_box(), dtype=np.float64)
    return box[:3], box[3:]


def _overlap(lo_a, hi_a, lo_b, hi_b, margin: float = 0.0) -> bool:
    return bool(np.all(lo_a - margin < hi_b) and np.all(lo_b - margin < hi_a))


def _first(problems: list[str], total: int, what: str) -> str:
    more = f" ({len(problems)} of {total} {what})" if len(problems) > 1 else ""
    return problems[0] + more


def verify_smooth(record: PuzzleRecord, folder: Path) -> list[Check]:
    """The geometric checks of a smooth puzzle folder (see the module docstring), in
    :data:`GEOMETRY_CHECKS` order. ``folder`` holds ``puzzle.json``, ``source.stl`` and the piece files
    listed in ``files.stl``. Bad data gives failed checks (``not checked: ...`` for the checks it makes
    impossible), never an exception.
    """
    folder = Path(folder)
    puzzle = record.puzzle
    pitch, clearance = float(puzzle.pitch), float(record.clearance)
    origin = np.asarray(puzzle.origin, dtype=np.float64)
    labels = np.asarray(puzzle.labels)
    started = time.perf_counter()
    checks: dict[str, Check] = {}

    def skip(names: Sequence[str], why: str) -> list[Check]:
        for name in names:
            checks.setdefault(name, Check(name, False, f"not checked: {why}"))
        return [checks[n] for n in GEOMETRY_CHECKS]

    if not 0 < clearance < pitch / 2:
        checks["model"] = Check("model", False, f"clearance {clearance:g} mm is not between 0 and half the "
                                                f"pitch {pitch:g} mm")
        return skip(GEOMETRY_CHECKS, "the clearance is out of range")

    model, model_area, problem = load_solid(folder / SOURCE_STL)
    if model is None:
        checks["model"] = Check("model", False, f"{SOURCE_STL}: {problem}")
    else:
        checks["model"] = Check("model", True, f"{SOURCE_STL}: closed manifold, {model.num_tri()} triangles, "
                                               f"volume {model.volume():.6g} mm^3")

    pieces: dict[int, _Piece] = {}
    problems = []
    bodies = 0
    for entry in sorted(record.pieces, key=lambda p: p["id"]):
        pid = int(entry["id"])
        name = entry.get("files", {}).get("stl")
        if name is None or Path(name).is_absolute() or ".." in Path(name).parts:
            problems.append(f"piece {pid}: no usable mesh path in puzzle.json (files.stl = {name!r})")
            continue
        solid, area, problem = load_solid(folder / name)
        if solid is None:
            problems.append(f"piece {pid} ({name}): {problem}")
            continue
        parts = len(solid.decompose())
        if parts != 1:
            problems.append(f"piece {pid} ({name}): {parts} separate bodies, expected one")
            continue
        bodies += 1
        lo, hi = _bounds(solid)
        pieces[pid] = _Piece(pid, solid, area, lo, hi)
    count = len(record.pieces)
    if problems:
        checks["solids"] = Check("solids", False, _first(problems, count, "pieces fail"))
    else:
        tris = sum(p.solid.num_tri() for p in pieces.values())
        checks["solids"] = Check("solids", True, f"each of the {count} pieces is one closed manifold body "
                                                 f"({tris} triangles in all)")
    if model is None or problems:
        return skip(GEOMETRY_CHECKS, "the model or a piece mesh is unusable")

    corners = np.array([origin, origin + pitch * np.array(labels.shape)])
    extent = float(max(np.abs(corners).max(), *(np.abs(np.concatenate([p.lo, p.hi])).max()
                                                 for p in pieces.values())))
    floor = 1e-9 * pitch**3

    def tol(area: float) -> float:
        return area * extent * 2.0**-22 + floor

    # inside model, inside cells, coverage: per piece
    unowned = unowned_material_cells(model, labels, pitch, origin)
    flanks = diagonal_flank_cells(labels)
    outside, uncelled, unfilled = [], [], []
    worst_out = worst_cell = worst_fill = 0.0
    lost = 0.0
    region_total = 0.0
    for pid, piece in pieces.items():
        t = tol(piece.area)
        region = piece_region(labels, pid, pitch, origin, clearance, unowned, flanks)
        expected = model ^ region
        # P - (S ∩ R) holds both P - S and P - R: compute those only when it is not empty
        v_out = v_cell = 0.0
        if (piece.solid - expected).volume() > t:
            v_out = (piece.solid - model).volume()
            v_cell = (piece.solid - region).volume()
        worst_out, worst_cell = max(worst_out, v_out), max(worst_cell, v_cell)
        if v_out > t:
            outside.append(f"piece {pid}: {v_out:.4g} mm^3 lies outside the model (allowed {t:.2g})")
        if v_cell > t:
            uncelled.append(f"piece {pid}: {v_cell:.4g} mm^3 lies outside its {int((labels == pid).sum())} "
                            f"cells eroded by the clearance against the other pieces (allowed {t:.2g})")
        region_total += expected.volume()
        parts = expected.decompose()
        if len(parts) == 1 and not (v_out > t or v_cell > t):
            missing = expected.volume() - piece.solid.volume()  # P lies in S ∩ R, so this is vol(S ∩ R - P)
        else:
            missing = 0.0
            for part in parts:
                v_part = part.volume()
                met = (part ^ piece.solid).volume()
                if met <= t:
                    lost += v_part
                else:
                    missing += v_part - met
        worst_fill = max(worst_fill, missing)
        if missing > t:
            unfilled.append(f"piece {pid}: {missing:.4g} mm^3 of the model inside its region is not in "
                            f"the piece (allowed {t:.2g})")
    checks["inside model"] = (Check("inside model", False, _first(outside, count, "pieces stick out"))
                              if outside else
                              Check("inside model", True, f"every piece lies inside the model (largest "
                                                          f"excess {worst_out:.2g} mm^3)"))
    checks["inside cells"] = (Check("inside cells", False, _first(uncelled, count, "pieces stick out"))
                              if uncelled else
                              Check("inside cells", True, f"every piece lies inside its cells eroded by "
                                                          f"{clearance:g} mm against the other pieces "
                                                          f"(largest excess {worst_cell:.2g} mm^3)"))
    owned = cells_solid(np.argwhere(labels > 0), pitch, origin)
    v_uncovered = (model - owned).volume()
    reported = record.raw.get("lost_volume")
    declared = float(reported) if isinstance(reported, (int, float)) and not isinstance(reported, bool) else 0.0
    said = f"puzzle.json reports {declared:.6g} mm^3 lost" if reported is not None else "puzzle.json reports no loss"
    if v_uncovered > tol(model_area) + declared:
        checks["cover"] = Check("cover", False, f"{v_uncovered:.4g} mm^3 of the model lies in no owned cell, "
                                                f"but {said}")
    else:
        checks["cover"] = Check("cover", True, f"the {int((labels > 0).sum())} owned cells cover the model but "
                                               f"{v_uncovered:.4g} mm^3 (in dropped cells; {said})")
    v_model = model.volume()
    v_pieces = sum(p.solid.volume() for p in pieces.values())
    gaps = v_model - v_uncovered - region_total
    balance = (f"model {v_model:.6g} = pieces {v_pieces:.6g} + gaps {gaps:.6g} + fragments {lost:.4g} "
               f"+ uncovered {v_uncovered:.4g} + rest {v_model - v_pieces - gaps - lost - v_uncovered:.2g} mm^3")
    slack = tol(model_area) + sum(tol(p.area) for p in pieces.values())
    if unfilled:
        checks["coverage"] = Check("coverage", False, _first(unfilled, count, "pieces incomplete"))
    elif abs(declared - lost - v_uncovered) > slack:
        checks["coverage"] = Check("coverage", False, f"{said} but the dropped fragments and cells hold "
                                                      f"{lost + v_uncovered:.6g} mm^3 (allowed difference "
                                                      f"{slack:.2g}); {balance}")
    else:
        checks["coverage"] = Check("coverage", True, f"each piece fills the model inside its region (largest "
                                                     f"shortfall {worst_fill:.2g} mm^3), the lost volume is "
                                                     f"what puzzle.json reports; {balance}")

    # gaps between neighbouring pieces
    ids = sorted(pieces)
    gap_tol = extent * 2.0**-21
    need = 2 * clearance - gap_tol
    close, tested, smallest = [], 0, math.inf
    near = _cell_neighbours(labels)
    for n, a in enumerate(ids):
        for b in ids[n + 1:]:
            pa, pb = pieces[a], pieces[b]
            if (a, b) not in near and not _overlap(pa.lo, pa.hi, pb.lo, pb.hi, 2 * clearance + gap_tol):
                continue
            tested += 1
            gap = pa.solid.min_gap(pb.solid, 4 * clearance)
            smallest = min(smallest, gap)
            if gap < need:
                why = (" (sqrt(2) x clearance: eroded in the max-norm only where they meet diagonally, e.g. not "
                       "against an unowned cell beside them)" if abs(gap - math.sqrt(2) * clearance) <= gap_tol
                       else "")
                close.append(f"pieces {a} and {b} are {gap:.6g} mm apart, less than 2 x clearance = "
                             f"{2 * clearance:g} mm{why}")
    checks["gaps"] = (Check("gaps", False, _first(close, tested, "neighbouring pairs too close")) if close else
                      Check("gaps", True, f"all {tested} neighbouring pairs are at least {2 * clearance:g} mm "
                                          f"apart (smallest {smallest:.6g} mm, allowed {gap_tol:.1g} less)"))

    # slides and geometric interlocking need a usable step list
    steps = list(puzzle.disassembly)
    seen: set[int] = set()
    structural = None
    if len(steps) != len(ids) - 1:
        structural = f"{len(steps)} steps for {len(ids)} pieces, expected {len(ids) - 1}"
    for s, step in enumerate(steps, start=1):
        if int(step.piece) in seen:
            structural = f"step {s}: piece {step.piece} is removed again"
        seen.add(int(step.piece))
    if structural is not None:
        return skip(("slides", "interlocking (geometry)"), structural)

    block_tol = _BLOCK_VOLUME * pitch**3
    checks["slides"] = _slides_check(pieces, steps, block_tol)
    delta = min(max(_BLOCK_FRACTION * pitch, 4 * clearance), pitch / 2)
    pairs = _blocking_pairs(pieces, labels, delta, block_tol)
    check = stages_interlocking_check(pairs, np.asarray(ids, dtype=np.int64), steps, "interlocking (geometry)")
    edges = sum(len(p) for p in pairs)
    checks["interlocking (geometry)"] = Check(check.name, check.ok, f"{check.detail} (printed geometry: "
                                              f"{edges} blocking contacts at a {delta:g} mm nudge; "
                                              f"{time.perf_counter() - started:.1f} s for the geometric checks)")
    return [checks[n] for n in GEOMETRY_CHECKS]


def _slides_check(pieces: dict[int, _Piece], steps: Sequence[DisassemblyStep], block_tol: float) -> Check:
    present = set(pieces)
    hits = []
    for s, step in enumerate(steps, start=1):
        pid = int(step.piece)
        present.discard(pid)
        moving = pieces[pid]
        d = np.array(DIRECTION_VECTORS[step.direction], dtype=np.float64)
        axis = int(np.flatnonzero(d)[0])
        sign = float(d[axis])
        # the sweep's box: the piece's box stretched to infinity along d
        lo, hi = moving.lo.copy(), moving.hi.copy()
        if sign > 0:
            hi[axis] = math.inf
        else:
            lo[axis] = -math.inf
        ahead = [q for q in sorted(present) if _overlap(lo, hi, pieces[q].lo, pieces[q].hi)]
        if not ahead:
            continue
        reach = max(sign * (pieces[q].hi[axis] if sign > 0 else pieces[q].lo[axis]) for q in ahead)
        sweep = manifold3d.Manifold.batch_boolean([moving.solid, *sweep_solids(moving.solid, step.direction, reach)],
                                                  manifold3d.OpType.Add)
        hit = None
        if (sweep ^ _together([pieces[q].solid for q in ahead])).volume() > block_tol:
            hit = max(((q, (sweep ^ pieces[q].solid).volume()) for q in ahead), key=lambda h: h[1])
        if hit:
            hits.append(f"stage {s}: piece {pid} sliding {step.direction} hits piece {hit[0]} "
                        f"({hit[1]:.4g} mm^3 of its volume lies in the swept path)")
    if hits:
        return Check("slides", False, _first(hits, len(steps), "steps collide"))
    return Check("slides", True, f"each of the {len(steps)} steps sweeps its printed piece to infinity without "
                                 f"meeting the pieces still in place")


def _cell_neighbours(labels: np.ndarray) -> set[tuple[int, int]]:
    """Pairs ``(a, b)``, ``a < b``, of pieces with cells among each other's 26 neighbours."""
    labels = np.asarray(labels, dtype=np.int64)
    base = int(labels.max(initial=0)) + 1
    padded = np.pad(labels, 1)
    n = labels.shape
    codes = []
    for off in np.ndindex(3, 3, 3):
        other = padded[off[0]:off[0] + n[0], off[1]:off[1] + n[1], off[2]:off[2] + n[2]]
        touch = (labels > 0) & (other > 0) & (labels < other)
        codes.append(labels[touch] * base + other[touch])
    return {(int(c // base), int(c % base)) for c in np.unique(np.concatenate(codes))}


def _face_contacts(labels: np.ndarray, axis: int) -> set[tuple[int, int]]:
    """Pairs ``(a, b)``: a cell of piece ``a`` has its +axis neighbour in piece ``b``."""
    labels = np.asarray(labels, dtype=np.int64)
    a = np.moveaxis(labels, axis, 0)[:-1]
    b = np.moveaxis(labels, axis, 0)[1:]
    touch = (a > 0) & (b > 0) & (a != b)
    return set(zip(a[touch].tolist(), b[touch].tolist()))


def _together(solids: Sequence[manifold3d.Manifold]) -> manifold3d.Manifold:
    """Disjoint solids as one (their meshes side by side, no boolean): a fast obstacle for one intersection.

    Overlapping inputs make it meaningless; the pieces in place are disjoint whenever the gaps check passes.
    """
    verts, tris, offset = [], [], 0
    for solid in solids:
        mesh = solid.to_mesh()
        v = np.asarray(mesh.vert_properties, dtype=np.float32)[:, :3]
        verts.append(v)
        tris.append(np.asarray(mesh.tri_verts, dtype=np.int64) + offset)
        offset += len(v)
    return manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.concatenate(verts),
                                               tri_verts=np.concatenate(tris).astype(np.uint32)))


def _blocking_pairs(pieces: dict[int, _Piece], labels: np.ndarray, delta: float,
                    block_tol: float) -> list[np.ndarray]:
    """Per axis, rows (a, b): piece a moved by ``delta`` along +axis meets piece b with positive volume.

    Tested for the pairs whose cells touch across a face normal to the axis, or whose bounding boxes meet
    after the shift: with every piece inside its cells (the ``inside cells`` check) and ``delta`` below the
    pitch, no other pair can meet.
    """
    ids = sorted(pieces)
    out: list[list[tuple[int, int]]] = [[], [], []]
    for axis in range(3):
        shift = np.zeros(3)
        shift[axis] = delta
        contacts = _face_contacts(labels, axis)
        for a in ids:
            pa = pieces[a]
            moved = None
            for b in ids:
                pb = pieces[b]
                if a == b or (a, b) not in contacts or not _overlap(pa.lo + shift, pa.hi + shift, pb.lo, pb.hi):
                    continue
                moved = pa.solid.translate(shift.tolist()) if moved is None else moved
                if (moved ^ pb.solid).volume() > block_tol:
                    out[axis].append((a, b))
    return [np.array(rows, dtype=np.int64).reshape(-1, 2) for rows in out]
