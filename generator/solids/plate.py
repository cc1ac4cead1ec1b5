"""Lay the eroded pieces on print plates: each piece on its cheapest face to print, packed inside a bed margin.

A piece is only ever turned by exact 90-degree rotations (integer matrices), so its axis-aligned faces stay
axis-aligned and the transform is exact. Six resting directions are candidates: the piece rests on the
supporting plane (a plane with the whole piece on one side) that faces that way. Each is costed by
:func:`print_cost`:

1. **support and height**: ``support + weight * height``. Support is the unsupported area, the horizontal
   projection of every face that points down at 45 degrees or steeper and does not lie on the bed: it
   needs support (or a bridge), and support scars a face, which binds on a sliding puzzle. Height is layers,
   time and a taller piece to topple. Given the voxel ``pitch`` the weight is :data:`HEIGHT_WEIGHT_CELLS`
   ``* pitch`` (a layer of height costs as much as a strip of support 4 cells wide); on the 100-piece cube
   25^3 and the 75-piece bunny this gives less support (-9 %, -5 %) and no more total height than resting
   on the largest face. Without a pitch the weight is 0: least support first, then the lowest;
2. **contact**: among equal cost, the largest face on the bed (adhesion);
4. ties: the earlier direction in ``-z, +z, -x, +x, -y, +y`` (a piece already lying well stays as it is).

The first candidate (in that order) whose footprint fits inside the bed minus ``margin`` on every side is
taken (turned 90 degrees about the vertical when only that fits); the margin keeps a slicer's default skirt
(PrusaSlicer: 1 loop, 6 mm out) on the bed. A piece that fits only without the margin goes alone on its own
plate, centred, with a warning in :attr:`PlateLayout.warnings`; one that does not fit the bed at all is a
:class:`BadInputError`. Footprints are packed on shelves (tallest footprint first, first shelf with room,
then a new shelf, then a new plate) with ``gap`` mm between pieces inside the margin, and each plate's
arrangement is centred on the plate.

Everything is plain data: :class:`PlateLayout` holds one :class:`Placement` per piece with a 4x4 transform
from model coordinates (the frame of the piece meshes) to plate coordinates, where the plate spans
``[0, width] x [0, depth]`` at ``z = 0``; :func:`layout_summary` is the JSON-able digest for reports.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..errors import BadInputError
from ..puzzle import piece_label
from .bed import DEFAULT_GAP, DEFAULT_MARGIN, DEFAULT_PLATE  # the defaults live in bed (numpy-free)

__all__ = [
    "DEFAULT_PLATE",
    "DEFAULT_MARGIN",
    "DEFAULT_GAP",
    "Placement",
    "PlateLayout",
    "PrintCost",
    "layout_plates",
    "layout_summary",
    "print_cost",
    "resting_rotation",
    "contact_area",
    "support_area",
    "piece_label",
]

#: Weight of a millimetre of print height against a square millimetre of support, in voxel pitches.
HEIGHT_WEIGHT_CELLS = 4.0
#: Faces whose outward normal is within this angle of straight down need support when off the bed.
OVERHANG_DEGREES = 45.0

#: The six outward axis directions in the order used to break ties between equal costs.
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
    #: unsupported area (mm^2, horizontal projection) of the faces that need support in this orientation.
    support: float = 0.0


@dataclass(frozen=True)
class PlateLayout:
    """All placements, the plate size and the gap used."""

    placements: tuple[Placement, ...]
    plate_size: tuple[float, float]
    gap: float
    #: free border (mm) kept on every side of the bed (pieces in :attr:`warnings` excepted).
    margin: float = 0.0
    #: one line per piece that could not keep the margin (it fits the bed only without it).
    warnings: tuple[str, ...] = ()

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
    return print_cost(mesh, direction, tol).contact


def support_area(mesh, down: np.ndarray, tol: float = 1e-6) -> float:
    """Unsupported area (mm^2) when the piece rests on its supporting plane facing ``down`` (unit axis vector)."""
    return print_cost(mesh, down, tol).support


@dataclass(frozen=True)
class PrintCost:
    """What one resting direction costs: unsupported area, height and contact area (see the module notes)."""

    #: horizontal projection (mm^2) of the off-bed faces pointing down at >= 45 degrees from vertical.
    support: float
    #: extent along the resting direction (mm): the printed height.
    height: float
    #: area (mm^2) of the faces lying on the bed.
    contact: float

    def key(self, weight: float = 0.0) -> tuple[float, float, float]:
        """Sort key, smaller is better: support + ``weight`` * height, then height, then larger contact
        (rounded against noise)."""
        return (round(self.support + weight * self.height, 6), round(self.height, 6), -round(self.contact, 6))


def print_cost(mesh, down: np.ndarray, tol: float = 1e-6) -> PrintCost:
    """The cost of printing ``mesh`` resting on its supporting plane that faces ``down`` (a unit axis vector).

    A face needs support when its outward normal is within :data:`OVERHANG_DEGREES` of ``down`` and it does
    not lie on the bed plane; its contribution is its area times the cosine (its horizontal projection).
    """
    down = np.asarray(down, dtype=np.float64)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    scale = max(1.0, float(np.abs(vertices).max(initial=0.0)))
    along = vertices @ down
    bed = float(along.max()) if len(along) else 0.0
    height = float(np.ptp(along)) if len(along) else 0.0
    normals = np.asarray(mesh.face_normals, dtype=np.float64)
    cosine = normals @ down
    areas = np.asarray(mesh.area_faces, dtype=np.float64)
    tri = np.asarray(mesh.faces)
    on_bed = np.all(np.abs(along[tri] - bed) <= tol * scale, axis=1)
    facing = cosine > 1.0 - 1e-9
    overhang = (cosine >= np.cos(np.radians(OVERHANG_DEGREES)) - 1e-12) & ~on_bed
    return PrintCost(support=float((areas[overhang] * cosine[overhang]).sum()), height=height,
                     contact=float(areas[facing & on_bed].sum()))


def _turn_down(down: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """The rotation putting ``down`` to -z whose footprint is at least as wide (x) as deep (y)."""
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
    return chosen.copy()


def resting_candidates(mesh, weight: float = 0.0) -> list[tuple[np.ndarray, PrintCost]]:
    """The six resting orientations, cheapest first: (exact rotation, its :class:`PrintCost`).

    Each rotation puts its face down and, of the four turns about the vertical, the one whose footprint is at
    least as wide (x) as deep (y), so shelves fill along x. Ties keep the order ``-z, +z, -x, +x, -y, +y``.
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    costs = [print_cost(mesh, d) for d in _AXIS_DIRECTIONS]
    order = sorted(range(len(costs)), key=lambda i: (costs[i].key(weight), i))
    return [(_turn_down(_AXIS_DIRECTIONS[i], vertices), costs[i]) for i in order]


