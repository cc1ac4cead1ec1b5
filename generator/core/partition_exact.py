"""Exact search for a recursive interlocking puzzle with a constraint solver (OR-Tools CP-SAT).

The growth search of :mod:`interlock.core.partition` is fast on large models but on small or thin ones keeps
missing the few cuts that work, and it can never tell that there are none. Small models are small enough
to state the problem exactly and hand it to CP-SAT:

* every voxel joins exactly one piece, and every piece is 6-connected (each voxel but one root per
  piece has a neighbour of its piece one step closer to the root);
* piece p slides to infinity along its direction d_p once pieces 1..p-1 have gone (no voxel of a later
  piece lies on a ray from piece p along d_p);
* every stage with three or more pieces left is interlocking with its key as the only movable part:
  for each axis, the blocking graph of the pieces in place is strongly connected, or is so without the
  key (DESIA: then the key alone is the second component). Strong connectivity is written as two
  spanning trees rooted at the last piece, one along the edges and one against them: every other node
  picks a parent with an edge from (to) it and a smaller integer level, so the parents cannot form a
  cycle and every node is reached from (reaches) the root. That is about n^2 literals per tree; the
  step-by-step reachability it replaced took n^3 per tree (the whole model grew like K^4).

An INFEASIBLE answer is a proof that no such puzzle exists for this voxel model with that key direction.
Proofs for m and m + 1 pieces rule out every larger count: a puzzle of K >= m + 2 pieces holds one of m
or m + 1 pieces (merge its last pieces into one; tests/test_partition_exact.py gives the argument).
The conditions are the definitions themselves, not the growth search's sufficient local ones, and the
independent checker in :mod:`interlock.core.verify` re-checks every answer.

Exact extension (records)
-------------------------
On the 4^3 and 5^3 cubes the whole-grid model rarely finds the record counts (8 and 13 pieces) within
minutes, while the growth search reaches K - 1 in seconds but not K. :func:`extend_puzzle` joins the
two: it keeps the first pieces of a (K-1)-piece puzzle (their cells *pinned* to them with
``solve_puzzle(fixed=...)``) and cuts the cells of its last u + 1 pieces exactly into u + 2, for
u = 0, 1, 2, ... The pinned pieces' slides stay free (the cells they slid past are the same), every
stage's interlocking is still stated on all pieces in place, so an answer is a complete puzzle and the
verifier checks it like any other. :func:`reach_by_extension` chains it from a grown puzzle of
K - 1 (or K - 2, K - 3) pieces. Pinning removes most of the search, so it is also used above the
whole-grid model's size limit (see EXTEND_MAX_VOXELS in :mod:`interlock.core.partition`). An
"infeasible" try of the extension proves only that no puzzle keeps those pinned pieces.

Budgets are CP-SAT *deterministic* time, so the same input gives the same puzzle on any machine; the
wall-clock ``time_limit`` only decides when to give up.
"""

from __future__ import annotations

import itertools
import os
import select
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from ortools.sat.python import cp_model

#: (axis, sign) of each direction index, in the order of DIRECTION_NAMES: +x -x +y -y +z -z.
_AXIS_SIGN = ((0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1))


@dataclass(frozen=True)
class ExactResult:
    """What the solver answered: ``status`` is "found", "infeasible" (proved) or "unknown" (out of
    budget). When found, ``labels`` holds piece ids 1..K on the grid and ``directions`` the direction index
    of pieces 1..K-1."""

    status: str
    labels: np.ndarray | None = None
    directions: tuple[int, ...] = ()
    #: CP-SAT deterministic seconds the search took (0 when it did not run).
    deterministic_time: float = 0.0


