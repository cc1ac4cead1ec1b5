"""Print-plate layout: cheapest resting face (support, height, contact), exact rotations, margin, no overlap."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from export_fixtures import SAMPLES, bar_and_block, three_piece_cube

from interlock.errors import BadInputError
from interlock.puzzle import Puzzle, piece_label
from interlock.solids.erosion import piece_mesh
from interlock.solids.plate import DEFAULT_MARGIN, contact_area, layout_plates, layout_summary, print_cost, support_area

CLEARANCE = 0.15
AXES = [np.array(v) for v in [(0, 0, -1), (0, 0, 1), (-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0)]]


def meshes_of(puzzle, clearance=CLEARANCE):
    return {p: piece_mesh(puzzle.piece_voxels(p), puzzle.pitch, clearance, puzzle.origin)
            for p in range(1, puzzle.piece_count + 1)}


def placed(mesh, placement):
    moved = mesh.copy()
    moved.apply_transform(placement.transform)
    return moved


def check_layout(meshes, layout):
    width, depth = layout.plate_size
    assert sorted(p.piece for p in layout.placements) == sorted(meshes)
    rects = {}
    for p in layout.placements:
        rot = p.rotation
        assert rot.dtype.kind == "i"
        assert np.array_equal(rot @ rot.T, np.eye(3, dtype=int)) and round(np.linalg.det(rot)) == 1
        assert np.allclose(p.transform[:3, :3], rot)
        moved = placed(meshes[p.piece], p)
        lo, hi = moved.bounds
        assert abs(lo[2]) < 1e-9  # lies on the plate
        m = layout.margin
        assert lo[0] >= m - 1e-9 and lo[1] >= m - 1e-9 and hi[0] <= width - m + 1e-9 and hi[1] <= depth - m + 1e-9
        assert np.allclose(lo[:2], p.corner) and np.allclose(hi[:2] - lo[:2], p.footprint)
        # the piece rests in its cheapest orientation: least support, then lowest, then largest contact
        best = min(print_cost(meshes[p.piece], d).key() for d in AXES)
        here = print_cost(moved, np.array([0, 0, -1]))
        assert here.key() == pytest.approx(best, abs=1e-6)
        assert (p.support, p.height, p.contact) == pytest.approx((here.support, here.height, here.contact), abs=1e-6)
        assert moved.volume == pytest.approx(meshes[p.piece].volume, rel=1e-12)
        rects[p.piece] = (p.plate, lo[:2], hi[:2])
    for a, b in itertools.combinations(rects, 2):
        pa, la, ha = rects[a]
        pb, lb, hb = rects[b]
        if pa != pb:
            continue
        separated = (ha[0] + layout.gap <= lb[0] + 1e-9 or hb[0] + layout.gap <= la[0] + 1e-9
                     or ha[1] + layout.gap <= lb[1] + 1e-9 or hb[1] + layout.gap <= la[1] + 1e-9)
        assert separated, f"pieces {a} and {b} overlap on plate {pa}"


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_single_plate_layout(name):
    puzzle = SAMPLES[name]()
    meshes = meshes_of(puzzle)
    layout = layout_plates(meshes)
    assert layout.plate_count == 1
    check_layout(meshes, layout)


def test_largest_face_down_for_a_standing_bar():
    puzzle = bar_and_block()
    meshes = meshes_of(puzzle)
    layout = layout_plates(meshes)
    check_layout(meshes, layout)
    bar = layout.placement(1)
    # lying on a long side: height is one eroded cell, footprint 3 cells by 1
    assert bar.height == pytest.approx(10 - 2 * CLEARANCE)
    assert bar.footprint == pytest.approx((30 - 2 * CLEARANCE, 10 - 2 * CLEARANCE))
    assert bar.contact == pytest.approx((30 - 2 * CLEARANCE) * (10 - 2 * CLEARANCE))


def test_several_plates_when_one_is_too_small():
    puzzle = three_piece_cube()
    meshes = meshes_of(puzzle)
    layout = layout_plates(meshes, plate=(32.0, 32.0), gap=5.0, margin=0.0)
    assert layout.plate_count == 3  # no two footprints fit side by side with the gap
    check_layout(meshes, layout)
    assert sorted(p.plate for p in layout.placements) == [0, 1, 2]


def test_piece_larger_than_plate_is_a_clear_error():
    puzzle = three_piece_cube()
    meshes = meshes_of(puzzle)
    with pytest.raises(BadInputError) as err:
        layout_plates(meshes, plate=(25.0, 25.0))
    message = str(err.value)
    # the key fits standing up; the 16-cell base is at least 29.7 x 19.7 mm whichever way it lies
    assert message.startswith("piece-03 does not fit") and "29.7 x 19.7 mm" in message and "25 x 25 mm" in message


def test_layout_is_deterministic():
    puzzle = three_piece_cube()
    a = layout_plates(meshes_of(puzzle))
    b = layout_plates(meshes_of(puzzle))
    for pa, pb in zip(a.placements, b.placements):
        assert pa.piece == pb.piece and pa.plate == pb.plate
        assert np.array_equal(pa.transform, pb.transform)


def test_piece_label():
    assert piece_label(1, 3) == "piece-01 (key)"
    assert piece_label(7, 12) == "piece-07"
    assert piece_label(5, 120) == "piece-005"


def single_piece(cells, pitch=10.0):
    """A one-piece puzzle of the given cells (only the piece geometry matters for the layout)."""
    cells = np.array(cells)
    labels = np.zeros(tuple(cells.max(axis=0) + 1), dtype=np.int64)
    labels[tuple(cells.T)] = 1
    return Puzzle(labels=labels, pitch=pitch, origin=np.zeros(3), disassembly=())


def test_lowest_face_wins_over_the_largest_when_neither_needs_support():
    """A 3x3 slab with a 5-cell column at a corner: the slab face is largest (9 cells) but 6 cells tall; on the
    column's side (8 cells) it is 3 cells tall, also without support."""
    cells = [(x, y, 0) for x in range(3) for y in range(3)] + [(0, 0, z) for z in range(1, 6)]
    mesh = meshes_of(single_piece(cells))[1]
    c, p = CLEARANCE, 10.0
    assert contact_area(mesh, np.array([0, 0, -1])) == pytest.approx((3 * p - 2 * c) ** 2)
    assert max(contact_area(mesh, d) for d in AXES) == pytest.approx((3 * p - 2 * c) ** 2)
    layout = layout_plates({1: mesh})
    check_layout({1: mesh}, layout)
    placement = layout.placement(1)
    assert placement.height == pytest.approx(3 * p - 2 * c)
    assert placement.support == 0.0
    assert placement.contact == pytest.approx(contact_area(mesh, np.array([-1, 0, 0])))