def resting_rotation(mesh) -> tuple[np.ndarray, float]:
    """The exact rotation of the cheapest resting orientation (module notes) and its contact area."""
    rot, cost = resting_candidates(mesh)[0]
    return rot, cost.contact


@dataclass
class _Shelf:
    plate: int
    y: float
    height: float
    x: float  # next free x


def _fit(vertices: np.ndarray, rot: np.ndarray, width: float, depth: float) -> np.ndarray | None:
    """``rot``, or it turned 90 degrees about z, whose footprint fits ``width`` x ``depth``; None if neither."""
    turn = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=np.int64)
    for candidate in (rot, turn @ rot):
        ext = np.ptp(vertices @ candidate.T.astype(np.float64), axis=0)
        if ext[0] <= width + 1e-9 and ext[1] <= depth + 1e-9:
            return candidate
    return None


def layout_plates(
    meshes: Mapping[int, object],
    plate: tuple[float, float] = DEFAULT_PLATE,
    gap: float = DEFAULT_GAP,
    margin: float = DEFAULT_MARGIN,
    pitch: float | None = None,
) -> PlateLayout:
    """Place every piece mesh (model coordinates) on one or more plates of ``plate`` = (width, depth) mm.

    Every piece rests in its cheapest orientation that fits (module notes; ``pitch`` in mm sets the weight of
    height against support), at least ``margin`` mm from
    every edge of the bed and ``gap`` mm from its neighbours. A piece that fits only closer to the edge
    than ``margin`` gets a plate of its own, centred, and a line in :attr:`PlateLayout.warnings`.

    Raises :class:`BadInputError` for a non-positive plate, a negative gap or margin, and (naming the piece)
    when a piece does not fit on an empty plate in any orientation.
    """
    width, depth = float(plate[0]), float(plate[1])
    if not (width > 0 and depth > 0):
        raise BadInputError(f"plate size must be positive, got {width:g} x {depth:g} mm")
    if not gap >= 0:
        raise BadInputError(f"plate gap must be >= 0, got {gap:g} mm")
    if not margin >= 0 or 2 * margin >= min(width, depth):
        raise BadInputError(f"plate margin must be >= 0 and leave room on the {width:g} x {depth:g} mm plate, "
                            f"got {margin:g} mm (try --plate-margin 8)")
    inner_w, inner_d = width - 2 * margin, depth - 2 * margin
    count = max(meshes, default=0)

    prepared = []  # (piece, rotation, mins, exts, cost, alone)
    warnings = []
    for piece in sorted(meshes):
        mesh = meshes[piece]
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        candidates = resting_candidates(mesh, 0.0 if pitch is None else HEIGHT_WEIGHT_CELLS * float(pitch))
        chosen, alone = None, False
        for rot, cost in candidates:
            fitted = _fit(vertices, rot, inner_w, inner_d)
            if fitted is not None:
                chosen = (fitted, cost)
                break
        if chosen is None:
            for rot, cost in candidates:
                fitted = _fit(vertices, rot, width, depth)
                if fitted is not None:
                    chosen, alone = (fitted, cost), True
                    break
        if chosen is None:  # name the smallest footprint the piece can have
            ext = min((np.ptp(vertices @ rot.T.astype(np.float64), axis=0) for rot, _ in candidates),
                      key=lambda e: (max(e[0], e[1]), min(e[0], e[1])))
            ext = sorted(ext[:2], reverse=True)
            raise BadInputError(
                f"{piece_label(piece, count)} does not fit on a {width:g} x {depth:g} mm plate: its footprint "
                f"is {ext[0]:.1f} x {ext[1]:.1f} mm (use a larger plate or a smaller pitch)"
            )
        rot, cost = chosen
        turned = vertices @ rot.T.astype(np.float64)
        ext = np.ptp(turned, axis=0)
        if alone:
            warnings.append(f"{piece_label(piece, count)} ({ext[0]:.1f} x {ext[1]:.1f} mm) fits the {width:g} x "
                            f"{depth:g} mm plate only inside the {margin:g} mm margin: a skirt may print off the "
                            f"bed (use a larger --plate or a smaller --plate-margin)")
        prepared.append((piece, rot, turned.min(axis=0), ext, cost, alone))

    # shelf packing inside the margin, tallest footprint first (ties: piece order); oversized pieces alone
    order = sorted((item for item in prepared if not item[5]), key=lambda item: (-round(item[3][1], 9), item[0]))
    shelves: list[_Shelf] = []
    plate_top: list[float | None] = []  # per plate: y where the next shelf starts (None: a piece alone)
    spots: dict[int, tuple[int, float, float]] = {}
    for piece, _, _, ext, _, _ in order:
        w, d = float(ext[0]), float(ext[1])
        shelf = next((s for s in shelves if s.x + w <= inner_w + 1e-9 and d <= s.height + 1e-9), None)
        if shelf is None:
            plate_index = next((i for i, top in enumerate(plate_top) if top is not None and top + d <= inner_d + 1e-9),
                               None)
            if plate_index is None:
                plate_top.append(0.0)
                plate_index = len(plate_top) - 1
            shelf = _Shelf(plate=plate_index, y=plate_top[plate_index], height=d, x=0.0)
            plate_top[plate_index] = shelf.y + d + gap
            shelves.append(shelf)
        spots[piece] = (shelf.plate, shelf.x, shelf.y)
        shelf.x += w + gap
    for piece, *_, alone in prepared:
        if alone:
            plate_top.append(None)
            spots[piece] = (len(plate_top) - 1, 0.0, 0.0)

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
        _, rot, mins, ext, cost, _ = by_piece[piece]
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
                contact=cost.contact,
                support=cost.support,
            )
        )
    return PlateLayout(placements=tuple(placements), plate_size=(width, depth), gap=float(gap),
                       margin=float(margin), warnings=tuple(warnings))


def layout_summary(layout: PlateLayout, files: list[str] | None = None) -> dict:
    """The JSON-able digest of a layout for the summary and report.

    Keys: ``plate`` [w, d], ``margin``, ``gap``, ``plates`` (count), ``files`` (plate file names, when given),
    ``warnings`` and ``pieces``: per piece ``id``, ``plate`` (1-based), ``height`` mm, ``support`` mm^2,
    ``contact`` mm^2, ``footprint`` [w, d] mm.
    """
    return {
        "plate": [layout.plate_size[0], layout.plate_size[1]],
        "margin": layout.margin,
        "gap": layout.gap,
        "plates": layout.plate_count,
        "files": list(files or []),
        "warnings": list(layout.warnings),
        "pieces": [{"id": p.piece, "plate": p.plate + 1, "height": round(p.height, 3), "support": round(p.support, 2),
                    "contact": round(p.contact, 2), "footprint": [round(v, 3) for v in p.footprint]}
                   for p in sorted(layout.placements, key=lambda p: p.piece)],
    }
