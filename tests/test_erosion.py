"""The exact erosion of polycube pieces: kept sub-boxes, box decomposition, volumes, meshes and gaps."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import trimesh
from scipy import ndimage

from interlock.solids.erosion import (
    boundary_faces,
    eroded_boxes,
    eroded_volume,
    piece_mesh,
    piece_polygons,
)

P = 10.0  # pitch
C = 0.3  # clearance

SINGLE = [(0, 0, 0)]
DOMINO = [(0, 0, 0), (1, 0, 0)]
# L tri-cube: (0,0,0) and (1,1,0) meet along an edge around the missing cell (0,1,0)
L_TRICUBE = [(0, 0, 0), (1, 0, 0), (1, 1, 0)]
CUBE_MINUS_ONE = [c for c in itertools.product(range(2), repeat=3) if c != (1, 1, 1)]
EDGE_ONLY = [(0, 0, 0), (1, 1, 0)]
# a face region that is a ring closed through one vertex (its boundary loop touches itself)
PINCHED_RING = [(0, 0, 0), (0, 0, 1), (0, 1, 1), (1, 0, 1), (1, 1, 0), (1, 1, 1), (1, 2, 1),
                (2, 0, 0), (2, 0, 1), (2, 1, 1), (2, 2, 1)]


def oracle_volume(cells, pitch: float, clearance: float) -> float:
    """Volume by brute force: every sub-box of every cell is kept iff all cells it touches are in the piece."""
    piece = {tuple(int(t) for t in c) for c in cells}
    # per axis: sub-index t -> (length, offsets of the touched cells)
    sub = {0: (clearance, (-1, 0)), 1: (pitch - 2 * clearance, (0,)), 2: (clearance, (0, 1))}
    total = 0.0
    for cell in piece:
        for t in itertools.product(range(3), repeat=3):
            touched = itertools.product(*(sub[t[a]][1] for a in range(3)))
            if all((cell[0] + d[0], cell[1] + d[1], cell[2] + d[2]) in piece for d in touched):
                total += sub[t[0]][0] * sub[t[1]][0] * sub[t[2]][0]
    return total


def random_piece(rng: np.random.Generator, shape=(5, 5, 5), fill=0.6) -> np.ndarray:
    """The largest 6-connected component of a random voxel set."""
    labels, n = ndimage.label(rng.random(shape) < fill)
    assert n > 0
    biggest = np.argmax(np.bincount(labels.ravel())[1:]) + 1
    return np.argwhere(labels == biggest)


def box_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Smallest Euclidean distance between two sets of (m, 2, 3) boxes."""
    gap = np.maximum(0.0, np.maximum(b[None, :, 0] - a[:, None, 1], a[:, None, 0] - b[None, :, 1]))
    return float(np.sqrt((gap**2).sum(axis=2)).min())


def assert_good_mesh(mesh: trimesh.Trimesh, cells, bodies: int = 1) -> None:
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.volume > 0  # outward
    assert len(mesh.split(only_watertight=False)) == bodies
    assert np.all(mesh.area_faces > 0)
    expected = eroded_volume(np.array(cells), P, C)
    assert mesh.volume == pytest.approx(expected, rel=1e-9)


def test_single_cell_is_an_inset_cube():
    boxes = eroded_boxes(np.array(SINGLE))
    assert len(boxes) == 1
    np.testing.assert_allclose(boxes.evaluate(P, C)[0], [[C, C, C], [P - C, P - C, P - C]])
    assert eroded_volume(np.array(SINGLE), P, C) == pytest.approx((P - 2 * C) ** 3, rel=1e-15)
    mesh = piece_mesh(np.array(SINGLE), P, C, (0, 0, 0))
    assert len(mesh.faces) == 12 and len(mesh.vertices) == 8
    assert_good_mesh(mesh, SINGLE)


def test_origin_shifts_the_piece():
    mesh = piece_mesh(np.array(SINGLE), P, C, (100.0, -5.0, 2.5))
    np.testing.assert_allclose(mesh.bounds, [[100 + C, -5 + C, 2.5 + C], [110 - C, 5 - C, 12.5 - C]])


def test_face_neighbours_merge_into_one_box():
    boxes = eroded_boxes(np.array(DOMINO))
    assert len(boxes) == 1
    assert boxes.lo_sign.tolist() == [[1, 1, 1]] and boxes.hi_sign.tolist() == [[-1, -1, -1]]
    assert boxes.hi_cell.tolist() == [[2, 1, 1]]
    assert eroded_volume(np.array(DOMINO), P, C) == pytest.approx((2 * P - 2 * C) * (P - 2 * C) ** 2, rel=1e-14)
    assert_good_mesh(piece_mesh(np.array(DOMINO), P, C, (0, 0, 0)), DOMINO)


