"""Even out the piece sizes of a recursive interlocking puzzle by moving single voxels between pieces.

The growth search (:mod:`interlock.core.partition`) plans a large last piece (about a ninth of the
volume) because a big, solid final remainder keeps its last stages feasible, and pieces grown in thin places
can stay small. Once the puzzle is found neither is needed any more: :func:`rebalance` moves boundary voxels
from a piece to an adjacent *earlier* piece (one that leaves before it) whenever the donor is at least two
voxels bigger, keeping every condition the growth search itself relies on, until no such move is left.

Why a move keeps the puzzle valid
---------------------------------
Stage i (piece B = P_i leaving along d_i, the previous piece A = P_{i-1}, the rest C = R_i = P_{i+1} u ...
u P_K) is sound when (see :mod:`interlock.core.partition`): (r) no voxel of C lies on a ray from B along d_i;
(c) for every e != d_i some voxel of B has its e-neighbour in C; (a) some voxel of B has its d_i-neighbour
in A; (b) some voxel of A has its d_i-neighbour in C; and B and C are 6-connected. Moving voxel v from
P_m to P_j (j < m) changes only:

* stage j, where B gains v and C loses it: (r) is checked on v's ray (every other ray only lost an
  obstacle); (c), (a), (b) can only lose the voxel pairs that contain v;
* stages j < i < m, where C loses v, and stages m and m + 1, where B, respectively A, loses v: again only
  pairs that contain v change, and rays only lose obstacles;
* connectivity: P_j u {v} is connected since v touches P_j; P_m - {v} and every R_i - {v} (j <= i < m)
  are tested (the face neighbours of v stay connected inside its 3x3x3 block, or a bounded search joins
  them).

So the module keeps, for every stage, the number of voxel pairs witnessing (c) per direction, (a) and (b),
updates them from the at most 12 pairs through v, and refuses a move that would take any of them to zero.
A puzzle whose counts are not all positive at the start (one from the exact solver, which states the
definitions instead of these sufficient conditions) is left unchanged. Each move lowers the sum of squared
piece sizes by at least 2, so the process ends; it is deterministic (fixed scan order, no randomness).
The independent checker (:mod:`interlock.core.verify`) still verifies every written puzzle.
"""

from __future__ import annotations

from collections import deque

import numpy as np

#: A search through a remainder to rejoin the neighbours of a moved voxel visits at most this many voxels.
CONNECT_BUDGET = 12
#: A move is made only when the donor is bigger than the receiver by at least this share of the mean
#: size (and by 2 voxels): sizes end within about this share of each other, with far fewer moves.
TOLERANCE = 0.2
#: At most this many sweeps over the piece boundaries (each sweep moves about one layer of voxels).
MAX_SWEEPS = 60

_FACES = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
_AROUND = tuple((a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0))
_POSITION = {cell: n for n, cell in enumerate(_AROUND)}
_AROUND_LINKS = tuple(
    tuple(_POSITION[(a + da, b + db, c + dc)] for da, db, dc in _FACES if (a + da, b + db, c + dc) in _POSITION)
    for a, b, c in _AROUND)
_AROUND_FACES = tuple(_POSITION[f] for f in _FACES)
_LOCAL: dict[tuple[bool, ...], bool] = {}


def _local_ok(rest: tuple[bool, ...]) -> bool:
    """Are the face cells present in ``rest`` (the 26 cells around a voxel) face-connected among the 26?"""
    cached = _LOCAL.get(rest)
    if cached is not None:
        return cached
    faces = [n for n in _AROUND_FACES if rest[n]]
    ok = True
    if len(faces) > 1:
        reached = {faces[0]}
        stack = [faces[0]]
        while stack:
            n = stack.pop()
            for m in _AROUND_LINKS[n]:
                if rest[m] and m not in reached:
                    reached.add(m)
                    stack.append(m)
        ok = all(f in reached for f in faces)
    if len(_LOCAL) > 200_000:
        _LOCAL.clear()
    _LOCAL[rest] = ok
    return ok


