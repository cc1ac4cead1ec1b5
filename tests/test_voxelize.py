"""Voxelizing: exact cell counts, winding (not parity), ties on edges and vertices, one solid, clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import shared_models

from interlock.core.load import load_mesh
from interlock.core.voxelize import MAX_CELLS, grid_shape, solidify, voxelize, winding_grid
from interlock.errors import BadInputError


def box(lo, hi) -> trimesh.Trimesh:
    return trimesh.creation.box(bounds=[lo, hi])


def refused(mesh, **kwargs) -> str:
    with pytest.raises(BadInputError) as info:
        voxelize(mesh, **kwargs)
    return str(info.value)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 25, 31])
def test_unit_cube_fills_n_cubed(n):
    grid = voxelize(box([0, 0, 0], [1, 1, 1]), voxels=n)
    assert grid.shape == (n, n, n)
    assert grid.count == n**3
    assert grid.pitch == pytest.approx(1 / n)
    assert grid.origin.tolist() == [0, 0, 0]
    assert grid.notes == ()
    assert grid.mesh_volume == pytest.approx(1.0)


def test_translated_scaled_box():
    mesh = box([10.3, -5.7, 2.1], [13.3, -4.2, 2.85])  # 3 x 1.5 x 0.75
    grid = voxelize(mesh, voxels=12)
    assert grid.pitch == pytest.approx(0.25)
    assert grid.shape == (12, 6, 3)
    assert grid.count == 12 * 6 * 3
    assert grid.origin == pytest.approx([10.3, -5.7, 2.1])


def test_pitch_mode_box():
    grid = voxelize(box([0, 0, 0], [2, 1, 1]), pitch=0.25)
    assert grid.shape == (8, 4, 4) and grid.count == 128


def test_face_diagonals_through_cell_centres():
    # trimesh's box splits every face along a diagonal; with pitch 1 on an integer cube the centres
    # (i + .5, i + .5) lie exactly on the diagonals x = y or x + y = n: each must count once
    n = 6
    mesh = box([0, 0, 0], [n, n, n])
    top = mesh.faces[mesh.face_normals[:, 2] > 0.5]
    assert len(top) == 2
    diagonal = mesh.vertices[np.intersect1d(top[0], top[1])][:, :2]  # the edge both top triangles share
    assert len(diagonal) == 2
    d = diagonal[1] - diagonal[0]
    centres = np.arange(n) + 0.5
    on_line = [(x, y) for x in centres for y in centres
               if d[0] * (y - diagonal[0][1]) - d[1] * (x - diagonal[0][0]) == 0]
    assert len(on_line) == n  # the test really puts centres on the edge
    w = winding_grid(mesh, 1.0, np.zeros(3), (n, n, n))
    assert w.min() == 1 and w.max() == 1


def test_columns_through_vertices_and_edges_count_once():
    # an octahedron of radius 4.5 whose corners sit on column centres: the central column passes through
    # the top and bottom corners, the axis columns through edges; no cell centre is on the surface
    r = 4.5
    c = np.array([4.5, 4.5, 4.5])
    corners = c + np.array([[r, 0, 0], [-r, 0, 0], [0, r, 0], [0, -r, 0], [0, 0, r], [0, 0, -r]])
    octahedron = trimesh.Trimesh(corners, process=False).convex_hull
    assert octahedron.is_volume
    w = winding_grid(octahedron, 1.0, np.zeros(3), (9, 9, 9))
    assert set(np.unique(w)) == {0, 1}
    a, b, k = np.meshgrid(*[np.arange(9) - 4] * 3, indexing="ij")
    expected = np.abs(a) + np.abs(b) + np.abs(k) <= 4
    assert (w == 1).sum() == expected.sum() == 129
    assert np.array_equal(w == 1, expected)


def test_sphere_count_matches_volume():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=10)
    for n in (20, 40):
        grid = voxelize(sphere, voxels=n)
        assert grid.count * grid.pitch**3 == pytest.approx(sphere.volume, rel=0.03)
        assert grid.mesh_volume == pytest.approx(sphere.volume)
        assert grid.notes == ()


def test_torus_keeps_its_hole():
    torus = trimesh.creation.torus(major_radius=2.0, minor_radius=0.8, major_sections=48, minor_sections=24)
    grid = voxelize(torus, voxels=20)
    nx, ny, _ = grid.shape
    assert not grid.filled[nx // 2 - 1:nx // 2 + 1, ny // 2 - 1:ny // 2 + 1, :].any()  # the hole
    assert grid.filled[:, ny // 2, :].any(axis=1)[[2, nx - 3]].all()  # the ring on both sides
    assert grid.count * grid.pitch**3 == pytest.approx(torus.volume, rel=0.05)
    assert grid.notes == ()


def test_overlapping_bodies_count_as_union_not_parity():
    a = box([0, 0, 0], [4, 4, 4])
    b = box([2, 1, 0], [6, 5, 4])
    both = trimesh.util.concatenate([a, b])  # not unioned: the overlap is inside twice
    w = winding_grid(both, 1.0, np.zeros(3), (6, 5, 4))
    assert w.max() == 2 and (w == 2).sum() == 2 * 3 * 4
    grid = voxelize(both, pitch=1.0)
    assert grid.count == 64 + 64 - 24
    assert grid.notes == ()


def test_hollow_box_cavity_is_filled_and_noted():
    outer = box([0, 0, 0], [6, 6, 6])
    inner = box([2, 2, 2], [4, 4, 4])
    inner.invert()
    hollow = trimesh.util.concatenate([outer, inner])
    assert hollow.volume == pytest.approx(216 - 8)
    grid = voxelize(hollow, voxels=6)
    assert grid.count == 216
    assert grid.notes == ("filled 1 enclosed cavity (8 cells)",)
    assert grid.mesh_volume == pytest.approx(208)


def test_two_separate_cubes_keep_the_larger():
    big = box([0, 0, 0], [3, 3, 3])
    small = box([5, 0, 0], [7, 2, 2])
    grid = voxelize(trimesh.util.concatenate([big, small]), pitch=1.0)
    assert grid.count == 27
    assert grid.notes == ("kept the largest of 2 components (27 of 35 cells)",)
    assert grid.shape == (3, 3, 3)  # cropped to the kept solid
    assert grid.origin.tolist() == [0, 0, 0]


def test_solidify_edge_connected_air_is_a_cavity():
    solid = np.ones((3, 3, 3), dtype=bool)
    solid[1, 1, 1] = False          # a pocket in the middle
    solid[0, 0, 1] = False          # an open notch on the corner edge, touching the pocket only along an edge
    filled, notes = solidify(solid)
    assert filled[1, 1, 1] and not filled[0, 0, 1]
    assert notes == ("filled 1 enclosed cavity (1 cell)",)


def test_solidify_face_connected_air_stays_open():
    solid = np.ones((3, 3, 3), dtype=bool)
    solid[1, 1, 1] = solid[0, 1, 1] = False  # a tunnel from the middle out through a face
    filled, notes = solidify(solid)
    assert not filled[1, 1, 1] and notes == ()


def test_solidify_diagonal_blocks_are_separate_components():
    solid = np.zeros((2, 2, 2), dtype=bool)
    solid[0, 0, 0] = solid[1, 1, 0] = True  # touch along an edge only: two 6-connected components
    filled, notes = solidify(solid)
    assert filled.sum() == 1
    assert notes == ("kept the largest of 2 components (1 of 2 cells)",)


def test_thin_plate_is_refused():
    plate = box([0, 0, 0], [10, 10, 0.1])
    assert refused(plate, voxels=10) == ("model is thinner than one voxel: 0.1 mm along z, under half the pitch "
                                         "of 1 mm; use more voxels")
    assert refused(plate, pitch=2.0) == ("model is thinner than one voxel: 0.1 mm along z, under half the pitch "
                                         "of 2 mm; use a smaller pitch (or a larger size)")
    assert voxelize(plate, voxels=100).count == 100 * 100  # a cell of 0.1 mm: one layer, centre inside
    assert voxelize(plate, voxels=200).count == 200 * 200 * 2  # half a cell thick: still sampled


def test_thin_walls_that_miss_every_cell_centre_are_refused():
    # a closed box with 0.1 mm walls: its bounding box is not thin, but every cell centre lies in the hollow
    outer = box([0, 0, 0], [10, 10, 10])
    inner = box([0.1, 0.1, 0.1], [9.9, 9.9, 9.9])
    inner.invert()
    shell = trimesh.util.concatenate([outer, inner])
    assert refused(shell, voxels=10) == ("model is thinner than one voxel: 0 of 1000 cells filled at pitch 1 mm; "
                                         "use more voxels")


def test_grid_is_centred_on_the_bounding_box():
    # 1 x 1 x 0.5 at pitch 0.3: 4 x 4 x 2 cells overhang by 0.2, 0.2 and 0.1, split evenly on both sides, so
    # every centre falls inside (a grid starting at the box corner would leave the last column outside)
    grid = voxelize(box([0, 0, 0], [1, 1, 0.5]), pitch=0.3)
    assert grid.origin == pytest.approx([-0.1, -0.1, -0.05])
    assert grid.shape == (4, 4, 2) and grid.count == 32


def test_symmetric_model_gives_symmetric_cells():
    cylinder = trimesh.creation.cylinder(radius=1.0, height=2.3, sections=64)
    filled = voxelize(cylinder, voxels=7).filled
    for axis in range(3):
        np.testing.assert_array_equal(filled, np.flip(filled, axis))


@pytest.mark.parametrize("kwargs, expected", [
    ({"voxels": 0}, "voxels must be a whole number of at least 1, got 0"),
    ({"voxels": -3}, "voxels must be a whole number of at least 1, got -3"),
    ({"voxels": 2.5}, "voxels must be a whole number of at least 1, got 2.5"),
    ({"pitch": 0.0}, "pitch must be a positive number of mm, got 0.0"),
    ({"pitch": -1.0}, "pitch must be a positive number of mm, got -1.0"),
    ({"pitch": float("nan")}, "pitch must be a positive number of mm, got nan"),
    ({}, "give exactly one of voxels or pitch"),
    ({"voxels": 10, "pitch": 1.0}, "give exactly one of voxels or pitch"),
])
def test_bad_options(kwargs, expected):
    assert refused(box([0, 0, 0], [1, 1, 1]), **kwargs) == expected


def test_absurd_grid_refused_before_work():
    message = refused(box([0, 0, 0], [1, 1, 1]), voxels=300)
    assert message == ("a grid of 300 x 300 x 300 = 27000000 cells is more than the limit of 16777216 (2**24); "
                       "use fewer voxels or a larger pitch")
    # the limit itself is allowed: 256^3 = 2**24
    assert grid_shape(np.array([[0, 0, 0], [1, 1, 1.0]]), voxels=256)[1] == (256, 256, 256)
    assert MAX_CELLS == 256**3


def test_grid_shape_rounds_exact_multiples_down():
    # 0.3 / 0.1 is 2.9999999999999996 in floating point and 0.7 / 0.1 is 6.999999999999999
    pitch, shape, origin = grid_shape(np.array([[0, 0, 0], [0.3, 0.7, 0.05]]), pitch=0.1)
    assert shape == (3, 7, 1)


SOLID_MODELS = [p for p in shared_models("wt_") if "_thin_" not in p.name and "_mech_" not in p.name]


@pytest.mark.shared
@pytest.mark.parametrize("path", SOLID_MODELS, ids=lambda p: p.name)
def test_real_models_voxel_volume_matches_mesh(path):
    mesh = load_mesh(path, size=60).mesh
    grid = voxelize(mesh, voxels=30)
    assert grid.volume == pytest.approx(mesh.volume, rel=0.05)
    assert grid.mesh_volume == pytest.approx(mesh.volume)