def test_concave_edge_of_an_l_tricube_is_inset_too():
    cells = np.array(L_TRICUBE)
    # three inset cubes plus the two face connections; nothing of the concave edge survives
    expected = 3 * (P - 2 * C) ** 3 + 2 * (2 * C) * (P - 2 * C) ** 2
    assert eroded_volume(cells, P, C) == pytest.approx(expected, rel=1e-14)
    assert eroded_volume(cells, P, C) == pytest.approx(oracle_volume(cells, P, C), rel=1e-14)
    mesh = piece_mesh(cells, P, C, (0, 0, 0))
    assert_good_mesh(mesh, L_TRICUBE)
    assert len(boundary_faces(cells)) == 8  # an L prism: 2 L-shaped caps and 6 rectangles
    assert len(mesh.faces) == 2 * 4 + 6 * 2
    # the concave corner vertex sits c inside the missing cell's faces on both sides
    assert np.any(np.all(np.isclose(mesh.vertices[:, :2], [P + C, P - C]), axis=1))


def test_concave_corner_of_a_cube_minus_one():
    cells = np.array(CUBE_MINUS_ONE)
    assert eroded_volume(cells, P, C) == pytest.approx(oracle_volume(cells, P, C), rel=1e-14)
    # the inset 2x2x2 block minus the missing octant grown by c (a cube of side p inside the block)
    expected = (2 * P - 2 * C) ** 3 - P**3
    assert eroded_volume(cells, P, C) == pytest.approx(expected, rel=1e-12)
    mesh = piece_mesh(cells, P, C, (0, 0, 0))
    assert_good_mesh(mesh, CUBE_MINUS_ONE)
    assert len(boundary_faces(cells)) == 9


def test_edge_only_contact_separates_into_two_bodies():
    cells = np.array(EDGE_ONLY)
    assert eroded_volume(cells, P, C) == pytest.approx(2 * (P - 2 * C) ** 3, rel=1e-14)
    mesh = piece_mesh(cells, P, C, (0, 0, 0))
    assert_good_mesh(mesh, EDGE_ONLY, bodies=2)
    a, b = (m.bounds for m in mesh.split(only_watertight=False))
    assert box_distance(a[None], b[None]) == pytest.approx(2 * math.sqrt(2) * C, rel=1e-12)


def test_self_touching_face_loop_gives_a_manifold_mesh():
    cells = np.array(PINCHED_RING)
    assert_good_mesh(piece_mesh(cells, P, C, (0, 0, 0)), PINCHED_RING)
    assert eroded_volume(cells, P, C) == pytest.approx(oracle_volume(cells, P, C), rel=1e-13)
    # every face loop is a simple polygon (no repeated corner)
    for face in boundary_faces(cells):
        for loop in face.loops:
            assert len({tuple(p) for p in loop.tolist()}) == len(loop)


# a plate with two holes in a row and a few bumps on top: the triangulator lays zero-area slivers along the
# line through the holes' corners on the top face (the 25^3 cube at 10 pieces, seed 0, had such a piece)
HOLES_IN_A_ROW = """
#####  .#...
#####  ..#.#
#.#.#  .....
#####  .#.#.
#####  ..#..
"""


def plate_cells(picture: str) -> np.ndarray:
    """Cells (x, y, z) from rows of layers side by side: column x, row y, block z; '#' is a cell."""
    rows = [line.split() for line in picture.strip().splitlines()]
    return np.array([(x, y, z) for y, row in enumerate(rows) for z, layer in enumerate(row)
                     for x, mark in enumerate(layer) if mark == "#"])


def random_plate(rng: np.random.Generator) -> np.ndarray | None:
    """A plate with random holes and random bumps on top, when it is one 6-connected piece."""
    n = int(rng.integers(5, 12))
    plate = np.zeros((n, n, 2), dtype=bool)
    holes = rng.random((n, n)) < 0.15
    holes[[0, -1], :] = False
    holes[:, [0, -1]] = False
    plate[:, :, 0] = ~holes
    plate[:, :, 1] = (rng.random((n, n)) < 0.2) & plate[:, :, 0]
    return np.argwhere(plate) if ndimage.label(plate)[1] == 1 else None


def test_holes_in_a_row_give_a_manifold_mesh_without_slivers():
    cells = plate_cells(HOLES_IN_A_ROW)
    assert len(cells) == 29
    assert_good_mesh(piece_mesh(cells, P, C, (0, 0, 0)), cells)
    assert eroded_volume(cells, P, C) == pytest.approx(oracle_volume(cells, P, C), rel=1e-13)