class _Balancer:
    def __init__(self, labels: np.ndarray, directions: list[int]):
        self.shape = labels.shape
        sy, sz = self.shape[1], self.shape[2]
        self.offsets = tuple(a * sy * sz + b * sz + c for a, b, c in _FACES)
        self.around = tuple(a * sy * sz + b * sz + c for a, b, c in _AROUND)
        self.labels = labels.ravel().tolist()
        self.count = len(directions) + 1
        # dirs[i] is the direction index of piece i (1-based); the last piece has none.
        self.dirs = [-1] + list(directions) + [-1]
        self.sizes = np.bincount(labels.ravel(), minlength=self.count + 1).tolist()
        self.counts: dict[tuple, int] = {}
        self.gap = max(2, int(np.ceil(TOLERANCE * sum(self.sizes[1:]) / self.count)))
        # Count every witnessing pair (x, x + e) once (vectorised form of _keys).
        flat = labels.ravel().astype(np.int64)
        dirs = np.asarray(self.dirs + [-1], dtype=np.int64)
        last = self.count
        x = np.flatnonzero(flat)
        lx = flat[x]
        for e, o in enumerate(self.offsets):
            ly = flat[x + o]
            filled = ly > 0
            own = dirs[lx]
            c = filled & (lx < last) & (own != e) & (ly > lx)
            a = filled & (lx >= 2) & (lx < last) & (own == e) & (ly == lx - 1)
            b = filled & (lx + 1 <= last - 1) & (dirs[lx + 1] == e) & (ly > lx + 1)
            for i, n in zip(*np.unique(lx[c], return_counts=True)):
                self.counts[("c", int(i), e)] = int(n)
            for i, n in zip(*np.unique(lx[a], return_counts=True)):
                self.counts[("a", int(i))] = self.counts.get(("a", int(i)), 0) + int(n)
            for i, n in zip(*np.unique(lx[b] + 1, return_counts=True)):
                self.counts[("b", int(i))] = self.counts.get(("b", int(i)), 0) + int(n)

    def _keys(self, lx: int, ly: int, e: int) -> list[tuple]:
        """The counters that the pair (x, y = x + e) with labels (lx, ly) contributes to."""
        keys = []
        last = self.count
        if lx < last:
            d = self.dirs[lx]
            if e != d and ly > lx:
                keys.append(("c", lx, e))
            if lx >= 2 and e == d and ly == lx - 1:
                keys.append(("a", lx))
        i = lx + 1
        if i <= last - 1 and e == self.dirs[i] and ly > i:
            keys.append(("b", i))
        return keys

    def required(self) -> list[tuple]:
        keys = []
        for i in range(1, self.count):
            keys += [("c", i, e) for e in range(6) if e != self.dirs[i]]
            if i >= 2:
                keys += [("a", i), ("b", i)]
        return keys

    def sound(self) -> bool:
        return all(self.counts.get(k, 0) > 0 for k in self.required())

    # -- one move ---------------------------------------------------------------------------------------
    def _ray_free(self, v: int, j: int) -> bool:
        """No voxel of a piece after j on the ray from v along d_j (the grid is padded, so the walk ends
        at the border)."""
        d = self.dirs[j]
        step = self.offsets[d]
        axis, sign = d // 2, (1 if d % 2 == 0 else -1)
        position = np.unravel_index(v, self.shape)[axis]
        steps = (self.shape[axis] - 1 - position) if sign > 0 else position
        lab = self.labels
        u = v
        for _ in range(steps):
            u += step
            if lab[u] > j:
                return False
        return True

    def _connected_without(self, v: int, around: list[int], low: int, high: int) -> bool:
        """Do the face neighbours of v with a label in [low, high] stay face-connected once v is gone?
        ``around`` holds the labels of the 26 cells around v."""
        rest = tuple(low <= lb <= high for lb in around)
        if _local_ok(rest):
            return True
        lab = self.labels
        targets = {v + o for o in self.offsets if low <= lab[v + o] <= high}
        start = targets.pop()
        seen = {v, start}
        queue = deque([start])
        budget = CONNECT_BUDGET
        while queue and budget > 0:
            u = queue.popleft()
            budget -= 1
            for o in self.offsets:
                w = u + o
                if w in seen or not low <= lab[w] <= high:
                    continue
                if w in targets:
                    targets.discard(w)
                    if not targets:
                        return True
                seen.add(w)
                queue.append(w)
        return False

    def try_move(self, v: int, j: int) -> bool:
        lab = self.labels
        m = lab[v]
        if not 1 <= j < m or self.sizes[m] - self.sizes[j] < self.gap:
            return False
        # v must touch P_j (a label read when the sweep was planned may have changed since).
        if not any(lab[v + o] == j for o in self.offsets):
            return False
        if not self._ray_free(v, j):
            return False
        delta: dict[tuple, int] = {}
        for e, o in enumerate(self.offsets):
            ly = lab[v + o]
            if ly:
                for key in self._keys(m, ly, e):
                    delta[key] = delta.get(key, 0) - 1
                for key in self._keys(j, ly, e):
                    delta[key] = delta.get(key, 0) + 1
            lx = lab[v - o]
            if lx:
                for key in self._keys(lx, m, e):
                    delta[key] = delta.get(key, 0) - 1
                for key in self._keys(lx, j, e):
                    delta[key] = delta.get(key, 0) + 1
        counts = self.counts
        for key, change in delta.items():
            if change < 0 and counts.get(key, 0) + change <= 0:
                return False
        # P_m - v, and every remainder R_i - v for j <= i < m (the neighbourhood pattern of R_i changes
        # only where i passes a label found around v).
        around = [lab[v + o] for o in self.around]
        if not self._connected_without(v, around, m, m):
            return False
        last = self.count
        for i in sorted({j} | {lb for lb in around if j < lb < m}):
            if not self._connected_without(v, around, i + 1, last):
                return False
        for key, change in delta.items():
            counts[key] = counts.get(key, 0) + change
        lab[v] = j
        self.sizes[m] -= 1
        self.sizes[j] += 1
        return True

    def sweep(self) -> int:
        """One pass over the boundary voxels, largest size difference first; returns the moves made."""
        flat = np.asarray(self.labels, dtype=np.int32)
        sizes = np.asarray(self.sizes)
        candidates = []
        for o in self.offsets:
            x = np.flatnonzero(flat)
            y = x + o
            ly = flat[y]
            keep = (ly > 0) & (ly < flat[x])
            x, ly = x[keep], ly[keep]
            gap = sizes[flat[x]] - sizes[ly]
            keep = gap >= self.gap
            candidates.append(np.stack([-gap[keep], x[keep], ly[keep]], axis=1))
        if not candidates:
            return 0
        # np.unique sorts the rows: largest gap first, then voxel, then receiver; a voxel touching its
        # receiver on several faces is tried once.
        table = np.unique(np.concatenate(candidates), axis=0)
        moved = 0
        for _, v, j in table.tolist():
            if self.try_move(v, j):
                moved += 1
        return moved


def rebalance(labels: np.ndarray, directions: list[int]) -> tuple[np.ndarray, int]:
    """Move voxels to earlier adjacent pieces while that evens the sizes and keeps the puzzle sound.

    Parameters
    ----------
    labels : (X, Y, Z) int array
        Piece ids 1..K (0 empty), with at least one empty cell on every side (a padded grid).
    directions : list of int
        Direction index (order of :data:`interlock.puzzle.DIRECTION_NAMES`) of pieces 1..K-1.

    Returns
    -------
    (labels, moves)
        The new labels (a new array; the input is not changed) and the number of voxels moved. A puzzle
        that does not meet the local conditions of the module docstring is returned unchanged with 0.
    """
    balancer = _Balancer(np.asarray(labels, dtype=np.int32), list(directions))
    if balancer.count < 3 or not balancer.sound():
        return np.array(labels, copy=True), 0
    total = 0
    for _ in range(MAX_SWEEPS):
        moved = balancer.sweep()
        total += moved
        if moved == 0:
            break
    return np.asarray(balancer.labels, dtype=np.int32).reshape(balancer.shape), total