class _Cells:
    """The filled cells of the grid, numbered, with their face neighbours and the next filled cell along
    each direction (rays skip empty cells)."""

    def __init__(self, filled: np.ndarray):
        self.coords = np.argwhere(filled)
        self.count = len(self.coords)
        index = np.full(filled.shape, -1, dtype=np.int64)
        index[tuple(self.coords.T)] = np.arange(self.count)
        self.neighbour = np.full((self.count, 6), -1, dtype=np.int64)
        self.next_along = np.full((self.count, 6), -1, dtype=np.int64)
        for direction, (axis, sign) in enumerate(_AXIS_SIGN):
            oriented = index if sign > 0 else np.flip(index, axis)
            moved = np.moveaxis(oriented, axis, -1)
            length = moved.shape[-1]
            # Next filled cell beyond each position: a reversed running "last seen" along the axis.
            following = np.full(moved.shape, -1, dtype=np.int64)
            seen = np.full(moved.shape[:-1], -1, dtype=np.int64)
            for t in range(length - 1, -1, -1):
                following[..., t] = seen
                here = moved[..., t]
                seen = np.where(here >= 0, here, seen)
            adjacent = np.full(moved.shape, -1, dtype=np.int64)
            adjacent[..., :-1] = moved[..., 1:]
            cells = moved >= 0
            self.next_along[moved[cells], direction] = following[cells]
            self.neighbour[moved[cells], direction] = adjacent[cells]


def solve_puzzle(filled: np.ndarray, pieces: int, key_direction: int, budget: float, time_limit: float,
                 seed: int = 0, fixed: np.ndarray | None = None,
                 fixed_directions: tuple[int, ...] = ()) -> ExactResult:
    """Cut the voxels of ``filled`` into a ``pieces``-piece recursive interlocking puzzle whose key
    slides along ``key_direction`` (a direction index), or prove that there is none.

    ``budget`` is in CP-SAT deterministic seconds, ``time_limit`` in wall-clock seconds.
    ``fixed`` (labels on the grid, 0 = free) pins its cells to pieces 1..m, which then leave first along
    ``fixed_directions`` (m entries; the first must be ``key_direction``); the free cells are cut into
    pieces m+1..K. "infeasible" then means: no puzzle extends these pieces.
    """
    cells = _Cells(filled)
    if cells.count < pieces:
        return ExactResult("infeasible")
    if fixed is None:
        model = _PuzzleModel(cells, pieces, key_direction)
        model.break_symmetry(filled, key_direction)
    else:
        model = _PuzzleModel(cells, pieces, key_direction, np.asarray(fixed)[tuple(cells.coords.T)],
                             tuple(fixed_directions))
    solver = cp_model.CpSolver()
    solver.parameters.max_deterministic_time = float(budget)
    solver.parameters.max_time_in_seconds = max(0.01, float(time_limit))
    # One worker: CP-SAT is then deterministic, and on two cores it proved fastest.
    solver.parameters.num_workers = 1
    solver.parameters.random_seed = int(seed) % (1 << 31)
    # Signals go to Python's handlers (Ctrl-C, SIGTERM, the pipeline's time-limit alarm), which run once
    # Solve returns; _stopped_by_signals makes it return at once.
    solver.parameters.catch_sigint_signal = False
    with _stopped_by_signals(solver):
        status = solver.Solve(model.model)
    spent = float(solver.response_proto.deterministic_time)
    if status == cp_model.INFEASIBLE:
        return ExactResult("infeasible", deterministic_time=spent)
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        return ExactResult("unknown", deterministic_time=spent)
    labels = np.zeros(filled.shape, dtype=np.int32)
    assigned = [next(p for p, var in enumerate(model.member[v]) if solver.BooleanValue(var))
                for v in range(cells.count)]
    labels[tuple(cells.coords.T)] = np.asarray(assigned) + 1
    directions = tuple(next(e for e in range(6) if solver.BooleanValue(model.direction[p][e]))
                       for p in range(pieces - 1))
    return ExactResult("found", labels, directions, spent)


#: Extension of a (K-1)-piece puzzle to K pieces: the tries keep all but the last u + 1 pieces, for u in
#: EXTEND_UNDO, and cut the cells of the others into u + 2 pieces exactly; each try may take
#: EXTEND_BUDGET deterministic seconds. On the 4^3 cube the 8th piece came at u = 2 (1.8 deterministic
#: s), on 5^3 the 13th at u = 1 (0.2 s), where the whole-grid model found neither in 120.
EXTEND_UNDO = (0, 1, 2, 3, 4)
EXTEND_BUDGET = 15.0
#: How many pieces below K the chain of extensions may start (from a grown puzzle of K - depth pieces).
EXTEND_DEPTH = 3