def test_random_plates_give_manifold_meshes():
    # about one plate in thirty gave an edge of four triangles before slivers were taken out
    rng = np.random.default_rng(0)
    plates = [cells for cells in (random_plate(rng) for _ in range(150)) if cells is not None]
    assert len(plates) > 140
    for cells in plates:
        assert_good_mesh(piece_mesh(cells, P, C, (0, 0, 0)), cells)


@pytest.mark.parametrize("seed", range(6))
def test_random_pieces_match_the_sub_box_count(seed):
    rng = np.random.default_rng(seed)
    cells = random_piece(rng)
    for clearance in (0.05, C, 4.9):
        assert eroded_volume(cells, P, clearance) == pytest.approx(oracle_volume(cells, P, clearance), rel=1e-12)
    mesh = piece_mesh(cells, P, C, (1.0, 2.0, 3.0))
    assert_good_mesh(mesh, cells)


def test_topology_does_not_depend_on_the_clearance():
    cells = random_piece(np.random.default_rng(42))
    a, b = eroded_boxes(cells), eroded_boxes(cells)
    for name in ("lo_cell", "lo_sign", "hi_cell", "hi_sign"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    # the boxes are disjoint for any clearance: their volumes add up to the union's
    for clearance in (0.01, 2.0, 4.99):
        boxes = a.evaluate(P, clearance)
        assert np.all(boxes[:, 1] > boxes[:, 0])
        v1, f1 = piece_polygons(cells, P, clearance)
        v2, f2 = piece_polygons(cells, P, C)
        assert len(v1) == len(v2) and [len(f.loops) for f in f1] == [len(f.loops) for f in f2]
    assert len(a) < len(cells) * 2  # merged, not 27 boxes per cell


def test_bad_clearance_is_refused():
    with pytest.raises(ValueError):
        eroded_boxes(np.array(SINGLE)).evaluate(P, P / 2)
    with pytest.raises(ValueError):
        piece_mesh(np.array(SINGLE), P, 0.0, (0, 0, 0))


@pytest.mark.parametrize(
    "other, expected",
    [
        ([(1, 0, 0)], 2 * C),  # face contact
        ([(1, 1, 0)], 2 * math.sqrt(2) * C),  # edge contact only
        ([(1, 1, 1)], 2 * math.sqrt(3) * C),  # corner contact only
    ],
)
def test_gap_between_two_pieces(other, expected):
    a, b = np.array(SINGLE), np.array(other)
    assert box_distance(eroded_boxes(a).evaluate(P, C), eroded_boxes(b).evaluate(P, C)) == pytest.approx(
        expected, rel=1e-12
    )
    mesh_a, mesh_b = piece_mesh(a, P, C, (0, 0, 0)), piece_mesh(b, P, C, (0, 0, 0))
    _, dist, _ = trimesh.proximity.closest_point(mesh_a, mesh_b.vertices)
    assert dist.min() == pytest.approx(expected, rel=1e-9)


def three_cube_labels() -> np.ndarray:
    """A 3x3x3 cube cut into 4 face-connected pieces that touch by faces, edges and corners."""
    lab = np.zeros((3, 3, 3), dtype=np.int64)
    lab[:, :, 0] = 1
    lab[:, :, 1:] = 2
    lab[0, :, 1:] = 3
    lab[1:, 2, 2] = 4
    lab[2, 1:, 1] = 4  # piece 4 wraps around an edge of piece 2
    return lab


def test_pieces_of_a_cube_are_two_clearances_apart():
    lab = three_cube_labels()
    for k in range(1, 5):
        assert ndimage.label(lab == k)[1] == 1
    boxes = {k: eroded_boxes(np.argwhere(lab == k)).evaluate(P, C) for k in range(1, 5)}
    for i, j in itertools.combinations(range(1, 5), 2):
        assert box_distance(boxes[i], boxes[j]) == pytest.approx(2 * C, rel=1e-12)
    total = sum(eroded_volume(np.argwhere(lab == k), P, C) for k in range(1, 5))
    assert total < 27 * P**3


def test_a_ten_piece_puzzle_of_ten_thousand_voxels_meshes():
    n, k = 22, 10
    rng = np.random.default_rng(0)
    idx = np.indices((n, n, n)).reshape(3, -1).T + 0.5
    seeds = rng.random((k, 3)) * n
    labels = (((idx[:, None, :] - seeds[None]) ** 2).sum(-1).argmin(1) + 1).reshape(n, n, n)
    for piece in range(1, k + 1):
        cells = np.argwhere(labels == piece)
        mesh = piece_mesh(cells, 5.0, 0.2, (0, 0, 0))
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert mesh.volume == pytest.approx(eroded_volume(cells, 5.0, 0.2), rel=1e-9)
