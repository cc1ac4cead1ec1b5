"""Self-contact slits (issue 18, item 5): where two cells of one piece meet only along an edge or at a corner
the plain erosion leaves a slit; :func:`contact_fills` closes it where no other piece needs the space.

Hand-made grids cover each case: an edge contact with both other cells empty (EE), one empty and one of
another piece (EO), both of other pieces (OO, cannot be closed), and a corner contact. The tests count the
slits before and after, check exact volumes, closed valid solids, the gaps to the other pieces (exactly
``2 c`` where faces face each other, at least ``c`` everywhere), and that OpenSCAD and FreeCAD build the same
pieces from the written files.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from export_fixtures import require_program

import interlock
from interlock.puzzle import DisassemblyStep, Puzzle, piece_label
from interlock.solids.erosion import (
    contact_fills,
    contact_slits,
    eroded_boxes,
    eroded_volume,
    piece_mesh,
)

PITCH = 10.0
CLEARANCES = (0.5, 2.4)  # any clearance below a quarter of the pitch
EDGE_BASE = [(0, 0, 0), (1, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1)]  # (0,0,0) and (1,1,0) meet along an edge
CORNER_PATH = [(1, 1, 1), (1, 1, 0), (2, 1, 0), (3, 1, 0), (3, 2, 0), (3, 2, 1), (3, 2, 2), (2, 2, 2)]


def grid(shape, cells: dict) -> np.ndarray:
    labels = np.zeros(shape, dtype=np.int64)
    for label, cs in cells.items():
        for c in cs:
            labels[c] = label
    return labels


CASES = {
    # name: (labels, slits before (edge, corner), slits after)
    "edge, both other cells empty": (grid((2, 2, 2), {1: EDGE_BASE}), (1, 0), (0, 0)),
    "edge, one other cell of another piece": (grid((2, 2, 2), {1: EDGE_BASE, 2: [(1, 0, 0)]}), (1, 0), (0, 0)),
    "edge, both other cells of other pieces": (grid((2, 2, 2), {1: EDGE_BASE, 2: [(1, 0, 0)], 3: [(0, 1, 0)]}),
                                               (1, 0), (1, 0)),
    "corner, the other cells empty": (grid((4, 4, 4), {1: CORNER_PATH}), (0, 1), (0, 0)),
    "corner beside another piece": (grid((4, 4, 4), {1: CORNER_PATH, 2: [(2, 1, 1), (2, 0, 1)]}), (0, 1), None),
}


def sub_box_volume(r: np.ndarray, clearance: float) -> float:
    """Volume of refined sub-boxes ``r`` (3 * cell + sub-index): the middle one is pitch - 2c thick, others c."""
    size = np.where(np.asarray(r) % 3 == 1, PITCH - 2 * clearance, clearance)
    return float(np.prod(size, axis=-1).sum())


@pytest.mark.parametrize("name", sorted(CASES))
def test_slits_are_counted_and_closed_where_free(name):
    labels, before, after = CASES[name]
    assert contact_slits(labels) == before
    fills = contact_fills(labels)
    if after is not None:
        assert contact_slits(labels, fills) == after
        assert bool(fills) == (after != before)
    else:  # the space beside the other piece decides; whatever is filled must close something
        closed = contact_slits(labels, fills)
        assert sum(closed) <= sum(before) and bool(fills) == (closed != before)


def test_the_built_in_model_has_fewer_slits():
    """The built-in model at 12 voxels / 10 pieces has edge and corner contacts; some are closed."""
    result = interlock.make(voxels=12, pieces=10)
    labels = result.puzzle.labels
    before, after = contact_slits(labels), contact_slits(labels, contact_fills(labels))
    assert before[0] > 0 and before[1] > 0
    assert sum(after) < sum(before) and after[0] <= before[0] and after[1] <= before[1]


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("clearance", CLEARANCES)
def test_filled_pieces_are_exact_closed_solids(name, clearance):
    from interlock.solids.brep import piece_solid, shape_is_valid

    labels = CASES[name][0]
    fills = contact_fills(labels)
    for piece in range(1, int(labels.max()) + 1):
        cells = np.argwhere(labels == piece)
        f = fills.get(piece)
        plain = eroded_volume(cells, PITCH, clearance)
        volume = eroded_volume(cells, PITCH, clearance, f)
        extra = 0.0 if f is None else sub_box_volume(f, clearance)
        assert volume == pytest.approx(plain + extra, rel=1e-12)
        mesh = piece_mesh(cells, PITCH, clearance, (0, 0, 0), f)
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.is_volume
        assert len(mesh.split(only_watertight=False)) == 1
        assert mesh.volume == pytest.approx(volume, rel=1e-12)
        solid = piece_solid(cells, PITCH, clearance, (0, 0, 0), f)
        assert shape_is_valid(solid) and len(solid.solids()) == 1
        assert solid.volume == pytest.approx(volume, rel=1e-9)


def box_gaps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-axis gaps between every box of ``a`` and every box of ``b`` ((m, 2, 3) arrays): negative = overlap."""
    return np.maximum(b[None, :, 0] - a[:, None, 1], a[:, None, 0] - b[None, :, 1])


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("clearance", CLEARANCES)
def test_gaps_to_other_pieces(name, clearance):
    """Exactly 2c between faces that face each other (the plain erosion's gap), at least c everywhere."""
    labels = CASES[name][0]
    fills = contact_fills(labels)
    count = int(labels.max())
    boxes = {p: eroded_boxes(np.argwhere(labels == p), fills.get(p)).evaluate(PITCH, clearance)
             for p in range(1, count + 1)}
    eps = 1e-9
    facing_min = np.inf
    for p, q in itertools.combinations(range(1, count + 1), 2):
        g = box_gaps(boxes[p], boxes[q])
        distance = np.linalg.norm(np.maximum(g, 0.0), axis=-1)
        assert distance.min() >= clearance - eps
        for axis in range(3):
            others = [a for a in range(3) if a != axis]
            facing = np.all(g[..., others] < -eps, axis=-1)  # the faces overlap in area
            if facing.any():
                assert g[..., axis][facing].min() >= 2 * clearance - eps
                facing_min = min(facing_min, g[..., axis][facing].min())
    if count > 1:
        assert facing_min == pytest.approx(2 * clearance, abs=1e-9)


