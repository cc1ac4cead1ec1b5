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


def voronoi_labels(size: int, count: int, seed: int, notch: bool = False) -> np.ndarray:
    """A ``size``^3 grid cut into ``count`` connected pieces (labels 1..count), deterministic for ``seed``.

    ``notch`` leaves out the block's eighth at high x, low y, high z (the corner facing the pictures' camera),
    so pieces hide parts of others.
    """
    rng = np.random.default_rng(seed)
    cells = np.indices((size, size, size)).reshape(3, -1).T
    half = size // 2
    if notch:
        cells = cells[~((cells[:, 0] >= half) & (cells[:, 1] < half) & (cells[:, 2] >= half))]
    seeds = cells[rng.choice(len(cells), size=count, replace=False)]
    nearest = np.argmin(((cells[:, None, :] - seeds[None, :, :]) ** 2).sum(axis=2), axis=1)
    labels = np.zeros((size, size, size), dtype=np.int32)
    labels[tuple(cells.T)] = nearest + 1
    solid = labels > 0
    for _ in range(10):  # a discrete Voronoi cell may have stray cells (ties): they join a neighbour
        stray = np.zeros(labels.shape, dtype=bool)
        for piece in range(1, count + 1):
            parts, n = ndimage.label(labels == piece)
            if n > 1:
                biggest = 1 + int(np.argmax(np.bincount(parts.ravel())[1:]))
                stray |= (parts > 0) & (parts != biggest)
        if not stray.any():
            return labels
        labels[stray] = 0
        index = ndimage.distance_transform_edt(labels == 0, return_distances=False, return_indices=True)
        labels = np.where(solid, labels[tuple(index)], 0)
    raise AssertionError("the partition stays disconnected; pick another seed")


def voronoi_puzzle(size: int, count: int, seed: int, pitch: float = 4.0, notch: bool = False) -> Puzzle:
    """:func:`voronoi_labels` as a Puzzle with a made-up disassembly (piece n leaves n-th, the last stays)."""
    labels = voronoi_labels(size, count, seed, notch)
    steps = tuple(DisassemblyStep(p, DIRECTION_NAMES[(p - 1) % 6]) for p in range(1, count))
    return Puzzle(labels=labels, pitch=pitch, origin=np.array([-size * pitch / 2, -size * pitch / 2, 0.0]),
                  disassembly=steps)
