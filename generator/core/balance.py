"""Even out the piece sizes of a recursive interlocking puzzle by moving voxels between pieces: one at a time, as a
column, or as a group with the parts of the piece they hold on.

The growth search (:mod:`interlock.core.partition`) plans a large last piece (about a ninth of the
volume) because a big, solid final remainder keeps its last stages feasible, and pieces grown in thin places
can stay small. Once the puzzle is found neither is needed any more: :func:`rebalance` moves boundary voxels
from a piece to an adjacent *earlier* piece (one that leaves before it), and failing that to an adjacent
later one, whenever the donor is bigger by the margin, keeping every condition the growth search itself
relies on, until no such move is left.
On puzzles of many pieces the last piece is rather a web of one-voxel walls the chain of pieces left behind
(see BENCHMARKS.md, issue 16): many of its voxels can move only as a column or together with the parts of
the web they hold on, and the web's own connectivity shows only in a longer search (DEEP_CONNECT_BUDGET).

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

*Columns.* A boundary voxel v of P_m often cannot move to P_j only because more voxels of P_m lie further
along d_j (the big last piece is a web of such walls). Once single moves are exhausted, v moves together with
that contiguous column of P_m, up to the last voxel of a piece after j on the ray (at most MAX_COLUMN), as
single moves in a row: from the near end, with the ray test skipped (each voxel's ray meets only the column,
which follows it), or else from the far end, with the touch test skipped (the column joins P_j at v). Every
other test runs at each step, a refused step undoes the steps before it, and once the whole column has moved
every ray from it is free (it ended at the last later voxel): the same conditions hold as after single
moves. A column moves only when P_m is bigger than P_j by more than the column, so it too lowers the sum
of squared sizes.

*Forward moves.* Pieces grown late in a thin remainder can stay small, and often their later neighbours have
nothing left to give. Once backward and column moves are exhausted, a voxel v of P_m may also move to a
*later* adjacent piece P_j (m < j) that is smaller by the same margin. Then v stays in place through stages
m .. j - 1 instead of leaving with P_m, so it becomes an obstacle there: no voxel of P_i may lie on the line
behind v along d_i, for m <= i < j (v on a ray from P_i breaks (r) at stage i), and v's own ray along d_j
must meet no piece after j. The witness counters change only through the pairs that contain v, as before.
For connectivity only P_m - v can come apart: every remainder R_i (m <= i < j) gains v next to P_j, and the
others keep or lack v as before.

*Groups.* Most of the web's voxels cannot move alone for another reason: the web is one voxel thin, and
without v it comes apart (on the 25^3 cube at 500 pieces, 511 of the last piece's 855 voxels left by the
other moves were such cut points). Once single, column and forward moves are exhausted, v moves with its
*group*: v, the voxels of P_m further along d_j on rays from the group (which must follow it contiguously),
and the parts of P_m that would come apart from the rest without the group, closed under both rules (at
most MAX_GROUP voxels). The group is connected through v, which touches P_j; every ray from it along d_j
meets only the group and pieces up to j, so once it has moved all its rays are free; and the rest of P_m is
one part (bounded searches). The voxels move one at a time, farthest from v first (each step leaves the
rest of the group joined to v, so P_m is one part after every step), with the remainders and witness
counters tested at every step; a refused step undoes the group. Stage j then holds the same conditions as
after single moves of every voxel of the group. A group moves only when P_m is bigger than P_j by at least
twice the group: the sum of squared sizes falls, and the donor does not end up smaller than the receiver
was (a big group would otherwise leave a new small piece behind).

*Orders.* Where the sweeps stop depends on the order of the moves: every move spends witness pairs and
rays that another move needed. On the grown 25^3 cube at 500 pieces, seed 2, taking every donor largest
size difference first left a last piece of 472 voxels (15.1 times the mean); letting only the last piece
give voxels away until it can give no more, and every piece after that, left 247 (7.9 times). Neither
order is better everywhere (the bunny at 30 voxels and 150 pieces ends at 1.10 times the mean with the
first, 2.02 with the second), so :func:`rebalance` runs both (ORDERS) from the same start, on two processes
for big models, and keeps the result with the fewest pieces under half the mean, then the smallest sum of
squared sizes, then the first in ORDERS: never less even than either order alone.

*Draining walls during the growth.* The growth search leaves walls of its remainder one voxel thin (the strip a
piece leaves between itself and the hole of an older piece beside it) and no later piece takes them again; on
the 25^3 cube at 500 pieces they turned the remainder into a sponge on which the search stalled and re-planned
its last piece bigger eight times, and that last piece (2,884 voxels) was mostly such walls. :func:`drain_walls`
runs the same moves on the partial puzzle [P1, ..., Pk, R_k] the search holds, the remainder R_k standing as its
last piece: only R_k gives voxels away, only those one voxel thin along some axis (with what their columns and
groups bring along), and only to pieces under a size cap. The growth guarantees that the partial puzzle meets
the conditions above, so it still does after the moves, and the search goes on from the smaller R_k: its
conditions for P_{k+1} read only P_k and R_k, and every earlier stage only unions of later pieces.

A puzzle whose counts are not all positive at the start (one from the exact solver, which states the
definitions instead of these sufficient conditions) is left unchanged. Each move lowers the sum of squared
piece sizes by at least 2, so the process ends; it is deterministic (fixed scan order, no randomness).
The independent checker (:mod:`interlock.core.verify`) still verifies every written puzzle.

Cost
----
Each sweep tries the boundary voxels (kept per pair of touching pieces and updated at every move, not
rescanned from the grid) of every donor/receiver pair whose size gap is large enough, in a fixed order. Most
tries are refused, and most refusals repeat in the next sweep, so a refusal is kept together with what it
read: the blocker on the ray, the labels of the voxels around v, the cells a connectivity search visited, the
counter that would reach zero. It is worked out again only once one of those changed (each move stamps its
voxel), so the work follows the moves rather than the grid, and the moves made are exactly those of trying
every candidate afresh. Column and group tries remember nothing (they read many more labels); columns run
only once a sweep of single moves has moved nothing, and groups once forward moves have not moved either.
Connectivity searches stop after CONNECT_BUDGET voxels until nothing moves any more, then the sweeps go on
with DEEP_CONNECT_BUDGET, and only the refusals whose search ran out of budget are worked out again (a search
that ran dry has shown the set comes apart).
"""