def fixture_puzzle() -> tuple[Puzzle, dict]:
    """The EO edge case and a corner case side by side as one puzzle (pieces 1, 2 and 3)."""
    labels = np.zeros((4, 4, 7), dtype=np.int64)
    labels[:2, :2, :2] = CASES["edge, one other cell of another piece"][0]
    corner = CASES["corner, the other cells empty"][0]
    labels[:, :, 3:][corner == 1] = 3
    puzzle = Puzzle(labels=labels, pitch=PITCH, origin=np.array([1.0, -2.0, 0.5]),
                    disassembly=(DisassemblyStep(1, "+z"), DisassemblyStep(2, "-z")))
    fills = contact_fills(labels)
    assert set(fills) == {1, 3}
    return puzzle, fills


@pytest.mark.external
def test_openscad_builds_the_filled_pieces(tmp_path):
    from test_export_scad import openscad

    from interlock.export.scad import write_scad

    require_program("openscad")
    puzzle, fills = fixture_puzzle()
    scad = write_scad(puzzle, 0.5, tmp_path)[0]
    for clearance in (0.5, 2.0):
        for piece in (1, 3):
            mesh = openscad(scad, tmp_path / f"p{piece}.stl", 'part="piece"', f"piece={piece}",
                            f"clearance={clearance}")
            cells = puzzle.piece_voxels(piece)
            expected = piece_mesh(cells, PITCH, clearance, puzzle.origin, fills[piece])
            assert mesh.is_watertight
            assert mesh.volume == pytest.approx(expected.volume, rel=1e-6)
            assert mesh.volume > eroded_volume(cells, PITCH, clearance) + 1e-6
            assert np.allclose(mesh.bounds, expected.bounds, atol=1e-4)


@pytest.mark.external
def test_freecad_builds_the_filled_pieces(tmp_path):
    from test_export_freecad import survey

    from interlock.export.freecad import build_fcstd, write_freecad_macro

    require_program("freecadcmd")
    puzzle, fills = fixture_puzzle()
    pieces = survey(build_fcstd(write_freecad_macro(puzzle, 0.5, tmp_path)), tmp_path)
    assert sorted(pieces) == sorted(piece_label(p, 3) for p in (1, 2, 3))
    for piece in (1, 2, 3):
        label = piece_label(piece, 3)
        info = pieces[label]
        expected = eroded_volume(puzzle.piece_voxels(piece), PITCH, 0.5, fills.get(piece))
        assert info["valid"] and info["solids"] == 1, label
        assert info["volume"] == pytest.approx(expected, rel=1e-6), label


def test_verifier_gap_check_accepts_fills_and_catches_narrow_faces():
    """``interlock verify``'s gap check: the closed slits pass; faces moved closer than 2c, or a piece moved
    within c of another, fail."""
    from interlock.core.verify import _gaps_check, _manifold

    labels = CASES["edge, one other cell of another piece"][0]
    clearance = 0.5
    fills = contact_fills(labels)
    meshes = {p: piece_mesh(np.argwhere(labels == p), PITCH, clearance, (0, 0, 0), fills.get(p)) for p in (1, 2)}
    solids = {p: _manifold(m) for p, m in meshes.items()}
    assert _gaps_check(solids, labels, clearance, PITCH).ok
    # piece 2 sits under piece 1's cell (1, 0, 1): lift it by half a clearance, so those faces are 1.5c apart
    lifted = {**solids, 2: solids[2].translate([0.0, 0.0, 0.5 * clearance])}
    check = _gaps_check(lifted, labels, clearance, PITCH)
    assert not check.ok and "face each other" in check.detail
    # moved by 1.2c towards piece 1's cells beside it (-x and +y): only 0.8c from them
    moved = {**solids, 2: solids[2].translate([-1.2 * clearance, 1.2 * clearance, 0.0])}
    check = _gaps_check(moved, labels, clearance, PITCH)
    assert not check.ok and "less than the clearance" in check.detail
