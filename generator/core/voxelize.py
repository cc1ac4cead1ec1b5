"""Stage 2: turn a closed mesh into a grid of filled cubes.

A cell is filled when its centre lies inside the mesh, judged by the winding number, not by parity, so
bodies that overlap or a surface that passes through itself do not flip cells. The winding number is found
with z-scanlines: every column of cell centres is intersected with the triangles whose xy-projection
contains it; a crossing above a centre adds the sign of its face normal's z. Ties (a column through an edge
or a vertex) follow a top-left rule on exactly antisymmetric edge functions, so each crossing of a closed
surface is counted exactly once.

The result is made one solid: the largest 6-connected component is kept and enclosed cavities are filled
(STEP solids cannot hold voids), both reported in :attr:`VoxelGrid.notes`.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh
from scipy import ndimage

from ..errors import BadInputError, param
from ..puzzle import MAX_CELLS, VoxelGrid

__all__ = ["MAX_CELLS", "grid_shape", "solidify", "voxelize", "winding_grid"]

#: Triangle x column pairs handled at once; bounds the memory of the scanline step.
_CHUNK_PAIRS = 1 << 20

#: 6-connectivity (faces only), used for solids and for air.
_FACES = ndimage.generate_binary_structure(3, 1)


def voxelize(mesh: trimesh.Trimesh, voxels: int | None = None, pitch: float | None = None) -> VoxelGrid:
    """Fill the cells whose centre is inside ``mesh``; give exactly one of ``voxels`` or ``pitch``.

    ``voxels`` is the number of cells along the longest side of the bounding box; ``pitch`` is the cell
    size in mm. The grid is centred on the mesh's bounding box and cropped to the kept solid.
    """
    pitch, shape, origin = grid_shape(mesh.bounds, voxels=voxels, pitch=pitch)
    winding = winding_grid(mesh, pitch, origin, shape)
    filled = winding >= 1
    del winding

    total = int(np.prod(shape))
    count = int(filled.sum())
    if count == 0:
        raise BadInputError(f"model is thinner than one voxel: 0 of {total} cells filled at pitch "
                            f"{pitch:.4g} mm; {_finer_grid_hint(voxels)}")

    filled, notes = solidify(filled)

    # crop to the kept solid so later stages do not walk empty slabs
    spans = [np.flatnonzero(filled.any(axis=tuple(a for a in range(3) if a != axis))) for axis in range(3)]
    lo, hi = np.array([sp[0] for sp in spans]), np.array([sp[-1] + 1 for sp in spans])
    filled = np.ascontiguousarray(filled[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]])
    origin = origin + lo * pitch
    return VoxelGrid(filled=filled, pitch=float(pitch), origin=origin, mesh_volume=float(mesh.volume),
                     notes=notes)


def solidify(filled: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
    """Keep the largest 6-connected component and fill its enclosed cavities; say what was done.

    Air counts as outside only when it reaches the grid's border through cell faces: a pocket that meets
    the outside only along an edge or at a corner is filled too (it could not be printed or drained, and
    the cube faces around it would meet in non-manifold edges).
    """
    filled = np.asarray(filled, dtype=bool)
    notes: list[str] = []
    count = int(filled.sum())
    labels, n_parts = ndimage.label(filled, structure=_FACES)
    if n_parts > 1:
        sizes = np.bincount(labels.ravel())[1:]
        best = int(np.argmax(sizes))
        filled = labels == best + 1
        notes.append(f"kept the largest of {n_parts} components ({int(sizes[best])} of {count} cells)")
    del labels

    solid = ndimage.binary_fill_holes(filled, structure=_FACES)
    added = solid & ~filled
    if added.any():
        _, n_cavities = ndimage.label(added, structure=_FACES)
        noun = "cavity" if n_cavities == 1 else "cavities"
        cells = int(added.sum())
        notes.append(f"filled {n_cavities} enclosed {noun} ({cells} cell{'' if cells == 1 else 's'})")
    return solid, tuple(notes)


def grid_shape(bounds: np.ndarray, voxels: int | None = None,
               pitch: float | None = None) -> tuple[float, tuple[int, int, int], np.ndarray]:
    """(pitch, shape, origin) of the grid covering ``bounds``; refuses bad options before any heavy work."""
    if (voxels is None) == (pitch is None):
        raise BadInputError(f"give exactly one of {param('voxels')} or {param('pitch')}")
    bounds = np.asarray(bounds, dtype=np.float64)
    extents = bounds[1] - bounds[0]
    longest = float(extents.max())
    if not np.isfinite(extents).all() or longest <= 0:
        raise BadInputError("the model has no extent to voxelize (its bounding box is a point)")
    if voxels is not None:
        if isinstance(voxels, bool) or int(voxels) != voxels or voxels < 1:
            raise BadInputError(f"{param('voxels')} must be a whole number of at least 1, got {voxels}")
        pitch = longest / int(voxels)
    else:
        if not (isinstance(pitch, (int, float, np.floating)) and math.isfinite(pitch) and pitch > 0):
            raise BadInputError(f"{param('pitch')} must be a positive number of mm, got {pitch}")
        pitch = float(pitch)
    # cells per axis; the 1e-6 keeps an extent of exactly N cells from rounding up to N + 1
    with np.errstate(over="ignore"):
        per_axis = np.maximum(1.0, np.ceil(extents / pitch - 1e-6))
        total = float(np.prod(per_axis))
    if not total <= MAX_CELLS:

        def count(value: float) -> str:
            return f"{value:.0f}" if value < 1e9 else f"{value:.3g}"

        dims = " x ".join(count(a) for a in per_axis)
        raise BadInputError(f"a grid of {dims} = {count(total)} cells is more than the limit of "
                            f"{MAX_CELLS} (2**24); use fewer {param('voxels')} or a larger {param('pitch')}")
    thinnest = int(np.argmin(extents))
    if extents[thinnest] < pitch / 2:
        # The centred grid would put a layer of cells through the middle of the sheet, over twice as thick
        # as the model there.
        raise BadInputError(f"model is thinner than one voxel: {extents[thinnest]:.4g} mm along "
                            f"{'xyz'[thinnest]}, under half the pitch of {pitch:.4g} mm; {_finer_grid_hint(voxels)}")
    shape = tuple(int(a) for a in per_axis)
    # Centre the grid on the box: the slack of the last cell is split between both sides, so a symmetric
    # model gives symmetric cells, and a wall is sampled through its middle rather than at an offset set by
    # where its bounding box starts.
    origin = bounds[0] - (per_axis * pitch - extents) / 2
    return pitch, shape, origin  # type: ignore[return-value]


def _finer_grid_hint(voxels: int | None) -> str:
    """What to change when the model is too thin for the grid asked for."""
    return f"use more {param('voxels')}" if voxels is not None else f"use a smaller {param('pitch')} (or a larger {param('size')})"


def winding_grid(mesh: trimesh.Trimesh, pitch: float, origin: np.ndarray,
                 shape: tuple[int, int, int]) -> np.ndarray:
    """Winding number of ``mesh`` at every cell centre of the grid, as an int32 array of ``shape``."""
    nx, ny, nz = shape
    origin = np.asarray(origin, dtype=np.float64)
    # triangle corners in grid units (cell centres sit at integer + 0.5)
    tri = (np.asarray(mesh.triangles, dtype=np.float64) - origin) / pitch
    x, y, z = tri[..., 0], tri[..., 1], tri[..., 2]
    area2 = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    i0 = np.clip(np.ceil(x.min(axis=1) - 0.5), 0, nx).astype(np.int64)
    i1 = np.clip(np.floor(x.max(axis=1) - 0.5), -1, nx - 1).astype(np.int64)
    j0 = np.clip(np.ceil(y.min(axis=1) - 0.5), 0, ny).astype(np.int64)
    j1 = np.clip(np.floor(y.max(axis=1) - 0.5), -1, ny - 1).astype(np.int64)
    ni, nj = i1 - i0 + 1, j1 - j0 + 1
    keep = np.flatnonzero((area2 != 0) & (ni > 0) & (nj > 0))

    counts = np.zeros(nx * ny * (nz + 1), dtype=np.int32)
    if len(keep):
        edges = _edge_table(x[keep], y[keep], np.sign(area2[keep]))
        _scan(edges, z[keep], np.abs(area2[keep]), i0[keep], j0[keep], ni[keep], nj[keep], shape, counts)
    counts = counts.reshape(nx, ny, nz + 1)
    # winding at centre k = sum of the crossings above it = counts[k + 1:].sum()
    above = np.cumsum(counts[:, :, :0:-1], axis=2, dtype=np.int32)[:, :, ::-1]
    return np.ascontiguousarray(above)


def _edge_table(x: np.ndarray, y: np.ndarray, orient: np.ndarray) -> dict[str, np.ndarray]:
    """Per triangle and edge (opposite corner 0, 1, 2): canonical start, direction and sign.

    Each edge function is computed from the lexicographically smaller end, so two triangles sharing an
    edge get exactly opposite values; ``sign`` turns it into "positive inside" for that triangle.
    """
    a_idx, b_idx = np.array([1, 2, 0]), np.array([2, 0, 1])
    ax, ay, bx, by = x[:, a_idx], y[:, a_idx], x[:, b_idx], y[:, b_idx]
    forward = (ax < bx) | ((ax == bx) & (ay <= by))
    cx, cy = np.where(forward, ax, bx), np.where(forward, ay, by)
    dx, dy = np.where(forward, bx, ax) - cx, np.where(forward, by, ay) - cy
    sign = np.where(forward, 1.0, -1.0) * orient[:, None]
    # top-left rule on the counter-clockwise (normalised) edge direction: include an edge that goes down,
    # or goes left when horizontal; for two triangles on either side of an edge exactly one includes it
    ndx, ndy = dx * sign, dy * sign
    include = (ndy < 0) | ((ndy == 0) & (ndx < 0))
    return {"cx": cx, "cy": cy, "dx": dx, "dy": dy, "sign": sign, "include": include, "orient": orient}


def _scan(edges: dict[str, np.ndarray], z: np.ndarray, area: np.ndarray, i0: np.ndarray, j0: np.ndarray,
          ni: np.ndarray, nj: np.ndarray, shape: tuple[int, int, int], counts: np.ndarray) -> None:
    """Accumulate, per column and height, the signed crossings of the triangles (in chunks of pairs)."""
    nx, ny, nz = shape
    # expand triangles into rows (triangle, i) of nj columns each, then cut rows into bounded chunks
    row_tri = np.repeat(np.arange(len(ni)), ni)
    row_i = i0[row_tri] + (np.arange(len(row_tri)) - np.repeat(np.cumsum(ni) - ni, ni))
    row_len = nj[row_tri]
    ends = np.cumsum(row_len)
    start = 0
    while start < len(row_tri):
        stop = int(np.searchsorted(ends, (ends[start] - row_len[start]) + _CHUNK_PAIRS, side="right"))
        stop = max(stop, start + 1)
        rows = np.arange(start, stop)
        lens = row_len[rows]
        t = np.repeat(row_tri[rows], lens)
        i = np.repeat(row_i[rows], lens)
        j = j0[t] + (np.arange(len(t)) - np.repeat(np.cumsum(lens) - lens, lens))
        _accumulate(edges, z, area, t, i, j, shape, counts)
        start = stop


def _accumulate(edges: dict[str, np.ndarray], z: np.ndarray, area: np.ndarray, t: np.ndarray,
                i: np.ndarray, j: np.ndarray, shape: tuple[int, int, int], counts: np.ndarray) -> None:
    nx, ny, nz = shape
    px, py = i + 0.5, j + 0.5
    inside = np.ones(len(t), dtype=bool)
    bary = np.empty((3, len(t)))
    for e in range(3):
        w = edges["dx"][t, e] * (py - edges["cy"][t, e]) - edges["dy"][t, e] * (px - edges["cx"][t, e])
        w *= edges["sign"][t, e]
        inside &= (w > 0) | ((w == 0) & edges["include"][t, e])
        bary[e] = w
    if not inside.any():
        return
    t, i, j, bary = t[inside], i[inside], j[inside], bary[:, inside]
    zc = (bary[0] * z[t, 0] + bary[1] * z[t, 1] + bary[2] * z[t, 2]) / area[t]
    # number of centres strictly below the crossing: k + 0.5 < zc
    k = np.clip(np.ceil(zc - 0.5), 0, nz).astype(np.int64)
    hit = k > 0
    flat = (i[hit] * ny + j[hit]) * (nz + 1) + k[hit]
    np.add.at(counts, flat, edges["orient"][t[hit]].astype(np.int32))