#: A grower: (pieces, wall seconds) -> labels (1..pieces on the grid) and the directions of pieces
#: 1..pieces-1 of a recursive interlocking puzzle, or None when none was found in time.
Grower = Callable[[int, float], "tuple[np.ndarray, tuple[int, ...]] | None"]


def extend_puzzle(filled: np.ndarray, labels: np.ndarray, directions: tuple[int, ...], key_direction: int,
                  budget: float, deadline: float, seed: int = 0,
                  undo: tuple[int, ...] = EXTEND_UNDO) -> ExactResult:
    """Cut a puzzle of K pieces into one of K + 1 with the same first pieces.

    ``labels``/``directions`` describe a K-piece puzzle of ``filled``. For each u in ``undo`` the first
    K - 1 - u pieces stay as they are (pinned) and the cells of the last u + 1 are cut exactly into u + 2
    pieces (:func:`solve_puzzle` with ``fixed``), within ``budget`` deterministic seconds per try and the
    wall-clock ``deadline`` (``time.monotonic()``). The first try that succeeds is the answer
    ("found"); "unknown" otherwise (an infeasible try only rules out that u).
    """
    count = int(labels.max())
    spent = 0.0
    for u in undo:
        keep = count - 1 - u
        if keep < 1:
            break
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        fixed = np.where(labels <= keep, labels, 0)
        result = solve_puzzle(filled, count + 1, key_direction, budget=budget, time_limit=remaining, seed=seed,
                              fixed=fixed, fixed_directions=tuple(directions[:keep]))
        spent += result.deterministic_time
        if result.status == "found":
            return ExactResult("found", result.labels, result.directions, spent)
    return ExactResult("unknown", deterministic_time=spent)


def reach_by_extension(filled: np.ndarray, pieces: int, key_direction: int, grow: Grower, deadline: float,
                       seed: int = 0, depth: int = EXTEND_DEPTH, budget: float = EXTEND_BUDGET) -> ExactResult:
    """A ``pieces``-piece puzzle from a grown puzzle with fewer pieces and exact extensions.

    ``grow`` cuts a puzzle of K - 1, K - 2, ... K - ``depth`` pieces (the first it manages, each given a
    share of the time left); :func:`extend_puzzle` then adds one piece at a time up to K. "found" or
    "unknown" (this never proves anything). Deterministic for a given ``seed`` as long as neither the
    grower nor the solver hits the wall-clock ``deadline``.
    """
    total = 0.0
    lowest = max(3, pieces - depth)
    for start in range(pieces - 1, lowest - 1, -1):
        remaining = deadline - time.monotonic()
        if remaining <= 1.0:
            break
        base = grow(start, remaining / (2 * (start - lowest + 1)))
        if base is None:
            continue
        labels, directions = base
        spent = 0.0
        for _ in range(start, pieces):
            result = extend_puzzle(filled, labels, directions, key_direction, budget, deadline, seed)
            spent += result.deterministic_time
            if result.status != "found":
                break
            labels, directions = result.labels, result.directions
        else:
            return ExactResult("found", labels, tuple(directions), total + spent)
        total += spent
    return ExactResult("unknown", deterministic_time=total)


def _grid_symmetries(filled: np.ndarray) -> list[tuple[int, ...]]:
    """The axis permutations and flips that map ``filled`` onto itself, each as the image of every
    direction index (a tuple of 6)."""
    turns = []
    for order in itertools.permutations(range(3)):
        for flips in itertools.product((False, True), repeat=3):
            image = np.transpose(filled, order)
            for axis in range(3):
                if flips[axis]:
                    image = np.flip(image, axis)
            if image.shape != filled.shape or not np.array_equal(image, filled):
                continue
            # Axis i of the image is axis order[i] of the grid, flipped when flips[i].
            turn = [0] * 6
            for i, source in enumerate(order):
                for sign in (0, 1):
                    turn[2 * source + sign] = 2 * i + (sign ^ int(flips[i]))
            turns.append(tuple(turn))
    return turns


