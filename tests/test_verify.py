"""The independent verifier, on assemblies built by hand as small label arrays, and against brute force."""

from __future__ import annotations

import itertools
from pathlib import Path

import manifold3d
import numpy as np
import pytest
import trimesh
from conftest import three_piece
from hypothesis import given, settings
from hypothesis import strategies as st

from interlock.core.verify import Check, blocking_graphs, is_interlocking, verify_directory, verify_puzzle
from interlock.puzzle import DIRECTION_NAMES, DIRECTION_VECTORS, DisassemblyStep, Puzzle
from interlock.puzzle_file import puzzle_document, write_puzzle_json

Step = DisassemblyStep


# --------------------------------------------------------------------------------------------------
# hand-built assemblies


def four_piece() -> tuple[np.ndarray, list[DisassemblyStep]]:
    """A 4-piece puzzle: :func:`three_piece` with ids shifted by one, locked by a new key.

    The grid grows to 5x3x4. The old key (now piece 2) escaped along +x through the row y=1, z=2; a
    new key, piece 1 = the column (3, 1, 2)-(3, 1, 3), now stands in that row and blocks it. The base
    (now piece 4) grows around the new key: (3, 1, 1) below it, (3, 0, 2) and (3, 2, 2) beside it,
    and (4, 1, 3) beyond its upper voxel, tied to the base by (4, 1, 1), (4, 0, 2) and (4, 0, 3)...
    with (4, 1, 2) left empty so that piece 2 can still escape along +x once piece 1 is gone.
    Piece 1 moves along +z only (nothing above it); piece 2 is held along +x by piece 1, and the pair
    {1, 2} along +x by (4, 1, 3); every other group is boxed in by the base. Stage 2 is
    :func:`three_piece`, where the extra base cells only block more.
    """
    small, _ = three_piece()
    labels = np.zeros((5, 3, 4), dtype=np.int32)
    labels[:3] = np.where(small > 0, small + 1, 0)
    labels[3, 1, 2] = labels[3, 1, 3] = 1
    for cell in [(3, 1, 1), (3, 0, 2), (3, 2, 2), (4, 1, 3), (4, 1, 1), (4, 0, 2), (4, 0, 3)]:
        assert labels[cell] == 0
        labels[cell] = 4
    return labels, [Step(1, "+z"), Step(2, "+x"), Step(3, "+z")]


def stacked_slabs() -> tuple[np.ndarray, list[DisassemblyStep]]:
    """Three 3x3 slabs stacked along z: piece 1 on top, piece 3 at the bottom."""
    labels = np.zeros((3, 3, 3), dtype=np.int32)
    labels[:, :, 2] = 1
    labels[:, :, 1] = 2
    labels[:, :, 0] = 3
    return labels, [Step(1, "+z"), Step(2, "+z")]


# --------------------------------------------------------------------------------------------------
# brute force, straight from the definition


def movable_splits(labels: np.ndarray, pieces: list[int]) -> set[frozenset]:
    """Every {S, complement} split of ``pieces`` in which S can translate along one of the 6 directions.

    S can move along d iff no voxel of S has its face neighbour in direction d in the complement
    (pieces not listed, and empty cells, block nothing).
    """
    pieces = sorted(pieces)
    present = np.isin(labels, pieces)
    padded_shape = np.array(labels.shape)
    splits = set()
    for size in range(1, len(pieces)):
        for subset in itertools.combinations(pieces, size):
            inside = np.isin(labels, subset)
            rest = np.pad(present & ~inside, 1)
            for vector in DIRECTION_VECTORS.values():
                lo = 1 + np.array(vector)
                neighbour = rest[lo[0]:lo[0] + padded_shape[0], lo[1]:lo[1] + padded_shape[1],
                                 lo[2]:lo[2] + padded_shape[2]]
                if not (inside & neighbour).any():
                    splits.add(frozenset([frozenset(subset), frozenset(pieces) - frozenset(subset)]))
    return splits


def brute_interlocking(labels: np.ndarray, pieces: list[int], key: int) -> bool:
    """Interlocking with ``key``: the only movable split is {key} against the rest."""
    return movable_splits(labels, pieces) == {frozenset([frozenset([key]), frozenset(pieces) - {key}])}


def by_name(checks: list[Check]) -> dict[str, Check]:
    return {c.name: c for c in checks}


# --------------------------------------------------------------------------------------------------
# acceptance


@pytest.mark.parametrize("build", [three_piece, four_piece])
def test_accepts_hand_built_recursive_puzzle(build):
    labels, steps = build()
    checks = verify_puzzle(labels, steps, filled=labels > 0)
    assert [c.name for c in checks] == ["partition", "connected", "disassembly", "interlocking"]
    assert all(c.ok for c in checks), checks
    k = int(labels.max())
    assert f"exactly one of {k} pieces" in checks[0].detail
    assert f"piece {k} stays" in checks[2].detail
    # Brute force agrees stage by stage: each stage of 3+ pieces moves only its key.
    present = list(range(1, k + 1))
    for step in steps:
        if len(present) >= 3:
            assert brute_interlocking(labels, present, step.piece)
            assert is_interlocking(labels, present, step.piece)
        present.remove(step.piece)


