"""Lay the eroded pieces on print plates: each piece on its largest flat face, packed without overlap.

A piece is only ever turned by exact 90-degree rotations (integer matrices), so its axis-aligned faces stay
axis-aligned and the transform is exact. The face it rests on is the supporting plane (a plane that has the
whole piece on one side) with the largest contact area: for each of the six axis directions the faces of the
mesh that point that way and lie on the extreme plane are summed. Footprints are then packed on shelves
(tallest footprint first, first shelf with room, then a new shelf, then a new plate) with ``gap`` mm between
pieces, and each plate's arrangement is centred on the plate.

Everything is plain data: :class:`PlateLayout` holds one :class:`Placement` per piece with a 4x4 transform
from model coordinates (the frame of the piece meshes) to plate coordinates, where the plate spans
``[0, width] x [0, depth]`` at ``z = 0``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..errors import BadInputError
from ..puzzle import piece_label

__all__ = [
    "Placement",
    "PlateLayout",
    "layout_plates",
    "resting_rotation",
    "contact_area",
    "piece_label",
]

#: The six outward axis directions in the order used to break ties between equal contact areas.
_AXIS_DIRECTIONS = np.array([(0, 0, -1), (0, 0, 1), (-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0)], dtype=np.int64)


def _proper_rotations() -> list[np.ndarray]:
    """The 24 integer rotation matrices (signed permutations with determinant +1), identity first."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            m = np.zeros((3, 3), dtype=np.int64)
            for row, (col, s) in enumerate(zip(perm, signs)):
                m[row, col] = s
            if round(np.linalg.det(m)) == 1:
                out.append(m)
    return out


_ROTATIONS = _proper_rotations()


@dataclass(frozen=True)
class Placement:
    """Where one piece goes: plate index, exact rotation and the 4x4 model -> plate transform."""

    piece: int
    #: 0-based plate index.
    plate: int
    #: (3, 3) integer rotation applied to the piece (model axes -> plate axes).
    rotation: np.ndarray
    #: (4, 4) float transform: plate point = transform @ [model point, 1].
    transform: np.ndarray
    #: min (x, y) corner of the piece's footprint on the plate (mm).
    corner: tuple[float, float]
    #: (x, y) size of the footprint on the plate (mm).
    footprint: tuple[float, float]
    #: height of the piece above the plate (mm).
    height: float
    #: area (mm^2) of the face the piece rests on.
    contact: float


@dataclass(frozen=True)
class PlateLayout:
    """All placements, the plate size and the gap used."""

    placements: tuple[Placement, ...]
    plate_size: tuple[float, float]
    gap: float

    @property
    def plate_count(self) -> int:
        return 1 + max((p.plate for p in self.placements), default=-1)

    def placement(self, piece: int) -> Placement:
        """The placement of one piece."""
        for p in self.placements:
            if p.piece == piece:
                return p
        raise KeyError(piece)

    def on_plate(self, plate: int) -> tuple[Placement, ...]:
        """The placements on one plate (0-based), in piece order."""
        return tuple(sorted((p for p in self.placements if p.plate == plate), key=lambda p: p.piece))


def contact_area(mesh, direction: np.ndarray, tol: float = 1e-6) -> float:
    """Area of the mesh faces that face ``direction`` (unit axis vector) and lie on its supporting plane."""
    direction = np.asarray(direction, dtype=np.float64)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    scale = max(1.0, float(np.abs(vertices).max(initial=0.0)))
    support = float((vertices @ direction).max())
    normals = np.asarray(mesh.face_normals, dtype=np.float64)
    facing = normals @ direction > 1.0 - 1e-9
    tri = vertices[np.asarray(mesh.faces)]
    on_plane = np.all(np.abs(tri @ direction - support) <= tol * scale, axis=1)
    return float(np.asarray(mesh.area_faces)[facing & on_plane].sum())


def resting_rotation(mesh) -> tuple[np.ndarray, float]:
    """The exact rotation that puts the piece on its largest supporting face, and that face's area.

    Among the four turns about the vertical that keep the face down, the one whose footprint is at least as
    wide (x) as deep (y) is chosen, so shelves fill along x. Ties go to the earlier direction in
    ``-z, +z, -x, +x, -y, +y`` (a piece already lying well stays as it is).
    """
    areas = [contact_area(mesh, d) for d in _AXIS_DIRECTIONS]
    best = max(areas)
    # first direction whose area equals the best up to rounding
    index = next(i for i, a in enumerate(areas) if a >= best * (1.0 - 1e-9))
    down = _AXIS_DIRECTIONS[index]
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    chosen = None
    for rot in _ROTATIONS:
        if not np.array_equal(rot @ down, np.array([0, 0, -1])):
            continue
        ext = np.ptp(vertices @ rot.T.astype(np.float64), axis=0)
        if chosen is None:
            chosen = rot
        if ext[0] >= ext[1] - 1e-9:
            chosen = rot
            break
    assert chosen is not None
    return chosen.copy(), float(areas[index])


