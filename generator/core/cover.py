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


def _separated(v: np.ndarray, half: float) -> np.ndarray:
    """Per row of ``v`` (n, 3, 3: a triangle relative to a box centre), whether an axis separates it from the
    cube [-half, half]^3."""
    sep = np.zeros(len(v), dtype=bool)
    # box normals
    for a in range(3):
        sep |= (v[:, :, a].min(axis=1) > half) | (v[:, :, a].max(axis=1) < -half)
    e = np.stack([v[:, 1] - v[:, 0], v[:, 2] - v[:, 1], v[:, 0] - v[:, 2]], axis=1)  # (n, 3 edges, 3)
    axes = [np.cross(e[:, 0], e[:, 1])]  # triangle normal
    unit = np.eye(3)
    for i in range(3):
        for j in range(3):
            axes.append(np.cross(e[:, i], unit[j][None, :]))
    for ax in axes:
        p = np.einsum("nkc,nc->nk", v, ax)
        r = half * np.abs(ax).sum(axis=1)
        sep |= (p.min(axis=1) > r) | (p.max(axis=1) < -r)
    return sep


def touched_cells(mesh: trimesh.Trimesh, pitch: float, origin: np.ndarray, shape: tuple[int, int, int],
                  grow: float) -> np.ndarray:
    """Boolean array of ``shape``: cells whose box grown by ``grow`` cells (negative shrinks) meets a triangle."""
    tri = (np.asarray(mesh.triangles, dtype=np.float64) - np.asarray(origin, dtype=np.float64)) / pitch
    dims = np.array(shape, dtype=np.int64)
    lo = np.clip(np.floor(tri.min(axis=1) - grow), 0, dims - 1).astype(np.int64)
    hi = np.clip(np.floor(tri.max(axis=1) + grow), 0, dims - 1).astype(np.int64)
    inside_grid = (tri.max(axis=1) >= -grow).all(axis=1) & (tri.min(axis=1) <= dims + grow).all(axis=1)
    keep = np.flatnonzero(inside_grid)
    n = (hi - lo + 1)[keep]
    counts = n.prod(axis=1)
    out = np.zeros(int(dims.prod()), dtype=bool)
    half = 0.5 + grow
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
        hit = ~_separated(v, half)
        flat = np.ravel_multi_index(cell[hit].T, dims)
        out[flat] = True
        start = stop
    return out.reshape(shape)


def classify_cells(mesh: trimesh.Trimesh, pitch: float, origin: np.ndarray,
                   shape: tuple[int, int, int]) -> Cover:
    """Cover and core cells of ``mesh`` on the grid (pitch, origin, shape); see the module docstring.

    Parameters: ``mesh`` closed and manifold, in the grid's coordinates (mm); ``pitch`` cell size in mm;
    ``origin`` the corner of cell (0, 0, 0); ``shape`` cells per axis (the grid must hold the mesh).
    Returns a :class:`Cover`.
    """
    origin = np.asarray(origin, dtype=np.float64)
    inside = winding_grid(mesh, pitch, origin, shape) >= 1
    touched_closed = touched_cells(mesh, pitch, origin, shape, EPS)
    touched_open = touched_cells(mesh, pitch, origin, shape, -EPS) & touched_closed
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