def test_accepts_consistently_permuted_ids():
    labels, steps = four_piece()
    new_id = {1: 3, 2: 1, 3: 4, 4: 2}
    lookup = np.array([0, 3, 1, 4, 2])
    permuted = lookup[labels]
    renamed = [Step(new_id[s.piece], s.direction) for s in steps]
    checks = verify_puzzle(permuted, renamed, filled=permuted > 0)
    assert all(c.ok for c in checks), checks
    assert "piece 2 stays" in by_name(checks)["disassembly"].detail
    # The same pieces under new names: only the renamed key moves.
    assert is_interlocking(permuted, [1, 2, 3, 4], 3)
    assert not is_interlocking(permuted, [1, 2, 3, 4], 1)


# --------------------------------------------------------------------------------------------------
# rejection


def test_rejects_stacked_slabs():
    labels, steps = stacked_slabs()
    checks = by_name(verify_puzzle(labels, steps))
    assert checks["partition"].ok and checks["connected"].ok
    assert checks["disassembly"].ok  # each slab does lift off the top...
    interlocking = checks["interlocking"]
    assert not interlocking.ok  # ...but the middle one slides out sideways as well
    assert interlocking.detail.startswith("stage 1 (3 pieces left, key 1): piece 2 (not the key 1) can move along")
    assert not is_interlocking(labels, [1, 2, 3], 1)


def test_rejects_piece_that_slides_out_with_its_neighbour():
    labels, steps = three_piece()
    labels[2, :, 3] = 0  # no cap: key and piece 2 lift out of the well together
    checks = by_name(verify_puzzle(labels, steps))
    assert checks["disassembly"].ok
    assert not checks["interlocking"].ok
    assert checks["interlocking"].detail == ("stage 1 (3 pieces left, key 1): pieces {1, 2} can move together "
                                             "along +z")
    assert frozenset([frozenset({1, 2}), frozenset({3})]) in movable_splits(labels, [1, 2, 3])


def test_rejects_disconnected_piece():
    labels, steps = stacked_slabs()
    labels[1, :, 2] = 0  # the top slab falls apart into two 1x3 bars
    checks = by_name(verify_puzzle(labels, steps))
    assert not checks["connected"].ok
    assert checks["connected"].detail == "piece 1 has 2 separate parts"


def test_rejects_colliding_step():
    labels, _ = three_piece()
    checks = by_name(verify_puzzle(labels, [Step(1, "-x"), Step(2, "+z")]))
    assert not checks["disassembly"].ok
    assert checks["disassembly"].detail == ("stage 1 (3 pieces left): piece 1 sliding -x hits piece 3 at voxel "
                                            "(0, 1, 2)")
    assert not checks["interlocking"].ok
    assert "the key 1 cannot move along its direction -x" in checks["interlocking"].detail


def test_rejects_step_blocked_far_away():
    """A ray test, not a contact test: piece 2 must not pass through the cap two cells above it."""
    labels, _ = three_piece()
    labels[1, 1, 3] = 3  # a cap over the well too, tied to the bar
    checks = by_name(verify_puzzle(labels, [Step(1, "+x"), Step(2, "+z")]))
    assert checks["disassembly"].detail == ("stage 2 (2 pieces left): piece 2 sliding +z hits piece 3 at voxel "
                                            "(1, 1, 3)")


@pytest.mark.parametrize("steps, message", [
    ([Step(1, "+x")], "1 steps for 3 pieces, expected 2"),
    ([Step(1, "+x"), Step(2, "+z"), Step(3, "-z")], "3 steps for 3 pieces, expected 2"),
    ([Step(1, "+x"), Step(1, "+x")], "step 2: piece 1 is removed again (already at step 1)"),
    ([Step(1, "+x"), Step(7, "+z")], "step 2: 7 is not a piece id"),
    ([Step(1, "+x"), Step(2, "up")], "step 2: unknown direction 'up'"),
])
def test_rejects_bad_step_lists(steps, message):
    labels, _ = three_piece()
    checks = by_name(verify_puzzle(labels, steps))
    assert not checks["disassembly"].ok
    assert message in checks["disassembly"].detail


