"""Print-plate layout: flat on the largest supporting face, exact rotations, no overlap, several plates."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from export_fixtures import SAMPLES, bar_and_block, three_piece_cube
from interlock.solids.erosion import piece_mesh
from interlock.errors import BadInputError
from interlock.puzzle import piece_label
from interlock.solids.plate import contact_area, layout_plates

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
        assert lo[0] >= -1e-9 and lo[1] >= -1e-9 and hi[0] <= width + 1e-9 and hi[1] <= depth + 1e-9
        assert np.allclose(lo[:2], p.corner) and np.allclose(hi[:2] - lo[:2], p.footprint)
        # the face on the plate is the largest supporting face of the piece
        best = max(contact_area(meshes[p.piece], d) for d in AXES)
        assert contact_area(moved, np.array([0, 0, -1])) == pytest.approx(best, rel=1e-9)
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
    layout = layout_plates(meshes, plate=(32.0, 32.0), gap=5.0)
    assert layout.plate_count == 3  # no two footprints fit side by side with the gap
    check_layout(meshes, layout)
    assert sorted(p.plate for p in layout.placements) == [0, 1, 2]


def test_piece_larger_than_plate_is_a_clear_error():
    puzzle = three_piece_cube()
    meshes = meshes_of(puzzle)
    with pytest.raises(BadInputError) as err:
        layout_plates(meshes, plate=(25.0, 25.0))
    message = str(err.value)
    assert "piece-01 (key)" in message and "29.7 x 19.7 mm" in message and "25 x 25 mm" in message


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