def test_support_area_of_a_cross_is_exact():
    """The 7-cell 3D cross needs support in every orientation under its middle layer: the four side arms
    (p - c)(p - 2c) each and the centre (p^2 less its four exposed c x c corners) less the lower arm's
    section (p - 2c)^2."""
    cells = [(1, 1, 1), (0, 1, 1), (2, 1, 1), (1, 0, 1), (1, 2, 1), (1, 1, 0), (1, 1, 2)]
    mesh = meshes_of(single_piece(cells))[1]
    c, p = CLEARANCE, 10.0
    expected = 4 * (p - c) * (p - 2 * c) + p * p - 4 * c * c - (p - 2 * c) ** 2
    for d in AXES:
        assert support_area(mesh, d) == pytest.approx(expected, rel=1e-9)
    placement = layout_plates({1: mesh}).placement(1)
    assert placement.support == pytest.approx(expected, rel=1e-9)
    assert placement.height == pytest.approx(3 * p - 2 * c)


def test_margin_keeps_every_piece_off_the_edge_and_warns_when_it_cannot():
    puzzle = three_piece_cube()
    meshes = meshes_of(puzzle)
    layout = layout_plates(meshes, plate=(60.0, 60.0), gap=2.0, margin=8.0)
    assert layout.margin == 8.0 and layout.warnings == ()
    check_layout(meshes, layout)
    # on a 40 mm plate with an 8 mm margin (24 mm free) the key and piece 2 fit standing up; the base
    # (flat, 29.7 x 29.7 mm) fits the bed only inside the margin: alone on the last plate, centred, warned
    tight = layout_plates(meshes, plate=(40.0, 40.0), gap=2.0, margin=8.0)
    assert tight.warnings == ("piece-03 (29.7 x 29.7 mm) fits the 40 x 40 mm plate only inside the 8 mm margin: "
                              "a skirt may print off the bed (use a larger --plate or a smaller --plate-margin)",)
    base = tight.placement(3)
    assert tight.on_plate(base.plate) == (base,) and base.plate == tight.plate_count - 1
    assert base.corner == pytest.approx(((40 - base.footprint[0]) / 2, (40 - base.footprint[1]) / 2))
    for p in tight.placements:
        if p.piece != 3:
            assert min(p.corner) >= 8.0 - 1e-9 and max(p.corner[0] + p.footprint[0], p.corner[1] + p.footprint[1]) <= 32 + 1e-9
    with pytest.raises(BadInputError):
        layout_plates(meshes, plate=(40.0, 40.0), margin=20.0)