def test_partition_problems():
    labels, steps = three_piece()
    filled = labels > 0
    more = filled.copy()
    more[0, 0, 3] = True
    check = verify_puzzle(labels, steps, filled=more)[0]
    assert not check.ok and check.detail == "1 of 31 filled voxels are in no piece (first at (0, 0, 3))"
    less = filled.copy()
    less[1, 1, 1] = False
    check = verify_puzzle(labels, steps, filled=less)[0]
    assert not check.ok and check.detail == "1 empty voxels are labelled (first at (1, 1, 1), piece 2)"
    gap = np.where(labels == 3, 4, labels)
    check = verify_puzzle(gap, steps)[0]
    assert not check.ok and "missing {3}" in check.detail
    checks = verify_puzzle(labels.astype(float), steps)
    assert not checks[0].ok and all(not c.ok and c.detail.startswith("not checked") for c in checks[1:])


def test_two_pieces_need_no_interlocking():
    labels = np.zeros((2, 1, 1), dtype=np.int32)
    labels[0, 0, 0], labels[1, 0, 0] = 1, 2
    checks = by_name(verify_puzzle(labels, [Step(1, "-x")]))
    assert all(c.ok for c in checks.values())
    assert not by_name(verify_puzzle(labels, [Step(1, "+x")]))["disassembly"].ok


def test_blocking_graphs_edges():
    labels, _ = three_piece()
    graphs = blocking_graphs(labels, [3, 1, 2])  # node 0 = piece 3, node 1 = piece 1, node 2 = piece 2
    edges = {name: sorted(zip(*g.nonzero())) for name, g in graphs.items()}
    # Along +x piece 1 touches nothing (only -x of it is the wall); piece 2 is blocked by the wall.
    assert edges["+x"] == [(0, 1), (0, 2), (2, 0)]
    # Along +z piece 2 is blocked by piece 1, piece 1 by the cap, the base by both.
    assert edges["+z"] == [(0, 1), (0, 2), (1, 0), (2, 1)]
    assert set(graphs) == {"+x", "+y", "+z"}


def test_is_interlocking_rejects_unknown_key():
    labels, _ = three_piece()
    with pytest.raises(ValueError):
        is_interlocking(labels, [1, 2, 3], 4)


# --------------------------------------------------------------------------------------------------
# graph test against brute force


@st.composite
def assemblies(draw):
    shape = draw(st.sampled_from([(2, 3, 3), (3, 3, 3), (3, 2, 2), (1, 3, 4)]))
    k = draw(st.integers(3, 5))
    empty = draw(st.booleans())
    cells = draw(st.lists(st.integers(0 if empty else 1, k), min_size=int(np.prod(shape)),
                          max_size=int(np.prod(shape))))
    labels = np.array(cells, dtype=np.int32).reshape(shape)
    present = sorted(set(np.unique(labels).tolist()) - {0})
    return labels, present


@settings(max_examples=200, deadline=None)
@given(assemblies(), st.data())
def test_graph_test_matches_brute_force(assembly, data):
    labels, present = assembly
    if len(present) < 2:
        return
    pieces = data.draw(st.sets(st.sampled_from(present), min_size=2), label="pieces")
    pieces = sorted(pieces)
    key = data.draw(st.sampled_from(pieces), label="key")
    assert is_interlocking(labels, pieces, key) == brute_interlocking(labels, pieces, key)


def test_graph_test_matches_brute_force_in_both_outcomes():
    """A fixed sweep that must see interlocking and non-interlocking cases, so the agreement means something."""
    rng = np.random.default_rng(20180807)
    outcomes = {True: 0, False: 0}
    for trial in range(80):
        shape = [(2, 3, 3), (3, 3, 3), (2, 2, 3)][trial % 3]
        k = int(rng.integers(3, 6))
        labels = rng.integers(0 if trial % 2 else 1, k + 1, size=shape)
        pieces = sorted(set(np.unique(labels).tolist()) - {0})
        if len(pieces) < 3:
            continue
        for key in pieces:
            expected = brute_interlocking(labels, pieces, key)
            assert is_interlocking(labels, pieces, key) == expected, (labels.tolist(), key)
            outcomes[expected] += 1
    assert outcomes[True] >= 5 and outcomes[False] >= 100, outcomes


@settings(max_examples=100, deadline=None)
@given(assemblies(), st.data())
def test_verify_interlocking_check_matches_brute_force(assembly, data):
    """verify_puzzle's interlocking check is the brute-force test applied to every stage of 3+ pieces."""
    labels, present = assembly
    if len(present) < 3:
        return
    ids = np.zeros(int(labels.max()) + 1, dtype=np.int32)
    ids[present] = np.arange(1, len(present) + 1)
    labels = ids[labels]
    order = data.draw(st.permutations(list(range(1, len(present) + 1))), label="order")
    directions = data.draw(st.lists(st.sampled_from(DIRECTION_NAMES), min_size=len(order) - 1,
                                    max_size=len(order) - 1), label="directions")
    steps = [Step(p, d) for p, d in zip(order, directions)]
    remaining = list(order)
    expected = True
    for step in steps:
        if len(remaining) >= 3:
            expected &= brute_interlocking(labels, remaining, step.piece) and \
                step_is_free(labels, remaining, step)
        remaining.remove(step.piece)
    assert by_name(verify_puzzle(labels, steps))["interlocking"].ok == expected


