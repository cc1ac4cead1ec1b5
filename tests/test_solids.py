"""B-rep solids of eroded pieces: valid, one closed shell, one face per flat region, exact volume."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from build123d import Box, Location, Solid
from OCP.BRep import BRep_Tool
from OCP.BRepAlgoAPI import BRepAlgoAPI_Common
from OCP.BRepGProp import BRepGProp
from OCP.GProp import GProp_GProps
from test_erosion import (
    CUBE_MINUS_ONE,
    EDGE_ONLY,
    L_TRICUBE,
    PINCHED_RING,
    SINGLE,
    random_piece,
    three_cube_labels,
)

from interlock.puzzle import DisassemblyStep, Puzzle
from interlock.solids.brep import piece_solid, puzzle_solids, shape_is_valid
from interlock.solids.erosion import boundary_faces, eroded_boxes, eroded_volume

P, C = 10.0, 0.3


def assert_good_solid(solid: Solid, cells, shells: int = 1) -> None:
    cells = np.asarray(cells)
    assert isinstance(solid, Solid)
    assert solid.is_valid and shape_is_valid(solid)
    assert len(solid.shells()) == shells
    assert all(BRep_Tool.IsClosed_s(s.wrapped) and s.is_manifold for s in solid.shells())
    assert solid.volume == pytest.approx(eroded_volume(cells, P, C), rel=1e-6)
    # one face per flat region: exactly the merged planar faces of the erosion
    assert len(solid.faces()) == len(boundary_faces(cells))


def fused_boxes(cells) -> Solid:
    """Baseline for comparison only: the decomposed boxes fused by OCCT and cleaned (slow for big pieces)."""
    boxes = eroded_boxes(np.asarray(cells)).evaluate(P, C)
    parts = [Box(*(hi - lo)).moved(Location(tuple((lo + hi) / 2))) for lo, hi in boxes]
    shape = parts[0]
    if len(parts) > 1:
        shape = parts[0].fuse(*parts[1:])
    return shape.clean().solids()[0]


def common_volume(a: Solid, b: Solid) -> float:
    props = GProp_GProps()
    BRepGProp.VolumeProperties_s(BRepAlgoAPI_Common(a.wrapped, b.wrapped).Shape(), props)
    return props.Mass()


def test_single_cell_is_a_box_with_six_faces():
    s = piece_solid(np.array(SINGLE), P, C, (0, 0, 0))
    assert_good_solid(s, SINGLE)
    assert len(s.faces()) == 6 and len(s.edges()) == 12 and len(s.vertices()) == 8
    bb = s.bounding_box()
    assert pytest.approx((C, P - C), abs=1e-12) == (bb.min.X, bb.max.Z)


@pytest.mark.parametrize("cells, faces", [(L_TRICUBE, 8), (CUBE_MINUS_ONE, 9)])
def test_concave_pieces_have_merged_faces(cells, faces):
    s = piece_solid(np.array(cells), P, C, (0, 0, 0))
    assert_good_solid(s, cells)
    assert len(s.faces()) == faces


@pytest.mark.parametrize("cells", [L_TRICUBE, CUBE_MINUS_ONE, PINCHED_RING])
def test_same_solid_as_fusing_the_boxes(cells):
    ours = piece_solid(np.array(cells), P, C, (0, 0, 0))
    baseline = fused_boxes(cells)
    assert ours.volume == pytest.approx(baseline.volume, rel=1e-9)
    assert common_volume(ours, baseline) == pytest.approx(ours.volume, rel=1e-9)
    assert len(ours.faces()) == len(baseline.faces())


def test_self_touching_face_loop_is_a_valid_solid():
    assert_good_solid(piece_solid(np.array(PINCHED_RING), P, C, (0, 0, 0)), PINCHED_RING)


def test_enclosed_cavity_becomes_an_inner_shell():
    cells = [c for c in itertools.product(range(3), repeat=3) if c != (1, 1, 1)]
    s = piece_solid(np.array(cells), P, C, (0, 0, 0))
    assert_good_solid(s, cells, shells=2)
    assert s.volume == pytest.approx((3 * P - 2 * C) ** 3 - (P + 2 * C) ** 3, rel=1e-12)


def test_cells_meeting_only_along_an_edge_are_refused():
    with pytest.raises(ValueError, match="not 6-connected"):
        piece_solid(np.array(EDGE_ONLY), P, C, (0, 0, 0))


@pytest.mark.parametrize("seed", range(4))
def test_random_pieces_are_valid_solids(seed):
    cells = random_piece(np.random.default_rng(100 + seed), shape=(6, 5, 4))
    assert_good_solid(piece_solid(cells, P, C, (3.0, -2.0, 7.5)), cells)


def test_puzzle_solids_keeps_pieces_apart():
    lab = three_cube_labels()
    puzzle = Puzzle(labels=lab, pitch=P, origin=np.array([1.0, 2.0, 3.0]),
                    disassembly=(DisassemblyStep(4, "+x"), DisassemblyStep(3, "-x"), DisassemblyStep(2, "+z")))
    solids = puzzle_solids(puzzle, C)
    assert sorted(solids) == [1, 2, 3, 4]
    for k, s in solids.items():
        assert s.is_valid
        assert s.volume == pytest.approx(eroded_volume(puzzle.piece_voxels(k), P, C), rel=1e-6)
        bb = s.bounding_box()
        assert bb.min.X >= 1.0 + C - 1e-9 and bb.max.Z <= 3.0 + 3 * P - C + 1e-9
    for a, b in itertools.combinations(solids, 2):
        assert common_volume(solids[a], solids[b]) == pytest.approx(0.0, abs=1e-9)
        assert solids[a].distance_to(solids[b]) == pytest.approx(2 * C, rel=1e-9)


# --------------------------------------------------------------------------------------------------
# issue 19: one polygon extraction per piece, shared by the mesh and the solid; the cheap shell check


def _step_text(solid) -> bytes:
    from interlock.export.step import _step_bytes

    return _step_bytes(solid)


@pytest.mark.parametrize("cells", [SINGLE, L_TRICUBE, CUBE_MINUS_ONE, PINCHED_RING])
def test_solid_from_shared_polygons_is_the_piece_solid(cells):
    from interlock.solids.brep import solid_from_polygons
    from interlock.solids.erosion import piece_polygons

    cells = np.array(cells)
    shared = solid_from_polygons(*piece_polygons(cells, P, C, (1.0, 2.0, 3.0)), len(cells))
    own = piece_solid(cells, P, C, (1.0, 2.0, 3.0))
    assert_good_solid(shared, cells)  # BRepCheck_Analyzer still accepts every solid built without it
    assert _step_text(shared) == _step_text(own)


def test_the_shell_check_refuses_open_or_misoriented_loops():
    from interlock.solids.brep import _closed_surface_error
    from interlock.solids.erosion import PolygonFace, piece_polygons

    _, faces = piece_polygons(np.array(L_TRICUBE), P, C)
    assert _closed_surface_error(faces) is None
    assert _closed_surface_error(faces[1:]) == "an edge is not shared by two faces"  # a face missing: open
    flipped = [PolygonFace(axis=faces[0].axis, normal=faces[0].normal,
                           loops=tuple(loop[::-1] for loop in faces[0].loops))] + faces[1:]
    assert _closed_surface_error(flipped) == "an edge is run twice in the same direction"
    assert _closed_surface_error([]) == "it has no faces"


def test_a_surface_that_is_not_closed_is_refused_with_its_reason():
    from interlock.solids.brep import solid_from_polygons
    from interlock.solids.erosion import piece_polygons

    vertices, faces = piece_polygons(np.array(SINGLE), P, C)
    with pytest.raises(ValueError, match="not valid: an edge is not shared by two faces"):
        solid_from_polygons(vertices, faces[:-1], 1)


@pytest.mark.parametrize("jobs", [1, 2])
def test_piece_surfaces_give_the_piece_meshes_and_the_solids_their_polygons(jobs, tmp_path):
    from interlock.export.formats import ExportJob, piece_surfaces
    from interlock.solids.erosion import piece_mesh

    lab = three_cube_labels()
    puzzle = Puzzle(labels=lab, pitch=P, origin=np.array([1.0, 2.0, 3.0]),
                    disassembly=(DisassemblyStep(4, "+x"), DisassemblyStep(3, "-x"), DisassemblyStep(2, "+z")))
    meshes, polygons = piece_surfaces(puzzle, C, None, jobs=jobs)
    assert sorted(meshes) == sorted(polygons) == [1, 2, 3, 4]
    for piece, mesh in meshes.items():
        expected = piece_mesh(puzzle.piece_voxels(piece), P, C, puzzle.origin)
        assert np.array_equal(mesh.vertices, expected.vertices) and np.array_equal(mesh.faces, expected.faces)
    shared = ExportJob(puzzle=puzzle, clearance=C, folder=tmp_path, meshes=meshes, polygons=polygons, jobs=jobs).solids
    own = puzzle_solids(puzzle, C)
    assert [_step_text(shared[p]) for p in sorted(shared)] == [_step_text(own[p]) for p in sorted(own)]
