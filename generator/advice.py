"""What prints well: the one place for the printing rules of thumb, the warnings and the support analysis.

The warnings are advice, not errors: the puzzle is still made and verified, but a first-time maker would
likely get a print that fails. Each is one line (with :func:`interlock.errors.param` markers, rendered as
``size=80`` for Python callers and ``--size 80`` on the command line):

- **cell size**: a cell under :data:`MIN_CELL_MM` (3 mm). With a 0.4 mm nozzle a one-cell arm of a piece is
  then under about 7 extrusion widths across, its walls take two perimeters on each side and leave little
  infill, and the 2 x clearance gaps (0.2 mm at the default) become a large part of the cell, so thin arms
  break or neighbouring pieces fuse. :data:`GOOD_CELL_MM` (8 mm) is the comfortable size the suggestions aim at.
- **piece size**: a piece of a single voxel (a loose cube that is easily lost and holds nothing), or one that
  holds more than half of the model's voxels (the puzzle is then mostly one block).
- **units**: a model whose longest side is under :data:`MIN_MODEL_MM` or over :data:`MAX_MODEL_MM` after
  scaling; many files are in metres, inches or "units", so the model is far from the intended size.

Supports (:func:`overhangs`): each piece is placed as :func:`interlock.solids.plate.layout_plates` places it
on the print plates (read only); the faces of the placed piece that face down (normal z below
``-cos 45 deg``) and do not lie on the plate are overhangs. Their area is reported per piece, with whether the
piece's own material is below them (then supports would have to start on the piece, not only on the plate).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .errors import param

#: Smallest cell edge (mm) that prints well with a 0.4 mm FDM nozzle (see the module docstring).
MIN_CELL_MM = 3.0
#: The nozzle diameter :data:`MIN_CELL_MM` assumes.
NOZZLE_MM = 0.4
#: A comfortable cell edge (mm) for FDM; suggestions of ``size`` aim at it.
GOOD_CELL_MM = 8.0
#: Longest sides (mm) outside this range suggest the file is not in millimetres.
MIN_MODEL_MM = 5.0
MAX_MODEL_MM = 1000.0
#: A piece holding more than this fraction of the voxels gets a warning.
LARGEST_PIECE_FRACTION = 0.5
#: Clearance per face (mm) that usually slides well: FDM (0.4 mm nozzle) and resin (MSLA).
FDM_CLEARANCE_MM = (0.1, 0.15)
RESIN_CLEARANCE_MM = (0.05, 0.08)
#: A face is an overhang when its normal points down more steeply than 45 degrees.
_OVERHANG_COS = math.cos(math.radians(45.0))


def printable_size(cells: int) -> int:
    """A ``size`` in mm (a multiple of 10) that gives cells of about :data:`GOOD_CELL_MM` for ``cells`` cells
    along the longest side; at least 30 mm."""
    return max(30, int(math.ceil(max(int(cells), 1) * GOOD_CELL_MM / 10.0)) * 10)


def cells_along(longest: float, pitch: float) -> int:
    """Cells along a side of ``longest`` mm at ``pitch`` mm (at least 1)."""
    return max(1, int(round(float(longest) / float(pitch))))


def make_warnings(longest_mm: float, pitch: float, piece_voxels: Mapping[int, int], scaled: bool) -> list[str]:
    """The warnings for a made puzzle, one line each (with parameter markers), in a fixed order.

    Parameters
    ----------
    longest_mm : float
        The model's longest side after scaling, in mm.
    pitch : float
        The cell edge in mm.
    piece_voxels : mapping
        Piece id -> number of voxels.
    scaled : bool
        True when ``size`` was given (the units warning then names it as the thing to change).

    Returns
    -------
    list of str
    """
    out: list[str] = []
    cells = cells_along(longest_mm, pitch)
    if not (MIN_MODEL_MM <= longest_mm <= MAX_MODEL_MM):
        what = "under" if longest_mm < MIN_MODEL_MM else "over"
        limit = MIN_MODEL_MM if longest_mm < MIN_MODEL_MM else MAX_MODEL_MM
        given = f" (as {param('size')} asked)" if scaled else " (the file may be in metres, inches or other units)"
        out.append(f"the model is {longest_mm:.4g} mm long, {what} {limit:g} mm{given}; for a puzzle that prints "
                   f"in hand size use e.g. {param('size', printable_size(cells))}")
    if pitch < MIN_CELL_MM:
        most = int(longest_mm // MIN_CELL_MM)  # the most cells at this size that still print well
        fewer = f" or {param('voxels', most)} or fewer" if most >= 4 else ""
        out.append(f"cells are {pitch:.3g} mm, below the {MIN_CELL_MM:g} mm that prints well with a "
                   f"{NOZZLE_MM:g} mm nozzle (thin arms break, gaps fuse); use e.g. "
                   f"{param('size', printable_size(cells))}{fewer}")
    total = sum(int(v) for v in piece_voxels.values())
    singles = sorted(p for p, v in piece_voxels.items() if int(v) == 1)
    if singles:
        which = ", ".join(str(p) for p in singles)
        out.append(f"piece{'s' if len(singles) > 1 else ''} {which} {'are' if len(singles) > 1 else 'is'} a "
                   f"single voxel (a loose cube, easily lost); try another {param('seed')} or fewer "
                   f"{param('pieces')}")
    for piece, count in sorted(piece_voxels.items()):
        if total and int(count) > LARGEST_PIECE_FRACTION * total:
            out.append(f"piece {piece} holds {100.0 * int(count) / total:.0f} % of the model ({int(count)} of "
                       f"{total} voxels), so the puzzle is mostly one block; use more {param('pieces')} or more "
                       f"{param('voxels')}")
    return out


@dataclass(frozen=True)
class Overhang:
    """The downward-facing area of one piece as it lies on the plate."""

    piece: int
    #: mm^2 of faces facing down (steeper than 45 degrees) above the plate.
    area: float
    #: of which mm^2 have the piece's own material below them (supports would start on the piece).
    over_piece: float
    #: the highest such face above the plate, mm (0 when none).
    height: float


def overhangs(meshes: Mapping[int, object], layout) -> list[Overhang]:
    """The overhangs of every piece placed as the print plates place it (see the module docstring).

    Parameters
    ----------
    meshes : mapping
        Piece id -> trimesh.Trimesh in model coordinates (the eroded pieces).
    layout : PlateLayout
        From :func:`interlock.solids.plate.layout_plates` (the layout of the plate files).

    Returns
    -------
    list of Overhang
        One per piece, in piece order.
    """

    out = []
    for placement in sorted(layout.placements, key=lambda p: p.piece):
        placed = meshes[placement.piece].copy()
        placed.apply_transform(placement.transform)
        out.append(placed_overhang(placement.piece, placed))
    return out


def placed_overhang(piece: int, placed) -> Overhang:
    """The :class:`Overhang` of a mesh already placed on the plate (its lowest point is the plate)."""
    import trimesh

    normals = np.asarray(placed.face_normals)
    centres = np.asarray(placed.triangles_center)
    floor = float(placed.bounds[0][2])
    tol = 1e-6 * max(1.0, float(placed.scale))
    down = (normals[:, 2] < -_OVERHANG_COS) & (centres[:, 2] > floor + tol)
    areas = np.asarray(placed.area_faces)
    area = float(areas[down].sum())
    over_piece = 0.0
    height = 0.0
    if down.any():
        faces = np.flatnonzero(down)
        origins = centres[faces] - np.array([0.0, 0.0, 10 * tol])
        rays = np.tile([0.0, 0.0, -1.0], (len(faces), 1))
        hit = trimesh.ray.ray_triangle.RayMeshIntersector(placed).intersects_any(origins, rays)
        over_piece = float(areas[faces[hit]].sum())
        height = float(centres[down, 2].max() - floor)
    return Overhang(piece=piece, area=area, over_piece=over_piece, height=height)