def step_is_free(labels: np.ndarray, present: list[int], step: DisassemblyStep) -> bool:
    """The key can make the first move along its direction (its neighbour that way is not a present piece)."""
    vector = np.array(DIRECTION_VECTORS[step.direction])
    for voxel in np.argwhere(labels == step.piece):
        n = voxel + vector
        if (n >= 0).all() and (n < labels.shape).all() and labels[tuple(n)] in present \
                and labels[tuple(n)] != step.piece:
            return False
    return True


# --------------------------------------------------------------------------------------------------
# a puzzle folder


def piece_mesh(labels: np.ndarray, piece: int, pitch: float, origin: np.ndarray) -> trimesh.Trimesh:
    """The union of a piece's voxel cubes (no clearance), as a watertight mesh."""
    solid = None
    for voxel in np.argwhere(labels == piece):
        cube = manifold3d.Manifold.cube([pitch] * 3).translate(tuple(origin + pitch * voxel))
        solid = cube if solid is None else solid + cube
    mesh = solid.to_mesh()
    return trimesh.Trimesh(mesh.vert_properties[:, :3], mesh.tri_verts)


def write_folder(folder: Path, pitch: float = 2.0, origin=(10.0, -4.0, 0.5)) -> tuple[np.ndarray, dict]:
    labels, steps = three_piece()
    origin = np.array(origin)
    (folder / "pieces").mkdir(parents=True)
    files, volumes = {}, {}
    for piece in (1, 2, 3):
        name = f"pieces/piece-{piece:02d}.stl"
        piece_mesh(labels, piece, pitch, origin).export(folder / name)
        files[piece] = {"stl": name}
        volumes[piece] = int((labels == piece).sum()) * pitch**3
    puzzle = Puzzle(labels, pitch, origin, tuple(steps), seed=3)
    document = puzzle_document(puzzle, 0.0, {"file": None}, files, volumes)
    write_puzzle_json(folder / "puzzle.json", document)
    return labels, document


def test_verify_directory_accepts_good_folder(tmp_path):
    write_folder(tmp_path)
    checks = verify_directory(tmp_path)
    assert [c.name for c in checks] == ["puzzle.json", "partition", "connected", "disassembly", "interlocking",
                                        "meshes", "meshes", "meshes"]
    assert all(c.ok for c in checks), checks
    assert checks[-1].detail.startswith("piece 3 (pieces/piece-03.stl): ")
    assert "matching puzzle.json's 216" in checks[-1].detail  # 27 voxels of 2 mm


def test_verify_directory_reports_bad_meshes(tmp_path):
    labels, document = write_folder(tmp_path)
    folder = tmp_path
    # piece 1: wrong recorded volume; piece 2: mesh moved out of its box; piece 3: an open mesh.
    document["pieces"][0]["volume"] = 16.5
    write_puzzle_json(folder / "puzzle.json", document)
    moved = trimesh.load(folder / "pieces/piece-02.stl")
    moved.apply_translation([0.0, 0.0, 0.5])
    moved.export(folder / "pieces/piece-02.stl")
    base = trimesh.load(folder / "pieces/piece-03.stl")
    trimesh.Trimesh(base.vertices, base.faces[1:]).export(folder / "pieces/piece-03.stl")
    meshes = [c for c in verify_directory(folder) if c.name == "meshes"]
    assert [c.ok for c in meshes] == [False, False, False]
    assert "volume 16 mm^3 differs from puzzle.json's 16.5" in meshes[0].detail
    assert meshes[1].detail == "piece 2 (pieces/piece-02.stl): sticks out of its voxels' box by 0.5 mm"
    assert "not watertight" in meshes[2].detail


def test_verify_directory_never_raises_on_bad_data(tmp_path):
    write_folder(tmp_path)
    (tmp_path / "pieces/piece-01.stl").write_bytes(b"\x00garbage" * 3)
    (tmp_path / "pieces/piece-02.stl").unlink()
    meshes = [c for c in verify_directory(tmp_path) if c.name == "meshes"]
    assert not meshes[0].ok and not meshes[1].ok and meshes[2].ok
    assert meshes[1].detail == "piece 2 (pieces/piece-02.stl): file not found"
    (tmp_path / "puzzle.json").write_text('{"format": "interlock-puzzle", "version": 1}')
    checks = verify_directory(tmp_path)
    assert len(checks) == 1 and not checks[0].ok
    assert checks[0].detail.endswith("puzzle.json: units: missing")
    assert not verify_directory(tmp_path / "nowhere")[0].ok
