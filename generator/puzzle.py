"""Plain data shared by the stages: the voxel grid, the puzzle, and the six slide directions.

Data flows one way: ``load`` -> ``voxelize`` (VoxelGrid) -> ``partition`` (Puzzle) -> ``verify`` /
``solids`` / ``export`` / ``render``. Every stage takes and returns these types and nothing else.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from .directions import DIRECTION_NAMES, DIRECTION_VECTORS, DIRECTIONS, Direction  # noqa: F401 - re-exported

#: The most cells a grid may have (voxelizer and puzzle.json reader alike).
MAX_CELLS = 2**24
#: Smooth puzzles: a cell owned by no piece counts as holding model material (and the pieces around it are
#: eroded against it as against another piece) when the model fills more than this share of it.
MATERIAL_SHARE = 1e-6


def diagonal_flank_cells(labels: np.ndarray) -> np.ndarray:
    """Smooth puzzles: the unowned cells (label 0) that flank an edge or corner contact of two different pieces.

    Two cells ``a`` (piece P) and ``b`` (piece Q != P) that differ by one in two or three coordinates meet only
    along an edge or at a corner; the cells of the box they span, other than ``a`` and ``b``, are its flanks.
    Eroding P and Q against each other's grown boxes keeps them ``clearance`` apart in the max-norm only, so
    where a flank is owned by no piece and the model's surface is kept, the two printed pieces come within
    sqrt(2)·clearance of each other. The smooth pieces are therefore also eroded against these flanks (as
    against a dropped cell), which keeps 2·clearance there; it only removes material, never blocking cells.

    Parameters
    ----------
    labels
        (X, Y, Z) int array, 0 for no piece.

    Returns
    -------
    numpy.ndarray
        (X, Y, Z) bool mask of the flank cells.
    """
    labels = np.asarray(labels)
    shape = labels.shape
    padded = np.pad(labels, 1)
    out = np.zeros(shape, dtype=bool)

    def window(offset) -> np.ndarray:
        return padded[tuple(slice(1 + o, 1 + o + n) for o, n in zip(offset, shape))]

    for d in itertools.product((-1, 0, 1), repeat=3):
        if sum(v != 0 for v in d) < 2 or d < (0, 0, 0):
            continue  # each diagonal pair once (d and -d span the same box)
        a = labels
        b = window(d)
        contact = (a > 0) & (b > 0) & (a != b)
        if not contact.any():
            continue
        cells = np.argwhere(contact)
        for flank in itertools.product(*[(0, v) if v else (0,) for v in d]):
            if flank == (0, 0, 0) or flank == d:
                continue
            f = cells + np.asarray(flank)
            inside = np.all((f >= 0) & (f < np.asarray(shape)), axis=1)
            f = f[inside]
            free = labels[tuple(f.T)] == 0
            out[tuple(f[free].T)] = True
    return out


# the axis table lives in interlock.directions (numpy-free, so the command line's parser can name it)
_BY_NAME = {d.name: d for d in DIRECTIONS}


def direction(name: str) -> Direction:
    """The :class:`Direction` called ``name`` (``KeyError`` for anything else)."""
    return _BY_NAME[name]


def direction_vector(name: str) -> np.ndarray:
    """The unit integer vector of a direction name such as ``"+z"``."""
    return np.array(DIRECTION_VECTORS[name], dtype=np.int64)


def opposite(name: str) -> str:
    """``"+x"`` -> ``"-x"`` and so on."""
    d = _BY_NAME[name]
    return DIRECTIONS[DIRECTIONS.index(d) ^ 1].name


def piece_stem(piece: int, piece_count: int) -> str:
    """``piece-07`` for piece 7: two digits, more when there are 100 or more pieces, so names sort in order."""
    width = max(2, len(str(int(piece_count))))
    return f"piece-{int(piece):0{width}d}"


def piece_label(piece: int, piece_count: int, key: int = 1) -> str:
    """The display name of a piece in CAD and print files: ``piece-01 (key)`` for the key, ``piece-02`` else."""
    stem = piece_stem(piece, piece_count)
    return f"{stem} (key)" if piece == key else stem


def piece_filename(piece: int, piece_count: int, ext: str) -> str:
    """The file name of one piece, e.g. ``piece_filename(3, 12, "stl") == "piece-03.stl"``."""
    return f"{piece_stem(piece, piece_count)}.{ext.lstrip('.')}"


@dataclass(frozen=True)
class VoxelGrid:
    """A regular grid of cubes. Cell (i, j, k) spans ``origin + pitch * [i, i+1] x [j, j+1] x [k, k+1]``.

    ``filled`` is a boolean array of shape ``(nx, ny, nz)``; it holds one 6-connected solid with no
    enclosed cavities (the voxelizer guarantees this).
    """

    filled: np.ndarray
    pitch: float
    origin: np.ndarray
    mesh_volume: float = 0.0
    #: What the voxelizer did that the user should know (largest component kept, cavities filled, ...).
    notes: tuple[str, ...] = ()

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(s) for s in self.filled.shape)  # type: ignore[return-value]

    @property
    def count(self) -> int:
        """Number of filled cells."""
        return int(self.filled.sum())

    @property
    def volume(self) -> float:
        """Volume of the filled cells in mm^3."""
        return self.count * self.pitch**3


@dataclass(frozen=True)
class DisassemblyStep:
    """One straight slide to infinity: ``piece`` leaves along ``direction`` (e.g. ``"+z"``)."""

    piece: int
    direction: str


@dataclass(frozen=True)
class Puzzle:
    """A voxel puzzle: a label per cell and the order in which the pieces slide out.

    ``labels`` has the grid's shape; 0 is empty, 1..K is the piece id. Pieces are numbered in removal
    order: piece 1 is the key, piece K is the last one, which stays. ``disassembly`` holds K-1 steps.
    """

    labels: np.ndarray
    pitch: float
    origin: np.ndarray
    disassembly: tuple[DisassemblyStep, ...]
    seed: int = 0
    stats: dict = field(default_factory=dict, compare=False)

    @property
    def piece_count(self) -> int:
        return int(self.labels.max())

    @property
    def key(self) -> int:
        return self.disassembly[0].piece if self.disassembly else 1

    def piece_voxels(self, piece: int) -> np.ndarray:
        """The (n, 3) integer cell indices of one piece, in C (i, j, k) order."""
        return np.argwhere(self.labels == piece)

    def direction_of(self, piece: int) -> str | None:
        """The slide direction of a piece, or None for the last piece, which stays."""
        for step in self.disassembly:
            if step.piece == piece:
                return step.direction
        return None
