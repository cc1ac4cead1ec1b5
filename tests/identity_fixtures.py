"""Test helpers for piece identity (colours, tags, labels): a block cut into many compact pieces.

The pieces are the cells nearest each of K random seed cells (a discrete Voronoi partition), so the contact
graph looks like a real puzzle's (each piece touches about 7 to 10 others). It is not an interlocking
puzzle: the disassembly is a made-up removal order (directions cycle through the six axes), which is all the
colouring, the pictures and the viewer read.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from interlock.puzzle import DIRECTION_NAMES, DisassemblyStep, Puzzle


def voronoi_labels(size: int, count: int, seed: int) -> np.ndarray:
    """A ``size``^3 grid cut into ``count`` connected pieces (labels 1..count), deterministic for ``seed``."""
    rng = np.random.default_rng(seed)
    cells = np.indices((size, size, size)).reshape(3, -1).T
    seeds = cells[rng.choice(len(cells), size=count, replace=False)]
    nearest = np.argmin(((cells[:, None, :] - seeds[None, :, :]) ** 2).sum(axis=2), axis=1)
    labels = (nearest + 1).reshape(size, size, size).astype(np.int32)
    for piece in range(1, count + 1):  # a discrete Voronoi cell is one piece (no stray cells)
        assert ndimage.label(labels == piece)[1] == 1, f"piece {piece} is not connected; pick another seed"
    return labels


def voronoi_puzzle(size: int, count: int, seed: int, pitch: float = 4.0) -> Puzzle:
    """:func:`voronoi_labels` as a Puzzle with a made-up disassembly (piece n leaves n-th, the last stays)."""
    labels = voronoi_labels(size, count, seed)
    steps = tuple(DisassemblyStep(p, DIRECTION_NAMES[(p - 1) % 6]) for p in range(1, count))
    return Puzzle(labels=labels, pitch=pitch, origin=np.array([-size * pitch / 2, -size * pitch / 2, 0.0]),
                  disassembly=steps)