from __future__ import annotations

import math
from collections import deque
from functools import partial

import numpy as np

#: A search through a piece or remainder to rejoin the neighbours of a moved voxel visits at most this many
#: voxels (in the first sweeps; see DEEP_CONNECT_BUDGET).
CONNECT_BUDGET = 12
#: Once no move is left under CONNECT_BUDGET, the sweeps go on with searches of up to this many voxels: the
#: refusals whose search ran out of budget (without showing the set comes apart) are tried again. Thin
#: pieces, like the web of walls the big last piece of a long search is, connect only far around.
DEEP_CONNECT_BUDGET = 200
#: A move is made only when the donor is bigger than the receiver by at least this share of the mean
#: size (and by 2 voxels): sizes end within about this share of each other, with far fewer moves.
TOLERANCE = 0.2
#: At most this many sweeps (of any kind) per connectivity budget: only a guard, since every move lowers the
#: sum of squared sizes and the sweeps end by themselves. (The 25^3 cube at 400 pieces takes 74 and 92; a
#: cap of 60 stopped it with its last piece at 381 voxels instead of 277.)
MAX_SWEEPS = 1000
#: A voxel whose move is refused because its own piece lies further on the receiver's ray moves together
#: with that contiguous column of its piece, up to this many voxels.
MAX_COLUMN = 12
#: A voxel whose move its own piece refuses (by lying further on the receiver's ray, or by coming apart without
#: it) moves together with those voxels, when they are at most this many with it.
MAX_GROUP = 32
#: The orders the sweeps run in (see *Orders*): "gap" tries every donor, largest size difference first;
#: "last_first" lets only the last piece give voxels away until it can give no more, then every piece.
#: :func:`rebalance` runs both and keeps the more even result.
ORDERS = ("gap", "last_first")
#: Models of at least this many voxels run the orders on several processes (``rebalance(jobs=...)``); on
#: smaller ones starting a process costs more than the sweeps.
PARALLEL_MIN_VOXELS = 5000

_FACES = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
_AROUND = tuple((a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0))
_POSITION = {cell: n for n, cell in enumerate(_AROUND)}
_AROUND_LINKS = tuple(
    tuple(_POSITION[(a + da, b + db, c + dc)] for da, db, dc in _FACES if (a + da, b + db, c + dc) in _POSITION)
    for a, b, c in _AROUND)
_AROUND_FACES = tuple(_POSITION[f] for f in _FACES)
_LOCAL: dict[tuple[bool, ...], bool] = {}


def _local_ok(rest: tuple[bool, ...]) -> bool:
    """Are the face cells present in ``rest`` (the 26 cells around a voxel) face-connected among the 26?
    (Memoised in _LOCAL; callers look there first.)"""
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


#: Witness counters live in one flat list, eight per stage i: ``8 i + e`` counts the pairs witnessing (c)
#: along direction e, ``8 i + _A`` those of (a) and ``8 i + _B`` those of (b).
_A, _B = 6, 7
#: Why a move was refused: v does not touch P_j; a later piece is on the ray; a counter would reach zero;
#: a piece or remainder would come apart.
_TOUCH, _RAY, _COUNT, _LINK = range(4)


