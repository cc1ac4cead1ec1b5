"""Smooth mode, stage 2: which grid cells the model reaches (cover), which lie wholly inside it (core).

Definitions (the smooth-surface contract). Cell (i, j, k) is the closed box B = origin + pitch * [i, i+1] x
[j, j+1] x [k, k+1]; S is the closed, manifold model.

* cover: B meets the interior of S with positive volume;
* core: B lies entirely inside S (B ∩ S == B);
* shell: cover but not core.

How they are found exactly
--------------------------
Let the surface be the triangles of S. A cell whose *open* box meets no triangle is connected and misses the
surface, so it is wholly inside S or wholly outside, and the winding number at its centre says which. A cell
whose open box meets a triangle holds points of S's interior (the interior lies on one side of every surface
point, arbitrarily close to it) so it is in the cover and it is not core (it also holds points outside S).
Hence

    cover = touched_open | inside(centre)        core = inside(centre) & ~touched_closed

with ``touched_*`` decided by the separating-axis test of triangle against box (13 axes: the 3 box normals,
the triangle normal, the 9 edge cross products). Floating point is handled conservatively: the box is grown by
``EPS`` cells for ``touched_closed`` (so a surface that grazes a box is never missed and the box is never
called core) and shrunk by ``EPS`` for ``touched_open`` (a cell the surface only grazes along its boundary,
lying outside, is not called cover: it would own no material). A cell with its centre inside that the surface
only grazes is then called shell although it is wholly inside: that only loses blocking material, never
soundness. The centre winding number comes from :func:`interlock.core.voxelize.winding_grid`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from .voxelize import winding_grid

__all__ = ["Cover", "EPS", "classify_cells", "touched_cells"]

#: Tolerance of the box-triangle test, in cells.
EPS = 1e-7
#: Candidate (triangle, cell) pairs tested at once; bounds memory.
_CHUNK = 1 << 20


@dataclass(frozen=True)
class Cover:
    """Cell classes on one grid: boolean arrays of ``shape``, ``core`` and ``shell`` partition ``cover``."""

    cover: np.ndarray
    core: np.ndarray
    pitch: float
    origin: np.ndarray

    @property
    def shell(self) -> np.ndarray:
        return self.cover & ~self.core

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(s) for s in self.cover.shape)  # type: ignore[return-value]


def _separated(v: np.ndarray, halves: tuple[float, ...]) -> list[np.ndarray]:
    """Per row of ``v`` (n, 3, 3: a triangle relative to a box centre) and per half size h in ``halves``,
    whether an axis separates the triangle from the cube [-h, h]^3 (one pass over the 13 axes for all h)."""
    seps = [np.zeros(len(v), dtype=bool) for _ in halves]

    def test(p: np.ndarray, norm1: np.ndarray | float) -> None:
        # element-wise over the 3 corners: much faster than a reduction along a length-3 axis
        lo = np.minimum(np.minimum(p[:, 0], p[:, 1]), p[:, 2])
        hi = np.maximum(np.maximum(p[:, 0], p[:, 1]), p[:, 2])
        for sep, half in zip(seps, halves):
            r = half * norm1
            sep |= (lo > r) | (hi < -r)

    for a in range(3):  # box normals
        test(v[:, :, a], 1.0)
    e = np.stack([v[:, 1] - v[:, 0], v[:, 2] - v[:, 1], v[:, 0] - v[:, 2]], axis=1)  # (n, 3 edges, 3)
    axes = [np.cross(e[:, 0], e[:, 1])]  # triangle normal
    for i in range(3):
        # edge x unit axis j, written out: (0, -e_z, e_y), (e_z, 0, -e_x), (-e_y, e_x, 0)
        ex, ey, ez = e[:, i, 0], e[:, i, 1], e[:, i, 2]
        zero = np.zeros_like(ex)
        axes += [np.stack([zero, ez, -ey], axis=1), np.stack([-ez, zero, ex], axis=1),
                 np.stack([ey, -ex, zero], axis=1)]
    for ax in axes:
        test(np.einsum("nkc,nc->nk", v, ax), np.abs(ax).sum(axis=1))
    return seps


def touched_cells(mesh: trimesh.Trimesh, pitch: float, origin: np.ndarray, shape: tuple[int, int, int],
                  grow: float | tuple[float, ...]) -> np.ndarray | tuple[np.ndarray, ...]:
    """Boolean array of ``shape``: cells whose box grown by ``grow`` cells (negative shrinks) meets a triangle.

    ``grow`` may be a tuple of amounts: then one array per amount is returned, from one pass."""
    grows = tuple(grow) if isinstance(grow, tuple) else (float(grow),)
    widest = max(grows)
    tri = (np.asarray(mesh.triangles, dtype=np.float64) - np.asarray(origin, dtype=np.float64)) / pitch
    dims = np.array(shape, dtype=np.int64)
    tmin = np.minimum(np.minimum(tri[:, 0], tri[:, 1]), tri[:, 2])
    tmax = np.maximum(np.maximum(tri[:, 0], tri[:, 1]), tri[:, 2])
    lo = np.clip(np.floor(tmin - widest), 0, dims - 1).astype(np.int64)
    hi = np.clip(np.floor(tmax + widest), 0, dims - 1).astype(np.int64)
    inside_grid = (tmax >= -widest).all(axis=1) & (tmin <= dims + widest).all(axis=1)
    outs = [np.zeros(int(dims.prod()), dtype=bool) for _ in grows]
    # A triangle whose bounding box lies inside the smallest box of one cell meets every box of that cell:
    # no separating-axis test needed (most triangles of a fine mesh).
    base = np.floor(tmin)
    margin = max(0.0, -min(grows))
    single = (inside_grid & ((tmin - base) >= margin).all(axis=1)
              & (tmax <= base + 1 - margin).all(axis=1)
              & (base >= 0).all(axis=1) & (base < dims).all(axis=1))
    flat_single = np.ravel_multi_index(base[single].astype(np.int64).T, dims)
    for out in outs:
        out[flat_single] = True
    keep = np.flatnonzero(inside_grid & ~single)
    n = (hi - lo + 1)[keep]
    counts = n.prod(axis=1)
    halves = tuple(0.5 + g for g in grows)
    ends = np.cumsum(counts)
    start = 0
    while start < len(keep):
        stop = max(int(np.searchsorted(ends, ends[start] - counts[start] + _CHUNK, side="right")), start + 1)
        rows = np.arange(start, stop)
        reps = counts[rows]
        t = np.repeat(rows, reps)
        local = np.arange(len(t)) - np.repeat(np.cumsum(reps) - reps, reps)
        nn = n[t]
        cell = lo[keep[t]] + np.stack([local // (nn[:, 1] * nn[:, 2]), (local // nn[:, 2]) % nn[:, 1],
                                       local % nn[:, 2]], axis=1)
        v = tri[keep[t]] - (cell + 0.5)[:, None, :]
        flat = np.ravel_multi_index(cell.T, dims)
        for out, sep in zip(outs, _separated(v, halves)):
            out[flat[~sep]] = True
        start = stop
    arrays = tuple(out.reshape(shape) for out in outs)
    return arrays if isinstance(grow, tuple) else arrays[0]


def classify_cells(mesh: trimesh.Trimesh, pitch: float, origin: np.ndarray,
                   shape: tuple[int, int, int]) -> Cover:
    """Cover and core cells of ``mesh`` on the grid (pitch, origin, shape); see the module docstring.

    Parameters: ``mesh`` closed and manifold, in the grid's coordinates (mm); ``pitch`` cell size in mm;
    ``origin`` the corner of cell (0, 0, 0); ``shape`` cells per axis (the grid must hold the mesh).
    Returns a :class:`Cover`.
    """
    origin = np.asarray(origin, dtype=np.float64)
    inside = winding_grid(mesh, pitch, origin, shape) >= 1
    touched_closed, touched_open = touched_cells(mesh, pitch, origin, shape, (EPS, -EPS))
    touched_open &= touched_closed
    return Cover(cover=touched_open | inside, core=inside & ~touched_closed, pitch=float(pitch), origin=origin)


def model_manifold(mesh: trimesh.Trimesh):
    """The mesh as a manifold3d Manifold (float32 vertices, as manifold3d stores them).

    Raises UnreachableError when manifold3d does not accept it as a closed manifold."""
    import manifold3d

    from ..errors import UnreachableError, param

    solid = manifold3d.Manifold(manifold3d.Mesh(np.ascontiguousarray(mesh.vertices, dtype=np.float32),
                                                np.ascontiguousarray(mesh.faces, dtype=np.uint32)))
    if solid.status() != manifold3d.Error.NoError or solid.is_empty():
        raise UnreachableError(f"{param('surface', 'smooth')} needs a closed manifold model; manifold3d refused "
                               f"it ({solid.status()}); use {param('surface', 'voxel')}")
    return solid


def inside_volumes(solid, pitch: float, origin: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Volume (mm^3) of the Manifold ``solid`` inside each of the (n, 3) cells, by one intersection per cell."""
    import manifold3d

    origin = np.asarray(origin, dtype=np.float64)
    out = np.zeros(len(cells))
    for n, cell in enumerate(np.asarray(cells, dtype=np.int64).reshape(-1, 3)):
        box = manifold3d.Manifold.cube([pitch] * 3).translate(tuple(float(v) for v in origin + pitch * cell))
        out[n] = (solid ^ box).volume()
    return out