@dataclass
class _Shelf:
    plate: int
    y: float
    height: float
    x: float  # next free x


def layout_plates(
    meshes: Mapping[int, object],
    plate: tuple[float, float] = (220.0, 220.0),
    gap: float = 5.0,
) -> PlateLayout:
    """Place every piece mesh (model coordinates) flat on one or more plates of ``plate`` = (width, depth) mm.

    Raises :class:`BadInputError` naming the piece when a footprint does not fit on an empty plate in either
    orientation.
    """
    width, depth = float(plate[0]), float(plate[1])
    if width <= 0 or depth <= 0:
        raise BadInputError(f"plate size must be positive, got {width:g} x {depth:g} mm")
    if gap < 0:
        raise BadInputError(f"plate gap must be >= 0, got {gap:g} mm")
    count = max(meshes, default=0)
    turn = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=np.int64)  # 90 degrees about z

    prepared = []  # (piece, rotation, mins, exts, contact)
    for piece in sorted(meshes):
        mesh = meshes[piece]
        rot, contact = resting_rotation(mesh)
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        turned = vertices @ rot.T.astype(np.float64)
        ext = np.ptp(turned, axis=0)
        if ext[0] > width + 1e-9 or ext[1] > depth + 1e-9:
            if ext[1] <= width + 1e-9 and ext[0] <= depth + 1e-9:
                rot = turn @ rot
                turned = vertices @ rot.T.astype(np.float64)
                ext = np.ptp(turned, axis=0)
            else:
                raise BadInputError(
                    f"{piece_label(piece, count)} does not fit on a {width:g} x {depth:g} mm plate: its footprint "
                    f"is {ext[0]:.1f} x {ext[1]:.1f} mm (use a larger plate or a smaller pitch)"
                )
        prepared.append((piece, rot, turned.min(axis=0), ext, contact))

    # shelf packing, tallest footprint first (ties: piece order)
    order = sorted(prepared, key=lambda item: (-round(item[3][1], 9), item[0]))
    shelves: list[_Shelf] = []
    plate_top: list[float] = []  # per plate: y where the next shelf starts
    spots: dict[int, tuple[int, float, float]] = {}
    for piece, rot, mins, ext, contact in order:
        w, d = float(ext[0]), float(ext[1])
        shelf = next((s for s in shelves if s.x + w <= width + 1e-9 and d <= s.height + 1e-9), None)
        if shelf is None:
            plate_index = next((i for i, top in enumerate(plate_top) if top + d <= depth + 1e-9), None)
            if plate_index is None:
                plate_top.append(0.0)
                plate_index = len(plate_top) - 1
            shelf = _Shelf(plate=plate_index, y=plate_top[plate_index], height=d, x=0.0)
            plate_top[plate_index] = shelf.y + d + gap
            shelves.append(shelf)
        spots[piece] = (shelf.plate, shelf.x, shelf.y)
        shelf.x += w + gap

    # centre each plate's arrangement
    by_piece = {item[0]: item for item in prepared}
    shift = {}
    for plate_index in range(len(plate_top)):
        members = [p for p, s in spots.items() if s[0] == plate_index]
        x_hi = max(spots[p][1] + by_piece[p][3][0] for p in members)
        y_hi = max(spots[p][2] + by_piece[p][3][1] for p in members)
        shift[plate_index] = ((width - x_hi) / 2.0, (depth - y_hi) / 2.0)

    placements = []
    for piece in sorted(spots):
        plate_index, x0, y0 = spots[piece]
        _, rot, mins, ext, contact = by_piece[piece]
        corner = (x0 + shift[plate_index][0], y0 + shift[plate_index][1])
        transform = np.eye(4)
        transform[:3, :3] = rot
        transform[:3, 3] = np.array([corner[0], corner[1], 0.0]) - mins
        placements.append(
            Placement(
                piece=piece,
                plate=plate_index,
                rotation=rot,
                transform=transform,
                corner=(float(corner[0]), float(corner[1])),
                footprint=(float(ext[0]), float(ext[1])),
                height=float(ext[2]),
                contact=contact,
            )
        )
    return PlateLayout(placements=tuple(placements), plate_size=(width, depth), gap=float(gap))