@contextmanager
def _stopped_by_signals(solver: cp_model.CpSolver) -> Iterator[None]:
    """Stop ``solver`` as soon as a signal with a Python handler arrives.

    Python runs signal handlers only between bytecodes, so during the solver's native search Ctrl-C
    would wait for its budget to run out. A wakeup pipe (``signal.set_wakeup_fd``) receives a byte for
    every such signal even then, and a watcher thread stops the search on it; the handler itself runs
    when Solve returns. Outside the main thread (where handlers cannot be set) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    wake_read, wake_write = os.pipe()
    done_read, done_write = os.pipe()
    os.set_blocking(wake_write, False)
    try:
        previous = signal.set_wakeup_fd(wake_write)
    except ValueError:
        previous = None
    if previous is not None and previous != -1:
        signal.set_wakeup_fd(previous)   # someone else listens already: leave their pipe alone
        previous = None

    def watch() -> None:
        ready, _, _ = select.select([wake_read, done_read], [], [])
        if wake_read in ready:
            solver.StopSearch()

    watcher = threading.Thread(target=watch, name="interlock-solver-stop", daemon=True)
    watcher.start()
    try:
        yield
    finally:
        os.write(done_write, b"x")
        watcher.join()
        if previous is not None:
            signal.set_wakeup_fd(-1)
        for fd in (wake_read, wake_write, done_read, done_write):
            os.close(fd)


class _PuzzleModel:
    """The CP-SAT model of :func:`solve_puzzle`."""

    def __init__(self, cells: _Cells, pieces: int, key_direction: int, pinned: np.ndarray | None = None,
                 pinned_directions: tuple[int, ...] = ()):
        """``pinned`` gives each cell's piece (1-based; 0 = free) for the first len(pinned_directions)
        pieces, which leave along ``pinned_directions``. Pinned memberships are Python constants, so
        what they decide costs no literals (most of the model in an extension)."""
        self.model = m = cp_model.CpModel()
        self.cells = cells
        self.pieces = pieces
        voxels = range(cells.count)
        pinned = [0] * cells.count if pinned is None else [int(label) for label in np.asarray(pinned).tolist()]
        self.first_free = first_free = len(pinned_directions)
        self.free = [v for v in voxels if pinned[v] == 0]
        # member[v][p]: voxel v is in piece p (a literal, or a Python bool when pinned or impossible).
        self.member: list[list] = []
        for v in voxels:
            if pinned[v] > 0:
                self.member.append([p == pinned[v] - 1 for p in range(pieces)])
            else:
                row = [False] * first_free + [m.NewBoolVar(f"x{v}_{p}") for p in range(first_free, pieces)]
                m.AddExactlyOne(row[first_free:])
                self.member.append(row)
        # later[v][p]: voxel v is in a piece removed after p (still in place once p has gone).
        self.later: list[list] = []
        for v in voxels:
            row = []
            for p in range(pieces - 1):
                if pinned[v] > 0:
                    row.append(pinned[v] - 1 > p)
                elif p < first_free:
                    row.append(True)
                else:
                    lit = m.NewBoolVar("")
                    m.Add(lit == sum(self.member[v][q] for q in range(p + 1, pieces)))
                    row.append(lit)
            self.later.append(row)
        self.direction = [[m.NewBoolVar(f"d{p}_{e}") for e in range(6)] for p in range(pieces - 1)]
        for choice in self.direction:
            m.AddExactlyOne(choice)
        m.Add(self.direction[0][key_direction] == 1)
        for p, e in enumerate(pinned_directions):
            m.Add(self.direction[p][e] == 1)
        self._slides()
        self._interlocking()
        self._connected()

    def break_symmetry(self, filled: np.ndarray, key_direction: int) -> None:
        """Keep one puzzle of each set that a symmetry of the grid maps onto each other.

        A symmetry T of ``filled`` (one of the 48 axis permutations and flips of the grid that map it
        onto itself) that keeps the key direction maps every puzzle to a puzzle (labels moved by T,
        directions turned by T). Those T form a group, so among the images of any puzzle one has the
        lexicographically smallest direction sequence d_2, d_3, ...: requiring d <= T(d) for every T keeps
        it and removes only images of kept puzzles. Proofs stay proofs (on the 4^3 cube with the key up:
        the first sideways slide is +x, the first along y after it is +y)."""
        m = self.model
        for turn in _grid_symmetries(filled):
            if turn[key_direction] != key_direction or turn == tuple(range(6)):
                continue
            equal_so_far = None
            for p in range(1, self.pieces - 1):
                here = sum(e * self.direction[p][e] for e in range(6))
                image = sum(turn[e] * self.direction[p][e] for e in range(6))
                before = m.Add(here <= image)
                if equal_so_far is not None:
                    before.OnlyEnforceIf(equal_so_far)
                same = m.NewBoolVar("")
                m.Add(here != image).OnlyEnforceIf(same.Not())
                step = m.NewBoolVar("")
                # step is forced once the prefix so far is equal and this entry too.
                m.AddBoolOr([*([equal_so_far.Not()] if equal_so_far is not None else []), same.Not(), step])
                equal_so_far = step

    def both(self, a, b):
        """A literal implying a and b, where either may be a Python constant (None when that is
        impossible)."""
        if a is False or b is False:
            return None
        if a is True:
            return b
        if b is True:
            return a
        lit = self.model.NewBoolVar("")
        self.model.AddImplication(lit, a)
        self.model.AddImplication(lit, b)
        return lit

    # -- constraints ------------------------------------------------------------------------------------
    def _slides(self) -> None:
        """Piece p leaves along d_p: no later voxel lies on a ray from it."""
        m, cells = self.model, self.cells
        for p in range(self.pieces - 1):
            for e in range(6):
                clear: dict[int, object] = {}

                def ray_clear(v: int) -> object:
                    # Literal (or bool) implying: no later voxel beyond v along e.
                    u = int(cells.next_along[v, e])
                    if u < 0:
                        return True
                    if v not in clear:
                        here = self.later[u][p]
                        rest = False if here is True else ray_clear(u)
                        if rest is False or here is False:
                            clear[v] = rest
                        else:
                            lit = m.NewBoolVar("")
                            m.AddImplication(lit, here.Not())
                            if rest is not True:
                                m.AddImplication(lit, rest)
                            clear[v] = lit
                    return clear[v]

                for v in range(cells.count):
                    member = self.member[v][p]
                    if member is False:
                        continue
                    ok = ray_clear(v)
                    if ok is True:
                        continue
                    clause = [self.direction[p][e].Not()]
                    if member is not True:
                        clause.append(member.Not())
                    if ok is not False:
                        clause.append(ok)
                    m.AddBoolOr(clause)

    def _interlocking(self) -> None:
        m, cells, pieces = self.model, self.cells, self.pieces
        # blocks[axis][(i, j)]: a literal implying that piece j blocks piece i moving along +axis.
        self.blocks: list[dict[tuple[int, int], object]] = []
        for axis in range(3):
            support: dict[tuple[int, int], list] = {}
            for v in range(cells.count):
                u = int(cells.neighbour[v, 2 * axis])
                if u < 0:
                    continue
                for i in range(pieces):
                    if self.member[v][i] is False:
                        continue
                    for j in range(pieces):
                        if i != j and self.member[u][j] is not False:
                            support.setdefault((i, j), []).append(self.both(self.member[v][i], self.member[u][j]))
            edges: dict[tuple[int, int], object] = {}
            for pair, lits in support.items():
                if any(lit is True for lit in lits):
                    edges[pair] = True
                    continue
                edge = m.NewBoolVar("")
                m.AddBoolOr([edge.Not(), *lits])
                edges[pair] = edge
            self.blocks.append(edges)
        for stage in range(pieces - 2):
            in_place = list(range(stage, pieces))
            for axis in range(3):
                # Implied, but it helps the solver: a piece other than the key is blocked both ways.
                for q in in_place[1:]:
                    for outgoing in (True, False):
                        lits = [self.blocks[axis].get((q, j) if outgoing else (j, q), False)
                                for j in in_place if j != q]
                        if not any(lit is True for lit in lits):
                            m.AddBoolOr([lit for lit in lits if lit is not False])
                whole = self._strongly_connected(axis, in_place)
                without_key = self._strongly_connected(axis, in_place[1:])
                if whole is True or without_key is True:
                    continue
                options = [lit for lit in (whole, without_key) if lit is not False]
                m.AddBoolOr(options)
                if whole is not False:
                    # Implied: along the axis of its slide the key is not blocked one way, so the
                    # graph with the key cannot be strongly connected.
                    for sign in range(2):
                        m.AddImplication(self.direction[stage][2 * axis + sign], whole.Not())

    def _strongly_connected(self, axis: int, nodes: list[int]):
        """A literal implying that the blocking graph along ``axis`` on ``nodes`` is strongly connected
        (True for one node, False when it cannot be).

        Every node but the root (the last piece) is reached from the root along edges, and reaches it:
        each chooses a parent with an edge from it (forward) or to it (backward) and a smaller level
        (an integer), so the parents form two trees rooted at the root. This takes about n^2 literals
        per tree, where step-by-step reachability takes n^3."""
        m = self.model
        edges = self.blocks[axis]
        if len(nodes) == 1:
            return True
        root = nodes[-1]
        result = m.NewBoolVar("")
        for forward in (True, False):
            level = {n: (0 if n == root else m.NewIntVar(1, len(nodes) - 1, "")) for n in nodes}
            for n in nodes:
                if n == root:
                    continue
                parents = []
                for q in nodes:
                    if q == n:
                        continue
                    edge = edges.get((q, n) if forward else (n, q), False)
                    if edge is False:
                        continue
                    parent = m.NewBoolVar("")
                    if edge is not True:
                        m.AddImplication(parent, edge)
                    if q != root:
                        m.Add(level[q] < level[n]).OnlyEnforceIf(parent)
                    parents.append(parent)
                if not parents:
                    return False
                m.AddBoolOr([result.Not(), *parents])
        return result

    def _connected(self) -> None:
        """Every free piece is 6-connected: one root each, and every other voxel has a parent neighbour in
        its piece with a smaller level. (Pinned pieces come connected from the puzzle they were cut in.)"""
        m, cells = self.model, self.cells
        free_pieces = range(self.first_free, self.pieces)
        voxels = self.free
        is_free = np.zeros(cells.count, dtype=bool)
        is_free[voxels] = True
        level = {v: m.NewIntVar(0, len(voxels) - 1, "") for v in voxels}
        roots = {v: {p: m.NewBoolVar("") for p in free_pieces} for v in voxels}
        for p in free_pieces:
            m.AddExactlyOne([roots[v][p] for v in voxels])
            for v in voxels:
                m.AddImplication(roots[v][p], self.member[v][p])
            # The root is the piece's first voxel, so the solver does not try every voxel of a piece as its
            # root (this made the proofs about three times faster). ``earlier`` is implied by any earlier
            # voxel of the piece, and a root has none.
            earlier = None
            for v in voxels:
                if earlier is not None:
                    m.AddImplication(roots[v][p], earlier.Not())
                seen = m.NewBoolVar("")
                m.AddImplication(self.member[v][p], seen)
                if earlier is not None:
                    m.AddImplication(earlier, seen)
                earlier = seen
        for v in voxels:
            parents = []
            for e in range(6):
                u = int(cells.neighbour[v, e])
                if u < 0 or not is_free[u]:
                    continue
                parent = m.NewBoolVar("")
                parents.append(parent)
                m.Add(level[u] + 1 <= level[v]).OnlyEnforceIf(parent)
                for p in free_pieces:
                    m.AddBoolOr([parent.Not(), self.member[v][p].Not(), self.member[u][p]])
            m.AddExactlyOne(parents + list(roots[v].values()))
