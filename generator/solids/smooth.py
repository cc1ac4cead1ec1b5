"""Smooth mode, printed pieces: each piece is its cells cut by the model, eroded by the clearance where it meets
another piece (the smooth-surface contract), one connected solid with no wall thinner than ``min_wall`` at its
cuts.

Printed piece P' = (S ∩ union of P's cell boxes) minus the union, over the cells that touch P
(26-neighbourhood) and are owned by another piece, or are owned by none but hold model material (dropped cells,
:data:`interlock.puzzle.MATERIAL_SHARE`) or flank an edge or corner contact of two pieces
(:func:`interlock.puzzle.diagonal_flank_cells`), of their boxes grown by ``clearance`` on all sides. Faces shared with
another piece are then eroded by exactly ``clearance`` (gap 2·clearance); the model's own surface is kept as it
is. Eroding against dropped cells too keeps 2·clearance where two pieces meet along an edge or a corner beside
a dropped cell or a cell outside the model (against the other piece alone, each side would be eroded in the
max-norm only, leaving sqrt(2)·clearance there). The boxes
are merged into runs along z (a run of cells of one owner is one box; grown, a run of cells is the grown box of
the run). S ∩ (P's cells) is computed once per piece; a rebuild after dropped cells subtracts their boxes from
it and the grown boxes of the neighbours again ((S ∩ A) − B == S ∩ (A − B)), so S itself, the big mesh, is
intersected once per piece.

Connected bodies. P' is split with ``decompose()``; the body holding the centre of the piece's first core cell
is kept (the core cells of a piece are 6-connected and print whole, so they lie in one body), any other body
is dropped and its volume reported as lost.

Minimum wall at the cuts (``min_wall``). A core cell is wholly inside S, so behind any cut face of it there is
at least pitch - 2·clearance of material (checked against ``min_wall`` up front by the caller). A shell cell c
of P with a cut face (its face neighbour owned by another piece) is checked on a square lattice of sample
points of that eroded face (spacing at most min_wall / 2, inset by clearance from the face's edges): at each
sample point inside P', the points at depths min_wall/4, 2·min_wall/4, ..., min_wall along the inward normal
must be inside P' too. The cut is a *thin wall* when no sample point passes, that is when the whole part of c
at that cut is a sliver thinner than min_wall along the cut's normal (the model's surface runs closer than
min_wall behind the cut). The narrow edge of a wedge, where the surface meets a cut at an angle, is backed by
thicker material at other sample points and is not a wall. A shell cell with a thin wall is dropped (owned by
no piece; its model volume is reported as lost), which keeps the soundness rule (dropping shell cells only
removes sweeping material, and the core labels are untouched); the pieces around it are rebuilt and checked
again. A piece left with a thin wall after MIN_WALL_PASSES rounds ends with UnreachableError naming the piece
and the cell.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import manifold3d
import numpy as np
import trimesh
from scipy import ndimage

from ..errors import UnreachableError, param
from ..puzzle import MATERIAL_SHARE, diagonal_flank_cells, piece_stem

__all__ = ["MIN_WALL_PASSES", "SmoothPieces", "build_smooth_pieces", "clip_cells", "piece_body", "thin_cut_cells",
           "to_trimesh"]

#: Rounds of dropping thin-walled shell cells before giving up.
MIN_WALL_PASSES = 4
#: Depth samples along the inward normal of a cut face (the last at min_wall).
_DEPTHS = 4
_BLOCK = np.ones((3, 3, 3), dtype=bool)


@dataclass
class SmoothPieces:
    """The printed pieces: ``labels`` the cells each piece owns in the end (cells dropped for thin walls are 0),
    ``meshes`` watertight trimesh meshes and ``volumes`` their volumes (mm^3) per piece, ``fragment_volume``
    the volume of dropped fragments, ``wall_dropped`` the (n, 3) cells dropped for thin walls and
    ``wall_volume`` their model volume; ``obstacles`` the cells owned by no piece that the pieces are eroded
    against (holding model material, or flanking an edge or corner contact), for the CAD exporters."""

    labels: np.ndarray
    meshes: dict[int, trimesh.Trimesh]
    volumes: dict[int, float]
    fragment_volume: float
    wall_dropped: np.ndarray
    wall_volume: float
    manifolds: dict[int, manifold3d.Manifold] = field(default_factory=dict, repr=False)
    obstacles: np.ndarray | None = field(default=None, repr=False)


def _runs(mask: np.ndarray) -> np.ndarray:
    """(n, 4) rows (i, j, k0, k1): maximal runs mask[i, j, k0:k1] of True along z."""
    padded = np.zeros(mask.shape[:2] + (mask.shape[2] + 2,), dtype=np.int8)
    padded[:, :, 1:-1] = mask
    step = np.diff(padded, axis=2)
    starts = np.argwhere(step == 1)
    ends = np.argwhere(step == -1)
    return np.column_stack([starts[:, 0], starts[:, 1], starts[:, 2], ends[:, 2]])


def _boxes(runs: np.ndarray, pitch: float, origin: np.ndarray, grow: float) -> list[manifold3d.Manifold]:
    out = []
    for i, j, k0, k1 in runs:
        lo = origin + pitch * np.array([i, j, k0], dtype=float) - grow
        size = np.array([pitch, pitch, pitch * (k1 - k0)]) + 2 * grow
        out.append(manifold3d.Manifold.cube(tuple(float(s) for s in size)).translate(tuple(float(v) for v in lo)))
    return out


def clip_cells(solid: manifold3d.Manifold, cells: np.ndarray, pitch: float, origin: np.ndarray) -> manifold3d.Manifold:
    """S ∩ the union of the boxes of the boolean mask ``cells``."""
    boxes = _boxes(_runs(cells), pitch, np.asarray(origin, dtype=float), 0.0)
    if not boxes:
        return manifold3d.Manifold()
    return solid ^ manifold3d.Manifold.batch_boolean(boxes, manifold3d.OpType.Add)


def piece_body(solid: manifold3d.Manifold, labels: np.ndarray, piece: int, pitch: float, origin: np.ndarray,
               clearance: float, anchor: np.ndarray | None = None,
               clipped: manifold3d.Manifold | None = None,
               unowned_material: np.ndarray | None = None,
               flanks: np.ndarray | None = None) -> tuple[manifold3d.Manifold, float]:
    """P' of ``piece`` (module docstring) as one connected Manifold, and the volume of the fragments dropped.

    ``anchor`` is a point (mm) whose body is kept; None keeps the largest body. ``clipped`` is S ∩ the piece's
    cells when already known (:func:`clip_cells`). ``unowned_material`` marks the cells owned by no piece that
    hold model material (the piece is eroded against them too, as against the unowned flanks of its edge and
    corner contacts, :func:`interlock.puzzle.diagonal_flank_cells`; ``flanks`` is that mask when the caller
    already has it, for all the pieces of one labelling). Returns an empty Manifold when the piece owns
    no material.
    """
    origin = np.asarray(origin, dtype=float)
    own = labels == piece
    if clipped is None:
        clipped = clip_cells(solid, own, pitch, origin)
    near = ndimage.binary_dilation(own, structure=_BLOCK)
    obstacles = (labels > 0) | (diagonal_flank_cells(labels) if flanks is None else flanks)
    if unowned_material is not None:
        obstacles |= unowned_material
    others = near & ~own & obstacles
    cut = _boxes(_runs(others), pitch, origin, clearance)
    body = manifold3d.Manifold.batch_boolean([clipped, *cut], manifold3d.OpType.Subtract) if cut else clipped
    parts = body.decompose()
    if len(parts) <= 1:
        return body, 0.0
    volumes = [p.volume() for p in parts]
    keep = int(np.argmax(volumes))
    if anchor is not None:
        for n, part in enumerate(parts):
            if part.winding_number(np.asarray(anchor, dtype=float).reshape(1, 3))[0] != 0:
                keep = n
                break
    return parts[keep], float(sum(volumes) - volumes[keep])


def to_trimesh(body: manifold3d.Manifold) -> trimesh.Trimesh:
    """A trimesh of a Manifold (vertices as manifold3d stores them, shared along edges)."""
    mesh = body.to_mesh()
    vertices = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    return trimesh.Trimesh(vertices=vertices, faces=np.asarray(mesh.tri_verts, dtype=np.int64), process=False)


_OFFSETS = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))


def _face_points(faces: list[tuple[tuple[int, int, int], int]], ticks: np.ndarray, depths: np.ndarray,
                 pitch: float, origin: np.ndarray, clearance: float) -> np.ndarray:
    """Sample points (faces, depths, lattice, 3) on the eroded cut faces and behind them along the normal."""
    uu, vv = np.meshgrid(ticks, ticks, indexing="ij")
    uu, vv = uu.ravel(), vv.ravel()
    out = np.empty((len(faces), len(depths), len(uu), 3))
    for n, (cell, f) in enumerate(faces):
        axis, sign = f // 2, (1 if f % 2 == 0 else -1)
        u_ax, v_ax = (axis + 1) % 3, (axis + 2) % 3
        face_at = pitch - clearance if sign > 0 else clearance  # the eroded cut face, in cell coordinates
        corner = origin + pitch * np.asarray(cell, dtype=float)
        for m, d in enumerate(depths):
            p = np.zeros((len(uu), 3))
            p[:, u_ax] = uu
            p[:, v_ax] = vv
            p[:, axis] = face_at - sign * d
            out[n, m] = corner + p
    return out


def thin_cut_cells(body: manifold3d.Manifold, labels: np.ndarray, core: np.ndarray, piece: int, pitch: float,
                   origin: np.ndarray, clearance: float, min_wall: float) -> list[tuple[tuple[int, int, int], int]]:
    """Shell cells of ``piece`` with a thin wall at a cut (module docstring): a list of (cell, face index).

    The lattice is tried coarse (3 x 3) first; only faces where no coarse point passes get the full lattice.
    """
    origin = np.asarray(origin, dtype=float)
    shape = labels.shape
    faces = []
    for cell in map(tuple, np.argwhere((labels == piece) & ~core)):
        for f, off in enumerate(_OFFSETS):
            n = tuple(cell[a] + off[a] for a in range(3))
            if all(0 <= n[a] < shape[a] for a in range(3)) and labels[n] > 0 and labels[n] != piece:
                faces.append((cell, f))
    if not faces:
        return []
    depths = min_wall * np.arange(0, _DEPTHS + 1) / _DEPTHS
    depths[0] = 1e-4 * pitch
    lattice = max(3, int(np.ceil((pitch - 2 * clearance) / (min_wall / 2))) + 1)
    lo, hi = clearance + 1e-3 * pitch, pitch - clearance - 1e-3 * pitch
    for ticks in (np.linspace(lo, hi, 3), np.linspace(lo, hi, lattice)):
        points = _face_points(faces, ticks, depths, pitch, origin, clearance)
        inside = np.asarray(body.winding_number(points.reshape(-1, 3)), dtype=np.int64) != 0
        inside = inside.reshape(points.shape[:3])
        thin = ~inside.all(axis=1).any(axis=1)  # no sample point with material down to min_wall
        faces = [faces[n] for n in np.flatnonzero(thin)]
        if not faces:
            return []
    # a face with no material at all behind its lattice is no wall (nothing of the piece is there)
    points = _face_points(faces, np.linspace(lo, hi, lattice), depths[:1], pitch, origin, clearance)
    touching = (np.asarray(body.winding_number(points.reshape(-1, 3)), dtype=np.int64) != 0).reshape(len(faces), -1)
    return [faces[n] for n in np.flatnonzero(touching.any(axis=1))]


def _cut_off(labels: np.ndarray, core: np.ndarray, pieces: set[int]) -> np.ndarray:
    """Cells of ``pieces`` no longer 6-connected to the piece's core cells (after cells were dropped)."""
    out = np.zeros(labels.shape, dtype=bool)
    for p in sorted(pieces):
        parts, n = ndimage.label(labels == p, structure=ndimage.generate_binary_structure(3, 1))
        if n > 1:
            keep = np.unique(parts[(labels == p) & core])
            out |= (parts > 0) & ~np.isin(parts, keep)
    return out


