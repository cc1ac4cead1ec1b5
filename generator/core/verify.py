"""Independent checks that a puzzle is what it claims to be: a partition, connected, disassemblable, and
recursively interlocking.

Written from the definitions alone, sharing no code with the partitioner, so that a bug there cannot
hide itself here.

Interlocking follows DESIA (Wang, Song, Pauly 2018). For an axis direction ``d`` the *blocking graph*
``G(d)`` has an edge ``i -> j`` when piece ``j`` blocks piece ``i`` moving along ``d``: a voxel of ``i``
has its face neighbour in direction ``d`` in ``j``. ``G(-d)`` is ``G(d)`` reversed, so the three graphs
``G(+x)``, ``G(+y)``, ``G(+z)`` say everything. A set of pieces ``S`` can move along ``d`` exactly when
no edge leaves ``S`` in ``G(d)``, so a graph that is strongly connected lets nothing move along its axis,
and one with exactly two strongly connected components lets one component and its complement move
apart. An assembly is interlocking with key ``k`` when along every axis either nothing moves or the only
thing that moves is ``{k}`` against the rest, and ``{k}`` moves along at least one direction.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse
from scipy import ndimage
from scipy.sparse.csgraph import connected_components

from ..errors import BadInputError
from ..puzzle import DIRECTION_NAMES, DIRECTIONS, DisassemblyStep
from ..puzzle_file import read_puzzle_json

#: The three graph directions; the negative ones are these reversed.
GRAPH_DIRECTIONS: tuple[str, ...] = tuple(d.name for d in DIRECTIONS if d.sign > 0)
_AXIS = {"x": 0, "y": 1, "z": 2}
_SIX = ndimage.generate_binary_structure(3, 1)


@dataclass(frozen=True)
class Check:
    """One verification result: ``detail`` is a single line with the numbers behind ``ok``."""

    name: str
    ok: bool
    detail: str


# --------------------------------------------------------------------------------------------------
# blocking graphs


def _contact_pairs(labels: np.ndarray) -> list[np.ndarray]:
    """Per axis, the unique ``(a, b)`` rows such that a voxel of ``a`` has its +axis neighbour in ``b``.

    Found by comparing the label array with itself shifted by one cell; empty cells (0) block nothing.
    """
    labels = np.asarray(labels, dtype=np.int64)
    base = int(labels.max(initial=0)) + 1
    out = []
    for axis in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis] = slice(None, -1)
        hi[axis] = slice(1, None)
        a = labels[tuple(lo)]
        b = labels[tuple(hi)]
        touching = (a != b) & (a > 0) & (b > 0)
        codes = np.unique(a[touching] * base + b[touching])
        out.append(np.stack([codes // base, codes % base], axis=1))
    return out


@dataclass(frozen=True)
class _Graph:
    """A blocking graph as a CSR matrix plus its edge lists (node indices into the piece list)."""

    matrix: scipy.sparse.csr_matrix
    src: np.ndarray
    dst: np.ndarray


def _graphs(pairs: list[np.ndarray], pieces: np.ndarray, size: int) -> list[_Graph]:
    """The three blocking graphs over sorted ``pieces`` (node ``n`` is ``pieces[n]``); others are absent."""
    index = np.full(size, -1, dtype=np.int64)
    index[pieces] = np.arange(len(pieces))
    n = len(pieces)
    graphs = []
    for axis_pairs in pairs:
        src = index[axis_pairs[:, 0]]
        dst = index[axis_pairs[:, 1]]
        keep = (src >= 0) & (dst >= 0)
        src, dst = src[keep], dst[keep]
        order = np.lexsort((dst, src))
        src, dst = src[order], dst[order]
        indptr = np.searchsorted(src, np.arange(n + 1)).astype(np.int32)
        matrix = scipy.sparse.csr_matrix((np.ones(len(src), dtype=np.int8), dst.astype(np.int32), indptr),
                                         shape=(n, n))
        graphs.append(_Graph(matrix, src, dst))
    return graphs


def blocking_graphs(labels: np.ndarray, pieces: Sequence[int]) -> dict[str, scipy.sparse.csr_matrix]:
    """The DESIA blocking graphs ``G(+x)``, ``G(+y)``, ``G(+z)`` of the given pieces.

    Node ``n`` of each graph is ``pieces[n]``; an edge ``n -> m`` means piece ``pieces[m]`` blocks piece
    ``pieces[n]`` moving along that direction (a voxel of one has its face neighbour that way in the
    other). Pieces not listed are treated as already removed: they block nothing.
    """
    labels = np.asarray(labels)
    ids = np.asarray(list(pieces), dtype=np.int64)
    if len(np.unique(ids)) != len(ids):
        raise ValueError(f"pieces must be distinct, got {list(pieces)}")
    size = max(int(labels.max(initial=0)), int(ids.max(initial=0))) + 1
    order = np.argsort(ids, kind="stable")
    graphs = _graphs(_contact_pairs(labels), ids[order], size)
    # Back to the caller's node order.
    rank = np.empty(len(ids), dtype=np.int64)
    rank[order] = np.arange(len(ids))
    return {name: g.matrix[rank][:, rank].tocsr() for name, g in zip(GRAPH_DIRECTIONS, graphs)}


def _ids_text(ids: Sequence[int], limit: int = 8) -> str:
    ids = sorted(int(i) for i in ids)
    shown = ", ".join(str(i) for i in ids[:limit])
    if len(ids) > limit:
        shown += f", ... ({len(ids)} pieces)"
    return "{" + shown + "}"


def _motion_problem(graphs: Sequence[_Graph], pieces: np.ndarray, key: int,
                    anchor: int | None) -> str | None:
    """Why the assembly is not interlocking with ``key`` as its only movable part, or None if it is.

    ``anchor`` is the piece that stays to the end; a movable group is described as the side without it
    (as the smaller side when there is no anchor).
    """
    n = len(pieces)
    k = int(np.flatnonzero(pieces == key)[0])
    worst: tuple | None = None
    key_moves = False
    for graph, name in zip(graphs, GRAPH_DIRECTIONS):
        count, comp = connected_components(graph.matrix, directed=True, connection="strong")
        if count == 1:
            continue
        key_alone = np.count_nonzero(comp == comp[k]) == 1
        if count == 2 and key_alone:
            key_moves = True
            continue
        # Condensation: a sink component can move along +d, a source component along -d.
        cs, cd = comp[graph.src], comp[graph.dst]
        between = cs != cd
        sizes = np.bincount(comp, minlength=count)
        has_out = np.zeros(count, dtype=bool)
        has_in = np.zeros(count, dtype=bool)
        has_out[cs[between]] = True
        has_in[cd[between]] = True
        allowed = ((sizes == 1) & (np.arange(count) == comp[k])) | ((sizes == n - 1) & (np.arange(count) != comp[k]))
        if anchor is not None and anchor in pieces:
            flip = np.arange(count) == comp[int(np.flatnonzero(pieces == anchor)[0])]
        else:
            flip = sizes * 2 > n
        moving_size = np.where(flip, n - sizes, sizes)
        for free, sign in ((~has_out, "+"), (~has_in, "-")):
            candidates = np.flatnonzero(free & ~allowed)
            if len(candidates) == 0:
                continue
            c = int(candidates[np.argmin(moving_size[candidates])])  # smallest group, then lowest index
            opposite = "-" if sign == "+" else "+"
            direction = (opposite if flip[c] else sign) + name[1]
            rank = (int(moving_size[c]), direction, c, comp, bool(flip[c]))
            if worst is None or rank[:3] < worst[:3]:
                worst = rank
    if worst is not None:
        _, direction, c, comp, flip = worst
        moving = [int(p) for p in pieces[(comp == c) != flip]]
        if len(moving) == 1:
            return f"piece {moving[0]} (not the key {key}) can move along {direction}"
        return f"pieces {_ids_text(moving)} can move together along {direction}"
    if not key_moves:
        return f"nothing can move, not even the key {key} (the pieces are deadlocked)"
    return None


def is_interlocking(labels: np.ndarray, pieces: Sequence[int], key: int) -> bool:
    """Whether the listed pieces interlock with ``key`` as their only movable part.

    True when the only sets of pieces that can translate infinitesimally away from the rest (along
    any of the six directions) are ``{key}`` and its complement, and ``{key}`` can move along at least
    one direction. Pieces of ``labels`` not in ``pieces`` are treated as removed.
    """
    labels = np.asarray(labels)
    ids = np.asarray(sorted({int(p) for p in pieces}), dtype=np.int64)
    if int(key) not in set(ids.tolist()):
        raise ValueError(f"key {key} is not one of the pieces {_ids_text(ids)}")
    size = max(int(labels.max(initial=0)), int(ids.max(initial=0))) + 1
    graphs = _graphs(_contact_pairs(labels), ids, size)
    return _motion_problem(graphs, ids, int(key), None) is None


def _key_can_move(graphs: Sequence[_Graph], pieces: np.ndarray, key: int, direction: str) -> bool:
    """Whether ``{key}`` alone can move infinitesimally along ``direction`` (no blocking edge)."""
    graph = graphs[_AXIS[direction[1]]]
    k = int(np.flatnonzero(pieces == key)[0])
    ends = graph.src if direction[0] == "+" else graph.dst
    return not (ends == k).any()


# --------------------------------------------------------------------------------------------------
# the checks


def _not_checked(names: Sequence[str], why: str) -> list[Check]:
    return [Check(name, False, f"not checked: {why}") for name in names]


def _partition_check(labels: np.ndarray, filled: np.ndarray | None) -> tuple[Check, np.ndarray | None]:
    """The partition check and the sorted piece ids (None when the labels cannot be used at all)."""
    if labels.ndim != 3 or not np.issubdtype(labels.dtype, np.integer):
        return Check("partition", False, f"labels must be a 3-D integer array, got shape {labels.shape} "
                                         f"of {labels.dtype}"), None
    if labels.size and labels.min() < 0:
        bad = tuple(int(v) for v in np.argwhere(labels < 0)[0])
        return Check("partition", False, f"{int((labels < 0).sum())} voxels have a negative label "
                                         f"(first at {bad}: {int(labels[bad])})"), None
    ids = np.unique(labels)
    ids = ids[ids > 0].astype(np.int64)
    if len(ids) == 0:
        return Check("partition", False, "no voxel belongs to a piece"), None
    count = int((labels > 0).sum())
    problems = []
    k = int(ids[-1])
    if len(ids) != k:
        # The first few missing ids lie within 1..len(ids)+8; never enumerate up to a huge largest id.
        first = np.setdiff1d(np.arange(1, min(k, len(ids) + 8) + 1), ids)[:8].tolist()
        shown = _ids_text(first)
        if k - len(ids) > len(first):
            shown = shown[:-1] + f", ... ({k - len(ids)} ids)}}"
        problems.append(f"piece ids are not exactly 1..{len(ids)}: {len(ids)} pieces with largest id {k}, "
                        f"missing {shown}")
    if filled is not None:
        filled = np.asarray(filled, dtype=bool)
        if filled.shape != labels.shape:
            problems.append(f"filled has shape {filled.shape} but labels have {labels.shape}")
        else:
            lost = filled & (labels == 0)
            extra = ~filled & (labels > 0)
            if lost.any():
                first = tuple(int(v) for v in np.argwhere(lost)[0])
                problems.append(f"{int(lost.sum())} of {int(filled.sum())} filled voxels are in no piece "
                                f"(first at {first})")
            if extra.any():
                first = tuple(int(v) for v in np.argwhere(extra)[0])
                problems.append(f"{int(extra.sum())} empty voxels are labelled (first at {first}, "
                                f"piece {int(labels[first])})")
    if problems:
        return Check("partition", False, "; ".join(problems)), ids
    if filled is not None:
        return Check("partition", True, f"every one of {count} filled voxels is in exactly one of {len(ids)} "
                                        f"pieces (ids 1..{len(ids)}) and no empty voxel is labelled"), ids
    return Check("partition", True, f"{count} voxels in {len(ids)} pieces with ids exactly 1..{len(ids)}"), ids


def _connected_check(labels: np.ndarray, ids: np.ndarray) -> Check:
    boxes = ndimage.find_objects(labels)
    split = []
    for pid in ids:
        box = boxes[pid - 1]
        _, parts = ndimage.label(labels[box] == pid, structure=_SIX)
        if parts != 1:
            split.append((int(pid), int(parts)))
    if split:
        pid, parts = split[0]
        more = f" ({len(split)} pieces are split: {_ids_text([p for p, _ in split])})" if len(split) > 1 else ""
        return Check("connected", False, f"piece {pid} has {parts} separate parts{more}")
    return Check("connected", True, f"each of the {len(ids)} pieces is one 6-connected part")


def _steps_problem(steps: Sequence[DisassemblyStep], ids: np.ndarray) -> str | None:
    """A structural problem of the step list that makes its stages undefined, or None."""
    known = set(ids.tolist())
    first: dict[int, int] = {}
    for s, step in enumerate(steps, start=1):
        if not isinstance(step.piece, (int, np.integer)) or int(step.piece) not in known:
            return f"step {s}: {step.piece!r} is not a piece id"
        if step.direction not in DIRECTION_NAMES:
            return f"step {s}: unknown direction {step.direction!r} (expected one of {' '.join(DIRECTION_NAMES)})"
        if int(step.piece) in first:
            return f"step {s}: piece {step.piece} is removed again (already at step {first[int(step.piece)]})"
        first[int(step.piece)] = s
    return None


def _ray_hit(labels: np.ndarray, alive: np.ndarray, box: tuple[slice, ...], piece: int,
             direction: str) -> tuple[int, tuple[int, ...]] | None:
    """The first remaining piece (and its voxel) on a ray from a voxel of ``piece`` along ``direction``."""
    axis = _AXIS[direction[1]]
    region = list(box)
    if direction[0] == "+":
        region[axis] = slice(box[axis].start, labels.shape[axis])
    else:
        region[axis] = slice(0, box[axis].stop)
    sub = labels[tuple(region)]
    mine = sub == piece
    others = alive[sub] & ~mine
    if direction[0] == "-":
        mine = np.flip(mine, axis)
    shadow = np.logical_or.accumulate(mine, axis=axis)
    if direction[0] == "-":
        shadow = np.flip(shadow, axis)
    hit = shadow & others
    if not hit.any():
        return None
    where = np.argwhere(hit)
    # Report the blocker nearest to the moving piece.
    order = where[:, axis] if direction[0] == "+" else -where[:, axis]
    local = where[int(np.argmin(order))]
    voxel = tuple(int(local[a] + region[a].start) for a in range(3))
    return int(labels[voxel]), voxel


def _disassembly_check(labels: np.ndarray, ids: np.ndarray, steps: Sequence[DisassemblyStep],
                       structural: str | None) -> Check:
    k = len(ids)
    problems = []
    if len(steps) != k - 1:
        problems.append(f"{len(steps)} steps for {k} pieces, expected {k - 1}")
    if structural is not None:
        problems.append(structural)
        return Check("disassembly", False, "; ".join(problems))
    boxes = ndimage.find_objects(labels)
    alive = np.zeros(int(labels.max()) + 1, dtype=bool)
    alive[ids] = True
    hits = []
    for s, step in enumerate(steps, start=1):
        piece = int(step.piece)
        hit = _ray_hit(labels, alive, boxes[piece - 1], piece, step.direction)
        if hit is not None:
            other, voxel = hit
            hits.append(f"stage {s} ({k - s + 1} pieces left): piece {piece} sliding {step.direction} "
                        f"hits piece {other} at voxel {voxel}")
        alive[piece] = False
    if hits:
        more = f" ({len(hits)} of {len(steps)} steps collide)" if len(hits) > 1 else ""
        problems.append(hits[0] + more)
    if problems:
        return Check("disassembly", False, "; ".join(problems))
    stays = [int(p) for p in ids if alive[p]]
    return Check("disassembly", True, f"each of the {len(steps)} steps slides its piece to infinity without "
                                      f"touching the pieces still in place; piece {stays[0]} stays")


def _interlocking_check(labels: np.ndarray, ids: np.ndarray, steps: Sequence[DisassemblyStep],
                        structural: str | None) -> Check:
    if structural is not None:
        return Check("interlocking", False, f"not checked: {structural}")
    return stages_interlocking_check(_contact_pairs(labels), ids, steps)


def stages_interlocking_check(pairs: Sequence[np.ndarray], ids: np.ndarray, steps: Sequence[DisassemblyStep],
                              name: str = "interlocking") -> Check:
    """The DESIA test at every stage of ``steps``, on blocking contacts given as edge lists.

    ``pairs[axis]`` is an ``(e, 2)`` integer array of rows ``(a, b)``: piece ``b`` blocks piece ``a``
    moving along +axis (axis 0, 1, 2 = x, y, z); ``ids`` are the sorted piece ids and ``steps`` a
    structurally valid step list (see :func:`verify_puzzle`). Every stage with 3 or more pieces left must
    be interlocking with the piece removed next as its only movable part, free along its own direction.
    Returns one Check called ``name``. :mod:`interlock.core.verify_geometry` calls this with contacts
    measured on the printed meshes.
    """
    ids = np.asarray(ids, dtype=np.int64)
    k = len(ids)
    pairs = [np.asarray(p, dtype=np.int64).reshape(-1, 2) for p in pairs]
    size = int(max(ids.max(initial=0), max((int(p.max(initial=0)) for p in pairs), default=0))) + 1
    removed = {int(s.piece) for s in steps}
    stays = [int(p) for p in ids if int(p) not in removed]
    anchor = stays[0] if len(stays) == 1 else None
    present = ids.copy()
    failures = []
    checked = 0
    for s, step in enumerate(steps, start=1):
        left = len(present)
        key = int(step.piece)
        if left >= 3:
            checked += 1
            graphs = _graphs(pairs, present, size)
            problem = _motion_problem(graphs, present, key, anchor)
            if problem is None and not _key_can_move(graphs, present, key, step.direction):
                problem = f"the key {key} cannot move along its direction {step.direction}"
            if problem is not None:
                failures.append(f"stage {s} ({left} pieces left, key {key}): {problem}")
        present = present[present != key]
    if failures:
        more = f" ({len(failures)} of {checked} stages fail)" if len(failures) > 1 else ""
        return Check(name, False, failures[0] + more)
    if checked == 1:
        return Check(name, True, f"the one stage with 3 or more pieces left ({k} pieces) is "
                                 f"interlocking, with the piece removed next as its only movable part")
    if checked == 0:
        return Check(name, True, f"no stage has 3 or more pieces ({k} pieces): nothing interlocks "
                                 f"and nothing needs to")
    return Check(name, True, f"all {checked} stages with 3 or more pieces left ({k} down to "
                             f"{k - checked + 1}) are interlocking, each with the piece removed "
                             f"next as its only movable part")


def verify_puzzle(labels: np.ndarray, disassembly: Sequence[DisassemblyStep],
                  filled: np.ndarray | None = None) -> list[Check]:
    """Check a puzzle from its definitions; returns the ``partition``, ``connected``, ``disassembly``
    and ``interlocking`` checks, in that order.

    - partition: piece ids are exactly 1..K and, when ``filled`` is given, every filled voxel is in a
      piece and no empty voxel is;
    - connected: every piece is one 6-connected part;
    - disassembly: K-1 steps, each piece at most once, valid directions, and every step slides its
      piece to infinity without any voxel of a piece still in place lying on its path;
    - interlocking: every stage with 3 or more pieces left is interlocking (DESIA blocking graphs) with
      the piece removed next as its only movable part.
    """
    labels = np.asarray(labels)
    names = ("connected", "disassembly", "interlocking")
    partition, ids = _partition_check(labels, filled)
    if ids is None:
        return [partition, *_not_checked(names, "the labels cannot be used")]
    if ids[-1] > max(labels.size, 1 << 16):
        # The checks index arrays by piece id; ids this sparse would need memory far beyond the grid's.
        return [partition, *_not_checked(names, f"piece ids up to {int(ids[-1])} are too sparse")]
    steps = list(disassembly)
    labels = labels.astype(np.int64, copy=False)
    structural = _steps_problem(steps, ids)
    return [
        partition,
        _connected_check(labels, ids),
        _disassembly_check(labels, ids, steps, structural),
        _interlocking_check(labels, ids, steps, structural),
    ]


# --------------------------------------------------------------------------------------------------
# a finished puzzle folder

#: STL stores float32 coordinates, so each vertex may be off by |x| * 2^-24 per axis, under |x| * 2^-23
#: in all; the volume then by at most (surface area) * |x| * 2^-23.
_FLOAT32_STEP = 2.0**-23


def _manifold(mesh) -> "object | None":
    """``mesh`` as a manifold3d solid, or None when it is not a closed 2-manifold."""
    import manifold3d

    solid = manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
                                                tri_verts=np.asarray(mesh.faces, dtype=np.uint32)))
    return None if solid.status() != manifold3d.Error.NoError or solid.is_empty() else solid


def _shape_problem(mesh, cells: np.ndarray, pitch: float, clearance: float, origin: np.ndarray,
                   slack: float, solids: dict | None, pid: int, engraving=None,
                   fills: np.ndarray | None = None) -> str | None:
    """Why ``mesh`` is not the piece its voxels and the clearance define, or None.

    The exact piece is :func:`interlock.solids.erosion.piece_mesh` (the voxels' union shrunk by the
    clearance). The volume of the symmetric difference ``vol(A) + vol(B) - 2 vol(A & B)`` is zero for the
    same solid and at least the volume of what differs otherwise, so a mirrored or turned piece, or a box
    of equal volume, fails while float32 rounding of the STL (``slack``) passes.
    """
    from ..solids.erosion import piece_mesh

    found = _manifold(mesh)
    if found is None:
        return "not a closed 2-manifold solid"
    exact = piece_mesh(cells, pitch, clearance, origin, fills)
    if engraving is not None:  # --labels (issue 20): the piece with its number cut out
        from ..solids.labels import engrave_mesh

        exact = engrave_mesh(exact, engraving, pitch, clearance, origin)
    expected = _manifold(exact)
    if expected is None:  # pragma: no cover - piece_mesh always gives a closed solid
        return "its voxels give no solid to compare with"
    common = (found ^ expected).volume()
    difference = found.volume() + expected.volume() - 2.0 * common
    allowed = max(1e-6 * expected.volume(), 4.0 * slack)
    if difference > allowed:
        return (f"its shape differs from the piece its {len(cells)} voxels define at clearance {clearance:g} mm "
                f"by {difference:.6g} mm^3 (symmetric difference, allowed {allowed:.2g}); was the file replaced?")
    if solids is not None:
        solids[pid] = found
    return None


def _near_pairs(labels: np.ndarray) -> set[tuple[int, int]]:
    """Pairs of pieces (a < b) with two cells that share a face, an edge or a corner."""
    lab = np.pad(np.asarray(labels, dtype=np.int64), 1)
    pairs: set[tuple[int, int]] = set()
    core = lab[1:-1, 1:-1, 1:-1]
    for d in np.ndindex(3, 3, 3):
        if d == (1, 1, 1):
            continue
        other = lab[d[0]:d[0] + core.shape[0], d[1]:d[1] + core.shape[1], d[2]:d[2] + core.shape[2]]
        hit = (core > 0) & (other > 0) & (core < other)
        pairs.update(zip(core[hit].tolist(), other[hit].tolist()))
    return pairs


def _gaps_check(solids: dict, labels: np.ndarray, clearance: float, pitch: float) -> Check:
    """Pieces that face each other stay ``2 * clearance`` apart, and every two pieces at least ``clearance``.

    The faces: a piece moved by just under ``2 * clearance`` along any axis overlaps no other piece in volume
    (a gap narrower than that between faces that face each other would overlap). Everywhere: manifold3d's
    ``min_gap`` between pieces whose cells meet at least at a corner (a slit closed by
    :func:`interlock.solids.erosion.contact_fills` may come that close, diagonally, to another piece).
    """
    pairs = _near_pairs(labels)
    wanted = 2.0 * clearance
    tolerance = 1e-4 * pitch
    worst = None
    faces = None
    shift = wanted - 2 * tolerance
    for a, b in sorted(pairs):
        if a not in solids or b not in solids:
            continue
        gap = solids[a].min_gap(solids[b], 2.0 * wanted)
        if gap < clearance - tolerance and (worst is None or gap < worst[0]):
            worst = (gap, a, b)
        if gap < wanted - tolerance and faces is None:
            for axis in range(3):
                for sign in (-1.0, 1.0):
                    v = [0.0, 0.0, 0.0]
                    v[axis] = sign * shift
                    moved = solids[b].translate(v)
                    overlap = solids[a] ^ moved
                    if overlap.volume() > tolerance * pitch * pitch:
                        faces = (a, b, "xyz"[axis])
    if worst is not None:
        return Check("gaps", False, f"pieces {worst[1]} and {worst[2]} are only {worst[0]:.6g} mm apart, less than "
                                    f"the clearance ({clearance:g} mm)")
    if faces is not None:
        return Check("gaps", False, f"pieces {faces[0]} and {faces[1]} face each other along {faces[2]} less than "
                                    f"twice the clearance ({wanted:g} mm) apart")
    return Check("gaps", True, f"all {len(pairs)} pairs of neighbouring pieces face each other at least {wanted:g} mm "
                               f"apart and come nowhere closer than {clearance:g} mm")


def _mesh_check(folder: Path, piece: dict, origin: np.ndarray, pitch: float, clearance: float | None = None,
                solids: dict | None = None, engraving=None,
                fills: np.ndarray | None = None) -> Check:
    pid = piece["id"]
    name = piece.get("files", {}).get("stl")
    if name is None:
        return Check("meshes", False, f"piece {pid}: puzzle.json lists no mesh (files.stl)")
    label = f"piece {pid} ({name})"
    from ..safe_paths import LeavesFolderError, NotRegularFileError, read_inside

    try:
        data = read_inside(folder, name)
    except LeavesFolderError:
        return Check("meshes", False, f"{label}: the path leaves the puzzle folder (absolute, '..' or a link)")
    except NotRegularFileError:
        return Check("meshes", False, f"{label}: not a regular file")
    except FileNotFoundError:
        return Check("meshes", False, f"{label}: file not found")
    except OSError as err:
        return Check("meshes", False, f"{label}: cannot be read ({err.strerror or err})")
    try:
        import io

        import trimesh

        mesh = trimesh.load(io.BytesIO(data), file_type="stl", force="mesh")
    except Exception as err:  # noqa: BLE001 - any loader failure is a failed check, never a crash
        return Check("meshes", False, f"{label}: cannot be loaded ({type(err).__name__}: "
                                      f"{' '.join(str(err).split())[:80]})")
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        return Check("meshes", False, f"{label}: holds no triangles")
    if not mesh.is_watertight:
        return Check("meshes", False, f"{label}: not watertight ({len(mesh.faces)} faces)")
    if not mesh.is_volume:
        return Check("meshes", False, f"{label}: watertight but not a valid volume (winding or orientation)")
    volume = float(mesh.volume)
    extent = float(np.abs(mesh.vertices).max())
    slack = float(mesh.area) * extent * _FLOAT32_STEP
    parts = [f"{len(mesh.faces)} faces, watertight, volume {volume:.6g} mm^3"]
    if "volume" in piece:
        expected = float(piece["volume"])
        less = ""
        if engraving is not None and clearance is not None:  # --labels: the recorded volume is before the cut
            expected -= engraving.volume(pitch, clearance)
            less = f" less the engraved '{engraving.text}' ({engraving.volume(pitch, clearance):.4g} mm^3)"
        tolerance = max(1e-6 * abs(expected), slack)
        if abs(volume - expected) > tolerance:
            return Check("meshes", False, f"{label}: volume {volume:.9g} mm^3 differs from puzzle.json's "
                                          f"{expected:.9g} by {abs(volume - expected) / expected:.2e} "
                                          f"(allowed {tolerance / expected:.1e})")
        parts.append(f"matching puzzle.json's {float(piece['volume']):.6g}{less}")
    voxels = np.asarray(piece["voxels"], dtype=np.int64)
    lo = origin + pitch * voxels.min(axis=0)
    hi = origin + pitch * (voxels.max(axis=0) + 1)
    room = extent * _FLOAT32_STEP + 1e-9 * pitch
    below = lo - room - mesh.bounds[0]
    above = mesh.bounds[1] - hi - room
    if (below > 0).any() or (above > 0).any():
        by = float(max(below.max(), above.max()) + room)
        return Check("meshes", False, f"{label}: sticks out of its voxels' box by {by:.6g} mm")
    parts.append("inside its voxels' box")
    if clearance is not None:
        problem = _shape_problem(mesh, voxels, pitch, clearance, origin, slack, solids, pid, engraving, fills)
        if problem is not None:
            return Check("meshes", False, f"{label}: {problem}")
        parts.append("the shape its voxels define")
    return Check("meshes", True, f"{label}: " + ", ".join(parts))


def verify_directory(path: Path) -> list[Check]:
    """Verify a puzzle folder (or its ``puzzle.json``), for ``interlock verify DIR``.

    Reads ``puzzle.json``, re-runs :func:`verify_puzzle` on it, and checks each piece mesh it lists
    (``files.stl``): present, loadable, watertight, a valid volume, of the volume recorded in the file
    (to 1e-6 relative, or the float32 rounding of STL coordinates when that is larger), and inside the
    bounding box of the piece's voxels. One Check per item; bad data gives failed checks, not errors.
    When ``puzzle.json`` says ``"surface": "smooth"`` the geometric checks of
    :func:`interlock.core.verify_geometry.verify_smooth` follow (the model, the pieces inside it and inside
    their cells, coverage, gaps, sweeps and interlocking of the printed meshes).
    """
    path = Path(path)
    file = path / "puzzle.json" if path.is_dir() else path
    try:
        record = read_puzzle_json(file)
    except BadInputError as err:
        return [Check("puzzle.json", False, str(err))]
    puzzle = record.puzzle
    shape = "x".join(str(s) for s in puzzle.labels.shape)
    checks = [Check("puzzle.json", True, f"{file}: {len(record.pieces)} pieces on a {shape} grid of pitch "
                                         f"{puzzle.pitch:g} mm, clearance {record.clearance:g} mm")]
    checks += verify_puzzle(puzzle.labels, puzzle.disassembly)
    origin = np.asarray(puzzle.origin, dtype=float)
    pieces = sorted(record.pieces, key=lambda p: p["id"])
    if not any("stl" in p.get("files", {}) for p in pieces):
        checks.append(Check("meshes", False, f"none of the {len(pieces)} pieces lists a mesh (files.stl)"))
        return checks
    # Piece meshes of a voxel puzzle are compared with the exact solids of their voxels; smooth pieces carry the
    # model's surface, so their printed geometry is checked by its own verifier.
    smooth = record.raw.get("surface") == "smooth"
    exact = not smooth and 0 < record.clearance < puzzle.pitch / 2
    solids: dict = {}
    engravings: dict = {}
    labels_record = (record.raw.get("generator") or {}).get("labels") if isinstance(record.raw.get("generator"),
                                                                                    dict) else None
    if exact and labels_record:  # --labels (issue 20): the meshes carry engraved numbers
        from ..solids.labels import recorded_engravings

        try:
            engravings = recorded_engravings(labels_record, puzzle.labels, puzzle.pitch, record.clearance)
        except ValueError as err:
            checks.append(Check("labels", False, str(err)))
            return checks
        checks.append(Check("labels", True, f"{len(engravings)} engraved piece numbers re-derived from the voxels"))
    from ..solids.erosion import contact_fills

    fills = contact_fills(puzzle.labels) if exact else {}
    meshes = [_mesh_check(file.parent, piece, origin, puzzle.pitch, record.clearance if exact else None, solids,
                          engravings.get(piece["id"]), fills.get(piece["id"])) for piece in pieces]
    checks += meshes
    if exact and all(c.ok for c in meshes) and len(solids) == len(pieces):
        checks.append(_gaps_check(solids, puzzle.labels, record.clearance, puzzle.pitch))
    if smooth:
        from .verify_geometry import verify_smooth

        checks += verify_smooth(record, file.parent)
    return checks


def volumes_check(record) -> Check:
    """Each recorded piece volume against the exact eroded volume of the piece's voxels.

    ``verify_directory`` compares each mesh with the recorded volume; this ties the recorded volume to
    the voxel lists, so a voxel moved from one piece to another by hand no longer passes.
    """
    from ..solids.erosion import contact_fills, eroded_volume

    pitch, clearance = record.puzzle.pitch, record.clearance
    if not 0 < clearance < pitch / 2:
        return Check("volumes", False, f"clearance {clearance:g} mm is not between 0 and half the pitch "
                                       f"{pitch:g} mm, so the pieces have no printable shape")
    recorded = [p for p in sorted(record.pieces, key=lambda p: p["id"]) if "volume" in p]
    fills = contact_fills(record.puzzle.labels) if record.raw.get("surface") != "smooth" else {}
    for piece in recorded:
        cells = np.asarray(piece["voxels"], dtype=np.int64)
        expected = eroded_volume(cells, pitch, clearance, fills.get(piece["id"]))
        if abs(expected - float(piece["volume"])) > 1e-9 * max(abs(expected), 1.0):
            return Check("volumes", False, f"piece {piece['id']}: its {len(cells)} voxels give {expected:.9g} mm^3 "
                                           f"at clearance {clearance:g} mm, but puzzle.json records "
                                           f"{float(piece['volume']):.9g} mm^3 (were its voxels edited?)")
    if not recorded:
        return Check("volumes", False, f"none of the {len(record.pieces)} pieces records its volume")
    return Check("volumes", True, f"the recorded volumes of all {len(recorded)} pieces match their voxels "
                                  f"at clearance {clearance:g} mm")