class _Balancer:
    """The state of one rebalancing: flat labels (a list, for fast single-voxel access), piece sizes, witness
    counters, boundary groups and remembered refusals. ``labels`` is the padded (X, Y, Z) grid of piece ids,
    ``directions`` the direction index of pieces 1..K-1."""

    def __init__(self, labels: np.ndarray, directions: list[int]):
        self.shape = labels.shape
        sy, sz = self.shape[1], self.shape[2]
        self.offsets = tuple(a * sy * sz + b * sz + c for a, b, c in _FACES)
        self.around = tuple(a * sy * sz + b * sz + c for a, b, c in _AROUND)
        # The flat index stride along each axis.
        self.strides = (sy * sz, sz, 1)
        self.labels = labels.ravel().tolist()
        self.count = len(directions) + 1
        # dirs[i] is the direction index of piece i (1-based); the last piece (and the one past it) has none.
        self.dirs = [-1] + list(directions) + [-1, -1]
        self.sizes = np.bincount(labels.ravel(), minlength=self.count + 1).tolist()
        self.gap = max(2, int(np.ceil(TOLERANCE * sum(self.sizes[1:]) / self.count)))
        self.counts = self._count_all(labels.ravel().astype(np.int64))
        # moves made so far; moved[u]: the move that last gave u a new label (0: none); refused: why
        # moving voxel v to P_j was last refused, by v * (K + 1) + j.
        self.moves = 0
        self.moved = [0] * len(self.labels)
        self.refused: dict[int, tuple] = {}
        self.split: dict[int, tuple] = {}   # by v: the last refusal because P_m - v came apart
        # the connectivity searches' budget (CONNECT_BUDGET, then DEEP_CONNECT_BUDGET), and the last one's
        # outcome (see _joined_without)
        self.budget = CONNECT_BUDGET
        self.searched = math.inf
        self.touching = self._boundary(labels.ravel().astype(np.int64))
        # when set, only this piece gives voxels away (the last-first order, see rebalance)
        self.donor: int | None = None
        # when set (drain_walls), only these voxels are tried, and only receivers smaller than receiver_cap
        self.movable: set[int] | None = None
        self.receiver_cap: int | None = None

    def _count_all(self, flat: np.ndarray) -> list[int]:
        """Every witnessing pair (x, x + e) counted once: the vectorised form of :meth:`_keys`."""
        dirs = np.asarray(self.dirs, dtype=np.int64)
        last = self.count
        x = np.flatnonzero(flat)
        lx = flat[x]
        own, after = dirs[lx], dirs[lx + 1]
        inner = lx < last
        counts = np.zeros(8 * (last + 2), dtype=np.int64)
        for e, o in enumerate(self.offsets):
            ly = flat[x + o]
            filled = ly > 0
            c = filled & inner & (own != e) & (ly > lx)
            a = filled & (lx >= 2) & inner & (own == e) & (ly == lx - 1)
            b = filled & (lx + 1 <= last - 1) & (after == e) & (ly > lx + 1)
            counts += np.bincount(np.concatenate([8 * lx[c] + e, 8 * lx[a] + _A, 8 * (lx[b] + 1) + _B]),
                                  minlength=counts.size)
        return counts.tolist()

    def _boundary(self, flat: np.ndarray) -> dict[int, set[int]]:
        """The boundary groups: by m * (K + 1) + j (0 < j < m), the voxels of P_m with a face neighbour in P_j
        (kept up to date by :meth:`_relabel`)."""
        x = np.flatnonzero(flat)
        lx = flat[x]
        pairs = []
        for o in self.offsets:
            ly = flat[x + o]
            keep = (ly > 0) & (ly < lx)
            pairs.append((lx[keep] * (self.count + 1) + ly[keep]) * flat.size + x[keep])
        keys = np.unique(np.concatenate(pairs))
        pair = keys // flat.size
        starts = np.flatnonzero(np.diff(pair, prepend=-1))
        voxels = (keys % flat.size).tolist()
        bounds = starts.tolist() + [keys.size]
        return {p: set(voxels[a:b]) for p, a, b in zip(pair[starts].tolist(), bounds, bounds[1:])}

    def _keys(self, lx: int, ly: int, e: int) -> list[int]:
        """The counters that the pair (x, y = x + e) with labels (lx, ly) contributes to: the definition
        that :meth:`_count_all` and :meth:`try_move` compute in bulk and incrementally."""
        keys = []
        last = self.count
        if lx < last:
            d = self.dirs[lx]
            if e != d and ly > lx:
                keys.append(8 * lx + e)
            if lx >= 2 and e == d and ly == lx - 1:
                keys.append(8 * lx + _A)
        i = lx + 1
        if i <= last - 1 and e == self.dirs[i] and ly > i:
            keys.append(8 * i + _B)
        return keys

    def required(self) -> list[int]:
        keys = []
        for i in range(1, self.count):
            keys += [8 * i + e for e in range(6) if e != self.dirs[i]]
            if i >= 2:
                keys += [8 * i + _A, 8 * i + _B]
        return keys

    def sound(self) -> bool:
        return all(self.counts[k] > 0 for k in self.required())

    # -- one move ---------------------------------------------------------------------------------------
    def _ray(self, v: int, d: int) -> range:
        """The cells from v (not included) along direction d up to the border of the grid."""
        step = self.offsets[d]
        axis = d // 2
        position = (v // self.strides[axis]) % self.shape[axis]
        count = (self.shape[axis] - 1 - position) if d % 2 == 0 else position
        return range(v + step, v + (count + 1) * step, step)

    def _ray_blocker(self, v: int, j: int) -> int:
        """The first voxel of a piece after j on the ray from v along d_j, or -1 when there is none (the
        grid is padded, so the walk ends at the border)."""
        lab = self.labels
        for u in self._ray(v, self.dirs[j]):
            if lab[u] > j:
                return u
        return -1

    def _touches(self, v: int, j: int) -> bool:
        """Has v a face neighbour in P_j?"""
        return any(self.labels[v + o] == j for o in self.offsets)

    def _stays_joined(self, v: int, rest: tuple[bool, ...], low: int, high: int, read: list[int]) -> bool:
        """Do the face neighbours of v labelled in [low, high] (``rest``: which of the 26 cells around v are)
        stay connected without v: inside the 3x3x3 block around v, or else through :meth:`_joined_without`
        (which appends the cells it read to ``read``)?"""
        ok = _LOCAL.get(rest)
        if ok is None:
            ok = _local_ok(rest)
        return ok or self._joined_without(v, low, high, read)

    def _joined_without(self, v: int, low: int, high: int, read: list[int]) -> bool:
        """Bounded search (at most ``budget`` voxels) through the cells labelled in [low, high] without v,
        from one face neighbour of v until all the others are reached. The cells whose labels it reads
        beyond the face neighbours of v are appended to ``read``; ``searched`` is left at the budget when
        the search ran out of it, or at infinity when it showed that the set comes apart."""
        lab = self.labels
        offsets = self.offsets
        targets = {v + o for o in offsets if low <= lab[v + o] <= high}
        start = targets.pop()
        seen = {v, start}   # every cell read, in the set or not
        queue = deque([start])
        budget = self.budget
        while queue and budget > 0:
            u = queue.popleft()
            budget -= 1
            for o in offsets:
                w = u + o
                if w in seen:
                    continue
                seen.add(w)
                if not low <= lab[w] <= high:
                    continue
                if w in targets:
                    targets.discard(w)
                    if not targets:
                        return True
                queue.append(w)
        seen.discard(v)
        read.extend(seen)
        self.searched = self.budget if queue else math.inf
        return False

    def try_move(self, v: int, j: int) -> bool:
        """Move voxel v to piece j if that keeps every condition of the module docstring; returns whether
        it moved. A refusal whose reason still holds (see :meth:`_still_refused`) is not worked out again."""
        m = self.labels[v]
        if not 1 <= j < m or self.sizes[m] - self.sizes[j] < self.gap:
            return False
        key = v * (self.count + 1) + j
        refusal = self.refused.get(key)
        if refusal is not None and self._still_refused(v, j, refusal):
            return False
        # P_m - v coming apart refuses v to every receiver.
        refusal = self.split.get(v)
        if refusal is not None and self._still_refused(v, j, refusal):
            return False
        refusal = self._refusal(v, j)
        if refusal is None:
            self.refused.pop(key, None)
            return True
        self.refused[key] = refusal
        if refusal[0] == _LINK and refusal[3] < 0:
            self.split[v] = refusal
        return False

    def _still_refused(self, v: int, j: int, refusal: tuple) -> bool:
        """Does the reason recorded when moving v to P_j was refused still hold? Labels change only by
        moves, and each move stamps its voxel (``moved``): a reason holds while the labels it read are
        unchanged (for the connectivity of a set: while the set's cells around v are the same and no cell
        the search read has moved)."""
        kind, when = refusal[0], refusal[1]
        if when == self.moves:
            return True
        lab, moved, offsets = self.labels, self.moved, self.offsets
        if kind == _RAY:
            return lab[refusal[2]] > j
        if kind == _LINK:
            m, i, rest, read, searched = refusal[2:]
            if searched < self.budget or lab[v] != m or (read and max(map(moved.__getitem__, read)) > when):
                return False
            cells = [v + o for o in self.around]
            if max(map(moved.__getitem__, cells)) <= when:
                return True
            around = [lab[u] for u in cells]
            if i < 0:
                now = tuple(map(m.__eq__, around))
            elif i == j or i in around:   # the test of R_i is made for i = j and for the labels around v
                now = tuple(map(i.__lt__, around))
            else:
                return False
            return now == rest
        if moved[v] > when or max(moved[v + o] for o in offsets) > when:
            return False
        return kind == _TOUCH or self.counts[refusal[2]] + refusal[3] <= 0

    def _refusal(self, v: int, j: int, touch: bool = True, ray: bool = True, donor: bool = True) -> tuple | None:
        """Move v (in a piece after j) to P_j and return None, or return why not: (_TOUCH, t), (_RAY, t,
        blocker), (_LINK, t, m, i, pattern, cells read, searched) or (_COUNT, t, counter, change), t the number of
        moves so far, i = -1 for P_m and i for R_i, pattern the cells of that set around v. Column and group
        moves skip the tests they show for the whole column or group: ``touch``, ``ray`` and ``donor``
        (P_m - v stays connected).
        (The checks are independent: they run cheapest and most often failing first.)"""
        lab = self.labels
        m = lab[v]
        when = self.moves
        offsets = self.offsets
        up = [lab[v + o] for o in offsets]
        # v must touch P_j (a label read when the sweep was planned may have changed since).
        if touch and j not in up:
            return (_TOUCH, when)
        blocker = self._ray_blocker(v, j) if ray else -1
        if blocker >= 0:
            return (_RAY, when, blocker)
        last = self.count
        # P_m - v, and every remainder R_i - v for j <= i < m (the neighbourhood pattern of R_i changes
        # only where i passes a label found around v): the face neighbours in the set stay face-connected
        # inside the 3x3x3 block around v, or a bounded search joins them.
        around = [lab[v + o] for o in self.around]
        rest = tuple(map(m.__eq__, around))
        read: list[int] = []
        if donor and not self._stays_joined(v, rest, m, m, read):
            return (_LINK, when, m, -1, rest, read, self.searched)
        for i in sorted({j} | {lb for lb in around if j < lb < m}):
            rest = tuple(map(i.__lt__, around))   # labels in [i + 1, last]
            read = []
            if not self._stays_joined(v, rest, i + 1, last, read):
                return (_LINK, when, m, i, rest, read, self.searched)
        # The witness counters that change: pairs (v, v + e) lose their keys with v in P_m and gain them
        # with v in P_j (the inlined :meth:`_keys`), pairs (v - e, v) likewise with v as the second voxel.
        dirs = self.dirs
        dm, dj, dm1, dj1 = dirs[m], dirs[j], dirs[m + 1], dirs[j + 1]
        delta: dict[int, int] = {}
        get = delta.get
        for e, o in enumerate(offsets):
            ly = up[e]
            if ly:
                if m < last:
                    if e != dm:
                        if ly > m:
                            k = 8 * m + e
                            delta[k] = get(k, 0) - 1
                    elif m >= 2 and ly == m - 1:
                        k = 8 * m + _A
                        delta[k] = get(k, 0) - 1
                    if e == dm1 and ly > m + 1 and m + 1 <= last - 1:
                        k = 8 * m + 8 + _B
                        delta[k] = get(k, 0) - 1
                if e != dj:
                    if ly > j:
                        k = 8 * j + e
                        delta[k] = get(k, 0) + 1
                elif j >= 2 and ly == j - 1:
                    k = 8 * j + _A
                    delta[k] = get(k, 0) + 1
                if e == dj1 and ly > j + 1 and j + 1 <= last - 1:
                    k = 8 * j + 8 + _B
                    delta[k] = get(k, 0) + 1
            lx = lab[v - o]
            if lx:
                if lx < last:
                    d = dirs[lx]
                    if e != d:
                        if j <= lx < m:
                            k = 8 * lx + e
                            delta[k] = get(k, 0) - 1
                    elif lx >= 2:
                        if m == lx - 1:
                            k = 8 * lx + _A
                            delta[k] = get(k, 0) - 1
                        elif j == lx - 1:
                            k = 8 * lx + _A
                            delta[k] = get(k, 0) + 1
                i = lx + 1
                if j <= i < m and i <= last - 1 and e == dirs[i]:
                    k = 8 * i + _B
                    delta[k] = get(k, 0) - 1
        counts = self.counts
        for k, change in delta.items():
            if change < 0 and counts[k] + change <= 0:
                return (_COUNT, when, k, change)
        for k, change in delta.items():
            counts[k] += change
        self.applied = delta
        self._relabel(v, j)
        return None

    def _column(self, v: int, j: int) -> list[int] | None:
        """The voxels of v's piece P_m from v along d_j up to the last voxel of a piece after j on that ray,
        when they are all of P_m, contiguous and at most MAX_COLUMN; otherwise None."""
        m = self.labels[v]
        step = self.offsets[self.dirs[j]]
        column = [v]
        while len(column) <= MAX_COLUMN:
            blocker = self._ray_blocker(column[-1], j)
            if blocker < 0:
                return column
            if blocker != column[-1] + step or self.labels[blocker] != m:
                return None
            column.append(blocker)
        return None

    def _move_column(self, v: int, j: int) -> int:
        """Move v together with the rest of its column (:meth:`_column`) to P_j, one voxel at a time: from
        the near end (each voxel's ray then meets only the column, which follows it) or, when a step of that is
        refused, from the far end (each voxel touches P_j only through the column, which ends at v). A refused
        step undoes the moves before it. Only when the sizes still even out (the donor bigger than P_j by more
        than the column)."""
        m = self.labels[v]
        # the far-end order skips the touch test: v itself must touch P_j
        if not j < m or not self._touches(v, j):
            return 0
        column = self._column(v, j)
        if column is None or len(column) < 2:   # [v] alone: nothing lies on its ray
            return 0
        if self.sizes[m] - self.sizes[j] <= len(column):
            return 0
        for order, ray, touch in ((column, False, True), (column[::-1], True, False)):
            done: list[tuple[int, dict[int, int]]] = []
            for u in order:
                if self._refusal(u, j, touch=touch, ray=ray) is not None:
                    break
                done.append((u, self.applied))
            else:
                return len(column)
            self._undo(done, m)
        return 0

    def _undo(self, done: list[tuple[int, dict[int, int]]], m: int) -> None:
        """Take back the single moves ``done`` (each voxel with the counter changes it applied), last first,
        giving their voxels back to P_m."""
        for w, delta in reversed(done):
            for k, change in delta.items():
                self.counts[k] -= change
            self._relabel(w, m)

    def _group(self, v: int, j: int) -> list[int] | None:
        """The smallest group of v's piece P_m that can move to P_j together with v: v, every voxel of P_m on a
        ray from the group along d_j (following the group contiguously), and every part of P_m that would
        come apart from the rest without the group. None unless it holds at most MAX_GROUP voxels, the rays
        from it along d_j meet no other piece after j, and the rest of P_m stays one part (a bounded search
        from a voxel of P_m next to the group that runs dry has found a part that comes apart; the others
        must then be joined by one more bounded search). Ordered far end first, by decreasing distance from
        v inside the group, so that every voxel still to move stays joined to v."""
        lab = self.labels
        m = lab[v]
        offsets = self.offsets
        d = self.dirs[j]
        step = offsets[d]
        group = {v}
        new = [v]
        while new:
            for w in new:
                behind = w
                for u in self._ray(w, d):
                    if lab[u] > j and u not in group:
                        if lab[u] != m or behind != u - step:
                            return None
                        group.add(u)
                    if u in group:
                        behind = u
            cut_off: set[int] = set()
            rest: list[int] = []
            for start in [w + o for w in group for o in offsets]:
                if lab[start] != m or start in group or start in cut_off or start in rest:
                    continue
                room = MAX_GROUP - len(group) - len(cut_off)
                part = self._part(start, m, group, room)
                if part is None:
                    rest.append(start)
                else:
                    cut_off |= part
            if not rest or len(group) + len(cut_off) > MAX_GROUP:
                return None
            if len(rest) > 1 and self._part(rest[0], m, group, self.budget, rest[1:]) is None:
                return None
            group |= cut_off
            new = list(cut_off)
        if len(group) < 2:   # v alone: the single move, tried already
            return None
        order = [v]
        for u in order:
            order += [u + o for o in offsets if u + o in group and u + o not in order]
        return order[::-1]

    def _part(self, start: int, m: int, without: set[int], budget: int, targets: list[int] | None = None
              ) -> set[int] | None:
        """The voxels of P_m reached from ``start`` without crossing ``without``, by a search of at most
        ``budget`` voxels: with no ``targets``, the whole part when it runs dry within the budget (else None);
        with ``targets``, the cells reached once all of them are (else None)."""
        lab = self.labels
        found = {start}
        queue = [start]
        wanted = set(targets or ()) - found
        while queue:
            if len(found) > budget:
                return None
            u = queue.pop()
            for o in self.offsets:
                w = u + o
                if w not in found and w not in without and lab[w] == m:
                    found.add(w)
                    queue.append(w)
                    wanted.discard(w)
            if targets and not wanted:
                return found
        return None if targets else found

    def _move_group(self, v: int, j: int) -> int:
        """Move v together with its group (:meth:`_group`) to P_j, far end first, one voxel at a time, and
        return the voxels moved (0 when refused: a refused step undoes the steps before it). Only when P_m is
        bigger than P_j by at least twice the group (see the module docstring). The group was shown to leave
        P_m in one part and to have free rays, so those tests and the touch test are skipped at each step;
        the remainders and the witness counters are tested at every step, as for single moves."""
        m = self.labels[v]
        if not j < m or not self._touches(v, j):
            return 0
        group = self._group(v, j)
        if group is None or self.sizes[m] - self.sizes[j] < 2 * len(group):
            return 0
        done: list[tuple[int, dict[int, int]]] = []
        for u in group:
            if self._refusal(u, j, touch=False, ray=False, donor=False) is not None:
                self._undo(done, m)
                return 0
            done.append((u, self.applied))
        return len(group)

    def _relabel(self, v: int, j: int) -> None:
        """Give v to P_j: labels, sizes, v's stamp, and the boundary groups of v
        and of its face neighbours (a neighbour u can only lose P_m, v's old piece, from its lower
        neighbours and gain P_j)."""
        lab = self.labels
        m = lab[v]
        touching = self.touching
        stride = self.count + 1
        offsets = self.offsets
        up = [lab[v + o] for o in offsets]
        for lb in set(up):
            if 0 < lb < m:
                group = touching[m * stride + lb]
                group.discard(v)
                if not group:
                    del touching[m * stride + lb]
        lab[v] = j
        for lb in set(up):
            if 0 < lb < j:
                touching.setdefault(j * stride + lb, set()).add(v)
        for o, lu in zip(offsets, up):
            u = v + o
            if m < lu and not any(lab[u + p] == m for p in offsets):
                group = touching[lu * stride + m]
                group.discard(u)
                if not group:
                    del touching[lu * stride + m]
            if j < lu:
                touching.setdefault(lu * stride + j, set()).add(u)
        self.sizes[m] -= 1
        self.sizes[j] += 1
        self.moves += 1
        self.moved[v] = self.moves

    def candidates(self) -> list[tuple[int, int]]:
        """The (voxel, receiver) pairs worth trying, largest size difference first, then voxel, then receiver."""
        sizes = list(self.sizes)
        stride = self.count + 1
        spread = len(self.labels) * stride
        top = max(sizes) + 1
        # A candidate (gap, voxel, receiver) as one integer, ordered like the tuple (-gap, voxel, receiver):
        # largest gap first, then voxel, then receiver.
        table = []
        for pair, members in self.touching.items():
            m, j = divmod(pair, stride)
            if self.donor is not None and m != self.donor:
                continue
            gap = sizes[m] - sizes[j]
            if gap < self.gap or (self.receiver_cap is not None and sizes[j] >= self.receiver_cap):
                continue
            if self.movable is not None:
                members = members & self.movable
            base = (top - gap) * spread + j
            table += [base + v * stride for v in members]
        table.sort()
        return [divmod(key % spread, stride) for key in table]

    def sweep(self) -> int:
        """One pass of single-voxel moves over the boundary voxels (:meth:`candidates`); returns the moves."""
        return sum(self.try_move(v, j) for v, j in self.candidates())

    def _forward_refusal(self, v: int, j: int) -> int | None:
        """Move v from its piece P_m to a *later* piece P_j (m < j) if that keeps every condition of the module
        docstring, and return None; otherwise the reason (_TOUCH, _RAY, _LINK or _COUNT).

        v now stays in place through stages m .. j - 1, so it must lie on no ray from P_i along d_i for those
        stages (the line behind v along d_i holds no voxel of P_i), and its own ray along d_j meets no piece
        after j. Only P_m - v can come apart: every remainder R_i (m <= i < j) gains v next to P_j."""
        lab = self.labels
        m = lab[v]
        offsets = self.offsets
        if not self._touches(v, j):
            return _TOUCH
        last = self.count
        if j < last and self._ray_blocker(v, j) >= 0:
            return _RAY
        dirs = self.dirs
        behind: dict[int, set[int]] = {}
        for i in range(m, min(j, last)):
            d = dirs[i]
            if d not in behind:
                behind[d] = self._line_behind(v, d)
            if i in behind[d]:
                return _RAY
        if not self._stays_joined(v, tuple(lab[v + o] == m for o in self.around), m, m, []):
            return _LINK
        delta: dict[int, int] = {}
        for e, o in enumerate(offsets):
            # the pairs (v, v + e) and (v - e, v), with v in P_m and then in P_j
            for u, before, after in ((v + o, (m, lab[v + o]), (j, lab[v + o])),
                                     (v - o, (lab[v - o], m), (lab[v - o], j))):
                if not lab[u]:
                    continue
                for k in self._keys(*before, e):
                    delta[k] = delta.get(k, 0) - 1
                for k in self._keys(*after, e):
                    delta[k] = delta.get(k, 0) + 1
        counts = self.counts
        if any(change < 0 and counts[k] + change <= 0 for k, change in delta.items()):
            return _COUNT
        for k, change in delta.items():
            counts[k] += change
        self._relabel(v, j)
        return None

    def _line_behind(self, v: int, d: int) -> set[int]:
        """The labels on the line from v against direction d, up to the border (v itself not included): the
        ray along the opposite direction (d ^ 1, in the order +x -x +y -y +z -z)."""
        lab = self.labels
        return {lab[u] for u in self._ray(v, d ^ 1)}

    def forward_candidates(self) -> list[tuple[int, int]]:
        """The (voxel, later receiver) pairs worth a forward move, largest size difference first, then voxel,
        then receiver: voxels of a piece with a face neighbour in a later piece smaller by at least the gap."""
        flat = np.asarray(self.labels, dtype=np.int64)
        sizes = np.asarray(self.sizes, dtype=np.int64)
        x = np.flatnonzero(flat)
        lx = flat[x]
        found = []
        for o in self.offsets:
            ly = flat[x + o]
            keep = (ly > lx) & (sizes[lx] - sizes[ly] >= self.gap)
            if self.donor is not None:
                keep &= lx == self.donor
            found.append(np.stack([sizes[ly[keep]] - sizes[lx[keep]], x[keep], ly[keep]], axis=1))
        table = np.unique(np.concatenate(found), axis=0)
        return [(v, j) for _, v, j in table.tolist()]

    def forward_sweep(self) -> int:
        """One pass of forward moves (:meth:`_forward_refusal`): small pieces late in the order, grown in the thin
        remainder, gain voxels from the earlier pieces around them. Returns the moves."""
        moves = 0
        for v, j in self.forward_candidates():
            m = self.labels[v]
            if m < j and self.sizes[m] - self.sizes[j] >= self.gap and self._forward_refusal(v, j) is None:
                moves += 1
        return moves

    def group_sweep(self) -> int:
        """One pass of group moves (:meth:`_move_group`) over the boundary voxels; returns the voxels moved.
        Nothing is remembered between tries, as for columns."""
        return sum(self._move_group(v, j) for v, j in self.candidates())

    def donor_phases(self, order: str) -> tuple[int | None, ...]:
        """The donors of the phases of ``order`` (one of ORDERS), run one after the other: the last piece alone,
        then every piece (None), for "last_first"; every piece for "gap"."""
        return (self.count, None) if order == "last_first" else (None,)

    def next_sweep(self) -> int:
        """The first kind of sweep that still moves something, in the order of the module docstring (single,
        column, forward, then group moves); returns the voxels it moved (0: no move is left)."""
        return self.sweep() or self.column_sweep() or self.forward_sweep() or self.group_sweep()

    def column_sweep(self) -> int:
        """One pass of column moves (:meth:`_move_column`) over the boundary voxels whose single move the ray
        refuses; returns the voxels moved. Nothing is remembered between tries: a column read far more
        labels than one voxel does."""
        return sum(self._move_column(v, j) for v, j in self.candidates())


def _settle(balancer: _Balancer, order: str) -> int:
    """Run the sweeps of ``balancer`` in ``order`` (one of ORDERS) until no move is left under either connectivity
    budget; returns the voxels moved."""
    total = 0
    for budget in (CONNECT_BUDGET, DEEP_CONNECT_BUDGET):
        balancer.budget = budget
        for donor in balancer.donor_phases(order):
            balancer.donor = donor
            for _ in range(MAX_SWEEPS):
                moved = balancer.next_sweep()
                total += moved
                if moved == 0:
                    break
    return total


def _balanced(labels: np.ndarray, directions: list[int], order: str) -> tuple[list[int], list[int], int]:
    """One rebalancing of ``labels`` in ``order``: the flat labels, the piece sizes (index 0: empty) and the
    voxels moved."""
    balancer = _Balancer(np.array(labels, dtype=np.int32), list(directions))
    moves = _settle(balancer, order)
    return balancer.labels, balancer.sizes, moves


def _spread_key(sizes: list[int]) -> tuple[int, int]:
    """How uneven piece sizes (index 0: empty) are, smaller is better: the pieces under half the mean, then the
    sum of squared sizes."""
    pieces = np.asarray(sizes[1:], dtype=np.int64)
    return int(np.count_nonzero(2 * pieces * pieces.size < pieces.sum())), int((pieces * pieces).sum())


def rebalance(labels: np.ndarray, directions: list[int], jobs: int | None = 1) -> tuple[np.ndarray, int]:
    """Move voxels to adjacent pieces (earlier ones first) while that evens the sizes and keeps the puzzle sound.

    Parameters
    ----------
    labels : (X, Y, Z) int array
        Piece ids 1..K (0 empty), with at least one empty cell on every side (a padded grid).
    directions : list of int
        Direction index (order of :data:`interlock.puzzle.DIRECTION_NAMES`) of pieces 1..K-1.
    jobs : int or None
        Processes for the orders of ORDERS on models of at least PARALLEL_MIN_VOXELS voxels (None: every core;
        :func:`interlock.parallel.map_ordered`). The result does not depend on it.

    Returns
    -------
    (labels, moves)
        The new labels (a new array; the input is not changed) and the number of voxels moved: of the order
        whose result has the fewest pieces under half the mean, then the smallest sum of squared sizes, then
        comes first in ORDERS. A puzzle that does not meet the local conditions of the module docstring is
        returned unchanged with 0.
    """
    from ..parallel import map_ordered

    labels = np.asarray(labels, dtype=np.int32)
    balancer = _Balancer(labels, list(directions))
    if balancer.count < 3 or not balancer.sound():
        return np.array(labels, copy=True), 0
    workers = jobs if sum(balancer.sizes[1:]) >= PARALLEL_MIN_VOXELS else 1
    results = map_ordered(partial(_balanced, labels, list(directions)), ORDERS, jobs=workers, chunks_per_job=1)
    flat, _, moves = min(results, key=lambda result: _spread_key(result[1]))
    return np.asarray(flat, dtype=np.int32).reshape(labels.shape), moves


def drain_walls(labels: np.ndarray, directions: list[int], receiver_cap: int) -> tuple[np.ndarray, int]:
    """Give the last piece's voxels that are one voxel thin to the earlier pieces beside them (see *Draining walls
    during the growth*): the growth search calls it on its partial puzzle, the remainder standing as the last piece.

    Parameters
    ----------
    labels : (X, Y, Z) int array
        Piece ids 1..K (0 empty) of a padded grid, as for :func:`rebalance`; piece K is the remainder.
    directions : list of int
        Direction index of pieces 1..K-1.
    receiver_cap : int
        A piece receives voxels only while it holds fewer than this many.

    Returns
    -------
    (labels, moves)
        The new labels (a new array) and the number of voxels moved; the input unchanged and 0 when the puzzle
        does not meet the local conditions of the module docstring.
    """
    labels = np.asarray(labels, dtype=np.int32)
    balancer = _Balancer(labels, list(directions))
    if balancer.count < 3 or not balancer.sound():
        return np.array(labels, copy=True), 0
    last = labels == balancer.count
    thin = np.zeros_like(last)
    for axis in range(3):   # the grid is padded, so rolling brings in empty cells only
        thin |= last & ~np.roll(last, 1, axis) & ~np.roll(last, -1, axis)
    balancer.donor = balancer.count
    balancer.movable = set(np.flatnonzero(thin.ravel()).tolist())
    balancer.receiver_cap = receiver_cap
    moves = 0
    for _ in range(MAX_SWEEPS):
        # next_sweep without the forward moves: those give to later pieces, the remainder among them.
        moved = balancer.sweep() or balancer.column_sweep() or balancer.group_sweep()
        moves += moved
        if moved == 0:
            break
    return np.asarray(balancer.labels, dtype=np.int32).reshape(labels.shape), moves