def test_default_margin_clears_a_default_skirt():
    assert DEFAULT_MARGIN >= 7.0  # PrusaSlicer: skirt 6 mm from the objects, plus its line width


def test_layout_summary_reports_height_and_support():
    puzzle = three_piece_cube()
    meshes = meshes_of(puzzle)
    layout = layout_plates(meshes)
    summary = layout_summary(layout, files=["plate-1.3mf"])
    assert summary["files"] == ["plate-1.3mf"] and summary["plates"] == 1 and summary["margin"] == DEFAULT_MARGIN
    assert [p["id"] for p in summary["pieces"]] == [1, 2, 3]
    for entry in summary["pieces"]:
        placement = layout.placement(entry["id"])
        assert entry["height"] == round(placement.height, 3) and entry["support"] == round(placement.support, 2)


def test_support_of_an_overhanging_arm():
    """An L of three cells standing on its foot: the arm's underside needs support, p (p - 2c) (it reaches back
    over the foot's inset side by c); lying on its side the L needs none, so that is how it is placed."""
    mesh = meshes_of(single_piece([(0, 0, 0), (0, 0, 1), (1, 0, 1)]))[1]
    c, p = CLEARANCE, 10.0
    assert support_area(mesh, np.array([0, 0, -1])) == pytest.approx(p * (p - 2 * c), rel=1e-9)
    placement = layout_plates({1: mesh}).placement(1)
    assert placement.support == 0.0 and placement.height == pytest.approx(p - 2 * c)


def test_pitch_weighs_height_against_support():
    """A 3D cross whose +z arm is 3 cells long: standing on the short -z arm needs the least support but is
    5 cells tall; lying on a side arm is 3 cells tall for about three more cells of support. Support-first
    (no pitch) stands it up; with the pitch a layer weighs 4 pitches of support and it lies down."""
    cells = [(1, 1, 1), (0, 1, 1), (2, 1, 1), (1, 0, 1), (1, 2, 1), (1, 1, 0), (1, 1, 2), (1, 1, 3), (1, 1, 4)]
    mesh = meshes_of(single_piece(cells))[1]
    c, p = CLEARANCE, 10.0
    standing = layout_plates({1: mesh}).placement(1)
    assert standing.height == pytest.approx(5 * p - 2 * c)
    lying = layout_plates({1: mesh}, pitch=p).placement(1)
    assert lying.height == pytest.approx(3 * p - 2 * c)
    assert lying.support > standing.support
    assert lying.support + 4 * p * lying.height < standing.support + 4 * p * standing.height
