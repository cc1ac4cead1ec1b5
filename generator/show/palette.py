"""Piece colours shared by every picture, the viewer and the coloured exports.

Two steps, both deterministic:

* :func:`piece_colors` is the palette: ``count`` well-separated colours. The first, the key's, is a
  strong red (pictures also outline and label the key). The first 18 are a fixed list of
  well-separated hues and lightnesses (after Trubetskoy's "20 distinct colours", without white, black,
  grey and beige, which clash with the background, the edge lines and the grey input mesh). Beyond
  that each next colour is the farthest (OKLab distance, a perceptual space) from every colour already
  chosen and from white, black, grey and the edge colour, among a fixed grid of sRGB candidates of
  middle lightness and clear chroma (farthest-point sampling). So the palette stays spread for any
  count: its closest pair is about 0.07 in OKLab (about three just-noticeable differences) at 18
  colours and stays about that up to 100, where stepping hues by the golden angle fell to 0.02.
* :func:`assign_colors` gives each piece one palette colour (a bijection, the key keeps the red) so
  that face-neighbours are far apart: pieces in contact are what the eye must tell apart. It is a
  bottleneck assignment on the contact graph. First a DSatur-style greedy pass: repeatedly the piece
  with the most coloured neighbours (then the most neighbours, then the lowest id) takes the unused
  colour farthest from its coloured neighbours' colours. Then swaps improve it: the cost is
  ``sum over contacts of (D0 / distance)**8``, a smooth stand-in for the closest pair (one close pair
  outweighs many far ones); each step tries every swap of a piece of the 12 closest contacts with any
  other piece and applies the best one that lowers the cost, until none does (each step is O(K), with
  the per-piece contact costs kept up to date). On random 3D partitions of 40 to 500 pieces (mean
  degree 7 to 10) the closest neighbour pair is 0.19 to 0.21 in OKLab (CIEDE2000 16 to 20), against
  0.07 to 0.11 (CIEDE2000 8 to 11) for colours in piece order; 500 pieces take about a second. networkx's ``greedy_color`` solves a
  different problem (fewest colour classes) and is not used; the graph is small (K nodes), so plain
  numpy serves. Lab values are rounded to 1e-9 before use, so the choice does not depend on the last
  bits of a platform's cube root.

:func:`puzzle_colors` is what the pipeline computes once per puzzle and hands, as plain data, to every
exporter, the pictures and the viewer.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np

#: The fixed part of the palette as sRGB hex; index 0 is the key.
BASE_HEX: tuple[str, ...] = (
    "#e6194b",  # red (key)
    "#4363d8",  # blue
    "#ffe119",  # yellow
    "#3cb44b",  # green
    "#f58231",  # orange
    "#911eb4",  # purple
    "#42d4f4",  # cyan
    "#f032e6",  # magenta
    "#bfef45",  # lime
    "#469990",  # teal
    "#9a6324",  # brown
    "#fabed4",  # pink
    "#000075",  # navy
    "#808000",  # olive
    "#dcbeff",  # lavender
    "#800000",  # maroon
    "#aaffc3",  # mint
    "#ffd8b1",  # apricot
)

#: Colour of the key's outline and label in pictures (near black, distinct from every piece).
KEY_MARK = (0.05, 0.05, 0.05)
#: Neutral grey for the input mesh and other non-piece geometry.
NEUTRAL = (0.72, 0.72, 0.74)


def hex_to_rgb(value: str) -> tuple[float, float, float]:
    """``"#rrggbb"`` -> floats in [0, 1]."""
    value = value.lstrip("#")
    return tuple(int(value[i : i + 2], 16) / 255.0 for i in (0, 2, 4))  # type: ignore[return-value]


def rgb_to_hex(rgb: tuple[float, float, float]) -> str:
    """Floats in [0, 1] -> ``"#rrggbb"``."""
    return "#" + "".join(f"{int(round(min(max(c, 0.0), 1.0) * 255)):02x}" for c in rgb)


def oklab_distance(c1: tuple[float, float, float], c2: tuple[float, float, float]) -> float:
    """Perceptual distance between two sRGB colours (about 0.02 is a just-noticeable difference)."""
    lab = _oklab_many(np.array([c1, c2], dtype=np.float64))
    return float(np.linalg.norm(lab[0] - lab[1]))


def piece_colors(count: int) -> list[tuple[float, float, float]]:
    """``count`` distinct RGB colours (floats in [0, 1]); element 0 is the key's colour.

    The same ``count`` always gives the same list, and a longer list starts with the shorter one,
    so a piece keeps its colour whatever the piece count.
    """
    if count < 0:
        raise ValueError("count must be >= 0")
    return list(_palette(count))


#: Colours no piece colour may come close to: the white background, the near-black key outline and
#: edge lines, the grey input mesh.
_AVOID = ((1.0, 1.0, 1.0), (0.0, 0.0, 0.0), KEY_MARK, (0.12, 0.12, 0.14), NEUTRAL)
#: Candidates beyond BASE_HEX: an sRGB grid of this many steps per channel, kept when the OKLab
#: lightness and chroma lie in these bounds (not washed out against white, not black, not grey).
_GRID_STEPS = 18
_LIGHTNESS = (0.40, 0.90)
_MIN_CHROMA = 0.07


#: Linear sRGB -> LMS and cube-rooted LMS -> OKLab (Ottosson).
_M1 = np.array([[0.4122214708, 0.5363325363, 0.0514459929],
                [0.2119034982, 0.6806995451, 0.1073969566],
                [0.0883024619, 0.2817188376, 0.6299787005]])
_M2 = np.array([[0.2104542553, 0.7936177850, -0.0040720468],
                [1.9779984951, -2.4285922050, 0.4505937099],
                [0.0259040371, 0.7827717662, -0.8086757660]])


def _oklab_many(rgb: np.ndarray) -> np.ndarray:
    """(n, 3) gamma-encoded sRGB in [0, 1] -> (n, 3) OKLab, rounded to 1e-9 (platform-independent)."""
    rgb = np.asarray(rgb, dtype=np.float64).reshape(-1, 3)
    lin = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    lms = np.cbrt(lin @ _M1.T)
    return np.round(lms @ _M2.T, 9)


@lru_cache(maxsize=1)
def _candidates() -> tuple[np.ndarray, np.ndarray]:
    """The farthest-point candidates: (n, 3) sRGB and their (n, 3) OKLab."""
    steps = np.arange(_GRID_STEPS) / (_GRID_STEPS - 1)
    rgb = np.stack(np.meshgrid(steps, steps, steps, indexing="ij"), axis=-1).reshape(-1, 3)
    lab = _oklab_many(rgb)
    chroma = np.hypot(lab[:, 1], lab[:, 2])
    keep = (lab[:, 0] >= _LIGHTNESS[0]) & (lab[:, 0] <= _LIGHTNESS[1]) & (chroma >= _MIN_CHROMA)
    return rgb[keep], lab[keep]


@lru_cache(maxsize=16)
def _palette(count: int) -> tuple[tuple[float, float, float], ...]:
    colors = [hex_to_rgb(h) for h in BASE_HEX[:count]]
    if count <= len(BASE_HEX):
        return tuple(colors)
    rgb, lab = _candidates()
    taken = _oklab_many(np.array(colors + list(_AVOID)))
    nearest = np.min(np.linalg.norm(lab[:, None, :] - taken[None, :, :], axis=2), axis=1)
    while len(colors) < count:
        best = int(np.argmax(nearest))  # the first of equals: deterministic
        colors.append(tuple(float(c) for c in rgb[best]))
        nearest = np.minimum(nearest, np.linalg.norm(lab - lab[best], axis=1))
    return tuple(colors)


def rgb_uint8(colors: Sequence[tuple[float, float, float]]) -> np.ndarray:
    """RGB floats in [0, 1] as an ``(n, 3)`` uint8 array (for images, PLY/3MF colours)."""
    return np.array([[int(round(c * 255)) for c in rgb] for rgb in colors], dtype=np.uint8).reshape(-1, 3)


def piece_colors_uint8(count: int) -> np.ndarray:
    """The palette as an ``(count, 3)`` uint8 array (for images, PLY/3MF colours)."""
    return rgb_uint8(piece_colors(count))


#: Piece colours as plain data: element ``n - 1`` is piece ``n``'s RGB (floats in [0, 1]).
PieceColors = tuple[tuple[float, float, float], ...]
#: Scale of the assignment's cost ``(D0 / distance)**8`` (OKLab units; only its ratio to distances matters
#: for the order of costs, it keeps the numbers near 1).
_COST_SCALE = 0.1
_COST_POWER = 8
#: Swaps are tried for the pieces of this many closest contacts (each against every piece), so a step costs
#: O(K) per such piece rather than O(K^2) for all pairs.
_WORST_CONTACTS = 12


def contact_pairs(labels: np.ndarray) -> np.ndarray:
    """The face-neighbour pairs of a label grid: ``(n, 2)`` int64 rows ``(a, b)``, ``0 < a < b``, sorted,
    each once: pieces ``a`` and ``b`` share at least one voxel face. Label 0 (empty) touches nothing."""
    labels = np.asarray(labels)
    found = [np.zeros((0, 2), dtype=np.int64)]
    for axis in range(labels.ndim):
        grid = np.moveaxis(labels, axis, 0)
        lo, hi = grid[:-1].ravel(), grid[1:].ravel()
        touch = (lo != hi) & (lo > 0) & (hi > 0)
        found.append(np.stack([np.minimum(lo[touch], hi[touch]), np.maximum(lo[touch], hi[touch])], axis=1))
    pairs = np.concatenate(found).astype(np.int64)
    return np.unique(pairs, axis=0) if len(pairs) else pairs


def assign_colors(count: int, pairs: np.ndarray | Sequence[tuple[int, int]], key: int = 1) -> PieceColors:
    """One palette colour per piece 1..``count`` (each colour once) with face-neighbours far apart.

    Parameters
    ----------
    count : int
        Number of pieces K; the palette is ``piece_colors(count)``.
    pairs : (n, 2) ints
        Pieces in contact (ids in 1..count), as from :func:`contact_pairs`; order and repeats do not matter.
    key : int
        The key, which always gets the palette's first colour (the red).

    Returns
    -------
    tuple of (r, g, b)
        Element ``n - 1`` is piece ``n``'s colour. The same arguments always give the same colours.

    Raises
    ------
    ValueError
        For a negative count, a key outside 1..count, or a pair naming a piece outside 1..count.

    The method (greedy, then improving swaps) is described in the module docstring.
    """
    if count < 0:
        raise ValueError("count must be >= 0")
    if count == 0:
        return ()
    if not 1 <= key <= count:
        raise ValueError(f"key {key} is not a piece of 1..{count}")
    edges = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(edges) and (edges.min() < 1 or edges.max() > count):
        raise ValueError(f"a contact names a piece outside 1..{count}")
    edges = edges[edges[:, 0] != edges[:, 1]] - 1
    edges = np.unique(np.sort(edges, axis=1), axis=0) if len(edges) else edges
    palette = piece_colors(count)
    lab = _oklab_many(np.array(palette))
    distance = np.linalg.norm(lab[:, None, :] - lab[None, :, :], axis=2)
    adjacent = np.zeros((count, count), dtype=bool)
    adjacent[edges[:, 0], edges[:, 1]] = adjacent[edges[:, 1], edges[:, 0]] = True
    colour = _greedy(distance, adjacent, key - 1)
    colour = _improve(distance, adjacent, edges, colour, key - 1)
    return tuple(palette[c] for c in colour)


def _greedy(distance: np.ndarray, adjacent: np.ndarray, key: int) -> np.ndarray:
    """DSatur-style first assignment: piece index -> palette index (the key gets 0)."""
    count = len(distance)
    colour = np.full(count, -1, dtype=np.int64)
    colour[key] = 0
    free = np.ones(count, dtype=bool)
    free[0] = False
    degree = adjacent.sum(axis=1)
    saturation = adjacent[key].astype(np.int64)  # coloured neighbours of each piece
    for _ in range(count - 1):
        open_ = colour < 0
        # most coloured neighbours, then most neighbours, then lowest id (lexsort: last key is primary)
        order = np.lexsort((np.arange(count), -degree, -saturation))
        piece = int(next(p for p in order if open_[p]))
        near = colour[adjacent[piece] & ~open_]
        choices = np.flatnonzero(free)
        if len(near):
            gap = distance[np.ix_(choices, near)].min(axis=1)
            pick = int(choices[int(np.argmax(gap))])  # the first of equals: the lowest palette index
        else:
            pick = int(choices[0])
        colour[piece] = pick
        free[pick] = False
        saturation += adjacent[piece]
    return colour


def _improve(distance: np.ndarray, adjacent: np.ndarray, edges: np.ndarray, colour: np.ndarray,
             key: int) -> np.ndarray:
    """Apply the best colour swap between a piece of the closest contacts and any other piece (never the
    key) while one lowers the cost; see the module docstring."""
    count = len(distance)
    if count < 3 or not len(edges):
        return colour
    cost = np.zeros_like(distance)
    off = ~np.eye(count, dtype=bool)
    cost[off] = (_COST_SCALE / distance[off]) ** _COST_POWER  # the diagonal (a colour with itself) stays 0
    movable = np.ones(count, dtype=bool)
    movable[key] = False
    neighbours = [np.flatnonzero(row) for row in adjacent]
    # load[p, c]: the cost of piece p's contacts if p had colour c (the others keep theirs); kept up to date
    # after each swap, in a fixed order of operations, so the same input gives the same bits
    load = np.zeros((count, count))
    for p in range(count):
        if len(neighbours[p]):
            load[p] = cost[colour[neighbours[p]]].sum(axis=0)
    for _ in range(8 * count):
        closest = np.argsort(distance[colour[edges[:, 0]], colour[edges[:, 1]]], kind="stable")[:_WORST_CONTACTS]
        rows = np.unique(edges[closest])
        rows = rows[movable[rows]]
        if not len(rows):
            break
        mine = load[np.arange(count), colour]
        # gain[i, b]: the change of the total cost when rows[i] and b swap colours. A swap of neighbours
        # keeps their shared contact's cost, which the two loads counted as 0 (a colour against itself)
        # after the swap and twice before it; it is added back.
        gain = (load[rows][:, colour] + load[:, colour[rows]].T - mine[rows][:, None] - mine[None, :]
                + 2 * adjacent[rows] * cost[colour[rows]][:, colour])
        gain[:, ~movable] = 0.0
        gain[np.arange(len(rows)), rows] = 0.0
        best = int(np.argmin(gain))
        if gain.flat[best] >= -1e-9 * max(1.0, float(mine.sum())):
            break
        a, b = int(rows[best // count]), best % count
        for piece, old, new in ((a, colour[a], colour[b]), (b, colour[b], colour[a])):
            load[neighbours[piece]] += cost[new] - cost[old]
        colour[a], colour[b] = colour[b], colour[a]
    return colour


def puzzle_colors(labels: np.ndarray, key: int = 1) -> PieceColors:
    """The colours of a puzzle's pieces, from its label grid (0 empty, 1..K pieces) and its key: the
    one colouring every output uses (:func:`assign_colors` on :func:`contact_pairs`)."""
    count = int(np.max(labels)) if np.size(labels) else 0
    return assign_colors(count, contact_pairs(labels), key)