def build_smooth_pieces(solid: manifold3d.Manifold, labels: np.ndarray, core: np.ndarray, pitch: float,
                        origin: np.ndarray, clearance: float, min_wall: float,
                        cell_volume=None, progress=None, cover: np.ndarray | None = None) -> SmoothPieces:
    """Every printed piece of a smooth puzzle, with thin-walled shell cells dropped (module docstring).

    Parameters: ``solid`` the model S as a Manifold; ``labels`` the owned cover cells 1..K; ``core`` the cells
    wholly inside S; ``cell_volume(cells)`` the model volume in each (n, 3) cell (for the lost volume);
    ``progress()`` is called once per piece built; ``cover`` (the cover cells) with ``cell_volume`` tells which
    unowned cells hold model material (the pieces are eroded against them). Raises UnreachableError (exit 3) naming the piece and cell
    when a piece cannot keep ``min_wall`` or owns no material.
    """
    labels = np.array(labels, dtype=np.int32, copy=True)
    origin = np.asarray(origin, dtype=float)
    count = int(labels.max())
    anchors = {}
    for p in range(1, count + 1):
        own_core = np.argwhere((labels == p) & core)
        anchors[p] = None if not len(own_core) else origin + pitch * (own_core[0] + 0.5)
    bodies: dict[int, manifold3d.Manifold] = {}
    fragments: dict[int, float] = {}
    todo = set(range(1, count + 1))
    dropped: list[tuple[int, int, int]] = []
    clipped = {p: clip_cells(solid, labels == p, pitch, origin) for p in range(1, count + 1)}
    unowned = np.zeros(labels.shape, dtype=bool)

    def note_unowned(cells: np.ndarray) -> None:
        """Mark the cells of ``cells`` (n, 3) that hold model material."""
        if cell_volume is None or not len(cells):
            return
        held = cell_volume(cells) > MATERIAL_SHARE * pitch**3
        unowned[tuple(cells[held].T)] = True

    if cover is not None:
        note_unowned(np.argwhere(cover & (labels == 0)))
    for round_ in range(MIN_WALL_PASSES + 1):
        flanks = diagonal_flank_cells(labels)  # once per labelling, not once per piece
        for p in sorted(todo):
            bodies[p], fragments[p] = piece_body(solid, labels, p, pitch, origin, clearance, anchors[p], clipped[p],
                                                 unowned, flanks)
            if progress is not None:
                progress()
            if bodies[p].is_empty() or bodies[p].volume() <= 0:
                raise UnreachableError(f"{piece_stem(p, count)} keeps no material inside the model at this pitch; "
                                       f"use another {param('seed')}, more {param('voxels')} or {param('surface', 'voxel')}", best_pieces=0)
        thin = {p: thin_cut_cells(bodies[p], labels, core, p, pitch, origin, clearance, min_wall) for p in sorted(todo)}
        bad = sorted({cell for p in thin for cell, _ in thin[p]})
        if not bad:
            break
        if round_ == MIN_WALL_PASSES:
            p = next(p for p in sorted(thin) if thin[p])
            cell, f = thin[p][0]
            where = origin + pitch * (np.asarray(cell) + 0.5)
            raise UnreachableError(
                f"{piece_stem(p, count)} cannot keep {param('min_wall', format(min_wall, 'g'))} mm: the model's surface runs closer "
                f"than that behind its cut at cell {list(cell)} (near {', '.join(f'{v:.1f}' for v in where)} mm, "
                f"face {'+-'[f % 2]}{'xyz'[f // 2]}); use a smaller {param('min_wall')}, another {param('voxels')} or "
                f"{param('surface', 'voxel')}",
                best_pieces=0)
        mask = np.zeros(labels.shape, dtype=bool)
        for cell in bad:
            mask[cell] = True
        mask |= _cut_off(np.where(mask, 0, labels), core, {int(labels[c]) for c in bad})
        bad = [tuple(int(v) for v in c) for c in np.argwhere(mask)]
        dropped.extend(bad)
        touched = ndimage.binary_dilation(mask, structure=_BLOCK)
        todo = {int(p) for p in np.unique(labels[touched]) if p > 0}
        for p in sorted({int(v) for v in np.unique(labels[mask])}):  # S ∩ cells minus the dropped cells' boxes
            gone = _boxes(_runs(mask & (labels == p)), pitch, origin, 0.0)
            clipped[p] = manifold3d.Manifold.batch_boolean([clipped[p], *gone], manifold3d.OpType.Subtract)
        labels[mask] = 0
        note_unowned(np.argwhere(mask))
    dropped_arr = np.array(sorted(dropped), dtype=np.int64).reshape(-1, 3)
    wall_volume = float(cell_volume(dropped_arr).sum()) if cell_volume is not None and len(dropped_arr) else 0.0
    meshes = {p: to_trimesh(bodies[p]) for p in range(1, count + 1)}
    volumes = {p: float(bodies[p].volume()) for p in range(1, count + 1)}
    return SmoothPieces(labels=labels, meshes=meshes, volumes=volumes, fragment_volume=float(sum(fragments.values())),
                        wall_dropped=dropped_arr, wall_volume=wall_volume, manifolds=bodies,
                        obstacles=unowned | diagonal_flank_cells(labels))
