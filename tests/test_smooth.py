"""Smooth-surface puzzles (issue 15): cover/core cells, the partition under the soundness rule, the printed
pieces, the pipeline and the CLI. Meshes are built in code (sphere, torus, rounded box); the bunny tests use
../shared/models and skip without it."""

from __future__ import annotations

import json
from pathlib import Path

import manifold3d
import numpy as np
import pytest
import trimesh
from conftest import one_line, run_cli, shared_model
from export_fixtures import freecad_step_report

import interlock
from interlock.core.cover import classify_cells, inside_volumes, model_manifold, touched_cells
from interlock.core.partition import PartitionOptions
from interlock.core.smooth_partition import assign_shell, checks, smooth_partition
from interlock.core.verify import verify_puzzle
from interlock.core.voxelize import grid_shape
from interlock.puzzle import DIRECTION_VECTORS, diagonal_flank_cells, piece_label
from interlock.solids.mesh_brep import mesh_solid
from interlock.solids.smooth import build_smooth_pieces


def _trimesh(solid: manifold3d.Manifold) -> trimesh.Trimesh:
    mesh = solid.to_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3],
                           np.asarray(mesh.tri_verts, dtype=np.int64), process=False)


def sphere(radius: float = 20.0) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=3, radius=radius)


def torus() -> trimesh.Trimesh:
    return trimesh.creation.torus(major_radius=20.0, minor_radius=9.0, major_sections=48, minor_sections=24)


def rounded_box(size=(40.0, 30.0, 24.0), radius: float = 4.0) -> trimesh.Trimesh:
    inner = [s - 2 * radius for s in size]
    core = manifold3d.Manifold.cube(inner, True)
    return _trimesh(core.minkowski_sum(manifold3d.Manifold.sphere(radius, 16)))


def _exact_classes(mesh: trimesh.Trimesh, pitch: float, origin: np.ndarray, shape) -> tuple[np.ndarray, np.ndarray]:
    """Cover and core by one exact intersection per cell (slow; small grids only)."""
    solid = model_manifold(mesh)
    cells = np.argwhere(np.ones(shape, dtype=bool))
    vol = inside_volumes(solid, pitch, origin, cells).reshape(shape)
    return vol > 1e-9 * pitch**3, np.abs(vol - pitch**3) < 1e-9 * pitch**3


@pytest.mark.parametrize("make", [sphere, torus, rounded_box])
def test_cover_and_core_are_exact(make):
    mesh = make()
    pitch, shape, origin = grid_shape(mesh.bounds, voxels=7)
    cover = classify_cells(mesh, pitch, origin, shape)
    exact_cover, exact_core = _exact_classes(mesh, pitch, origin, shape)
    assert np.array_equal(cover.cover, exact_cover)
    # conservative: a wholly inside cell is left out of the core only when the surface touches its boundary
    assert not (cover.core & ~exact_core).any()
    grazed = exact_core & ~cover.core
    assert np.array_equal(grazed, exact_core & touched_cells(mesh, pitch, origin, shape, 1e-6))
    assert cover.core.any() and cover.shell.any()
    # off the model's planes the classes are exact
    shifted = origin - 0.123 * pitch
    cover = classify_cells(mesh, pitch, shifted, tuple(s + 1 for s in shape))
    exact_cover, exact_core = _exact_classes(mesh, pitch, shifted, tuple(s + 1 for s in shape))
    assert np.array_equal(cover.cover, exact_cover) and np.array_equal(cover.core, exact_core)


def test_cover_of_a_box_on_grid_planes_has_no_empty_cells():
    # faces exactly on cell planes: the cells beyond them touch the surface only on their boundary
    mesh = trimesh.creation.box(extents=(30.0, 20.0, 20.0))
    mesh.apply_translation((15.0, 10.0, 10.0))
    cover = classify_cells(mesh, 10.0, np.array([-10.0, -10.0, -10.0]), (5, 4, 4))
    assert cover.cover.sum() == 3 * 2 * 2
    assert cover.core.sum() == 0  # every cell has a face on the surface: conservatively shell


def _sound(labels: np.ndarray, core_labels: np.ndarray, puzzle) -> None:
    """The soundness rule, checked from the definitions: every step free on all owned cells, interlocking on
    the core labels."""
    core_checks = verify_puzzle(core_labels, puzzle.disassembly)
    assert all(c.ok for c in core_checks), core_checks
    cover_checks = verify_puzzle(labels, puzzle.disassembly)
    assert all(c.ok for c in cover_checks), cover_checks
    # the rays, directly: no cell of a later piece in front of any cell of a piece along its direction
    for step in puzzle.disassembly:
        vec = np.array(DIRECTION_VECTORS[step.direction])
        for cell in np.argwhere(labels == step.piece):
            pos = cell + vec
            while all(0 <= pos[a] < labels.shape[a] for a in range(3)):
                assert labels[tuple(pos)] == 0 or labels[tuple(pos)] <= step.piece
                pos = pos + vec


@pytest.mark.parametrize("make,voxels,pieces", [(sphere, 9, 5), (rounded_box, 9, 6), (torus, 16, 5)])
def test_smooth_partition_is_sound(make, voxels, pieces):
    mesh = make()
    pitch, shape, origin = grid_shape(mesh.bounds, voxels=voxels)
    cover = classify_cells(mesh, pitch, origin, shape)
    solid = model_manifold(mesh)
    result = smooth_partition(cover, PartitionOptions(pieces=pieces, time_limit=30),
                              cell_volume=lambda c: inside_volumes(solid, pitch, origin, c),
                              model_volume=solid.volume())
    labels = result.puzzle.labels
    assert labels.max() == pieces
    # the core labels are the partitioned core, unchanged; every owned cell is a cover cell
    assert np.array_equal(labels[result.core_labels > 0], result.core_labels[result.core_labels > 0])
    assert not (labels > 0)[~cover.cover].any()
    assert not (result.core_labels > 0)[~cover.core].any()
    # owned + dropped == cover
    dropped = np.zeros(shape, dtype=bool)
    dropped[tuple(result.dropped.T)] = True
    assert np.array_equal((labels > 0) | dropped, cover.cover) and not (dropped & (labels > 0)).any()
    _sound(labels, result.core_labels, result.puzzle)
    assert all(c.ok for c in checks(result))
    assert result.lost_volume == pytest.approx(inside_volumes(solid, pitch, origin, result.dropped).sum())


def test_assign_shell_refuses_a_cell_in_a_sweep():
    from interlock.puzzle import DisassemblyStep, Puzzle

    # pieces 1 and 2 leave +z from the bottom row; piece 3 (stays) is the column x = 1
    labels = np.zeros((3, 1, 3), dtype=np.int32)
    labels[0, 0, 0] = 1
    labels[1, 0, :] = 3
    labels[2, 0, 0] = 2
    puzzle = Puzzle(labels=labels, pitch=1.0, origin=np.zeros(3),
                    disassembly=(DisassemblyStep(1, "+z"), DisassemblyStep(2, "+z")))
    cover = labels > 0
    cover[0, 0, 2] = True  # touches only piece 3, but lies in piece 1's sweep: no piece may take it
    cover[2, 0, 1] = True  # above piece 2: it may join piece 2 (its sweep), never piece 3
    out, dropped = assign_shell(labels, cover, puzzle)
    assert dropped.tolist() == [[0, 0, 2]]
    assert out[0, 0, 2] == 0 and out[2, 0, 1] == 2


def _gap_bound(labels: np.ndarray, pitch: float, clearance: float) -> float:
    """Upper bound of the volume the clearance removes from the owned cells: per pair of cells of different
    pieces, face neighbours pitch^2 * c, edge neighbours pitch * c^2, corner neighbours c^3 (each side)."""
    total = 0.0
    shape = labels.shape
    for cell in np.argwhere(labels > 0):
        for off in np.ndindex(3, 3, 3):
            d = np.array(off) - 1
            n = cell + d
            if not d.any() or not all(0 <= n[a] < shape[a] for a in range(3)):
                continue
            other = labels[tuple(n)]
            if other > 0 and other != labels[tuple(cell)]:
                k = int(np.abs(d).sum())
                total += pitch ** (3 - k) * clearance**k
    return total


@pytest.mark.parametrize("make,voxels,pieces", [(sphere, 9, 5), (rounded_box, 9, 6)])
def test_printed_pieces_inside_model_and_volumes_add_up(make, voxels, pieces):
    mesh = make()
    clearance = 0.1
    pitch, shape, origin = grid_shape(mesh.bounds, voxels=voxels)
    cover = classify_cells(mesh, pitch, origin, shape)
    solid = model_manifold(mesh)
    volume = lambda c: inside_volumes(solid, pitch, origin, c)  # noqa: E731
    result = smooth_partition(cover, PartitionOptions(pieces=pieces, time_limit=30), cell_volume=volume,
                              model_volume=solid.volume())
    built = build_smooth_pieces(solid, result.puzzle.labels, cover.core, pitch, origin, clearance, 0.8,
                                cell_volume=volume)
    owned = built.labels > 0
    owned_volume = float(volume(np.argwhere(owned)).sum())
    for p, body in built.manifolds.items():
        mesh_p = built.meshes[p]
        assert mesh_p.is_watertight and mesh_p.is_volume
        assert len(body.decompose()) == 1
        assert (body - solid).volume() < 1e-3  # inside the model
        cells = manifold3d.Manifold.batch_boolean(
            [manifold3d.Manifold.cube([pitch] * 3).translate(tuple(map(float, origin + pitch * c)))
             for c in np.argwhere(built.labels == p)], manifold3d.OpType.Add)
        assert (body - cells).volume() < 1e-3  # inside its own cells
        # pairs at least 2 * clearance apart (float32 vertices: a small tolerance)
        for q in range(p + 1, len(built.manifolds) + 1):
            assert (body ^ built.manifolds[q]).volume() < 1e-6
    total = sum(built.volumes.values())
    gaps = owned_volume - total - built.fragment_volume
    assert gaps >= -1e-3
    assert gaps <= _gap_bound(built.labels, pitch, clearance) + 1e-3
    lost = result.lost_volume + built.wall_volume
    assert owned_volume + lost == pytest.approx(solid.volume(), rel=1e-6)


def test_thin_cut_walls_are_dropped():
    # a 40 x 40 x 40.3 box on a 10 mm grid from the origin: the top layer holds 0.3 mm of model
    mesh = trimesh.creation.box(extents=(40.0, 40.0, 40.3))
    mesh.apply_translation((20.0, 20.0, 20.15))
    origin = np.zeros(3)
    cover = classify_cells(mesh, 10.0, origin, (4, 4, 5))
    assert cover.cover.sum() == 80 and cover.core.sum() == 12  # cells on the box planes are shell
    labels = np.where(cover.cover, 1, 0).astype(np.int32)
    labels[0, 0, :] = 2
    labels[:, :, 4] = 2  # piece 2: a column and the thin top layer, cut from piece 1 by a horizontal face
    solid = model_manifold(mesh)
    built = build_smooth_pieces(solid, labels, cover.core, 10.0, origin, 0.1, 0.8,
                                cell_volume=lambda c: inside_volumes(solid, 10.0, origin, c))
    assert len(built.wall_dropped) == 15
    assert built.wall_volume == pytest.approx(15 * 100 * 0.3, rel=1e-4)
    assert built.labels[0, 0, 4] == 2 and (built.labels[:, :, 4] > 0).sum() == 1
    # with a thinner minimum the layer stays
    kept = build_smooth_pieces(solid, labels, cover.core, 10.0, origin, 0.1, 0.15)
    assert len(kept.wall_dropped) == 0


def test_mesh_solid_is_a_valid_brep_of_the_mesh():
    body = manifold3d.Manifold.sphere(10.0, 32) - manifold3d.Manifold.cube([20.0, 20.0, 20.0])
    mesh = _trimesh(body)
    result = mesh_solid(mesh)
    assert result.solid.is_valid
    assert result.solid.volume == pytest.approx(mesh.volume, rel=1e-9)
    assert result.faces < result.triangles  # the three flat cuts are merged
    small = mesh_solid(_trimesh(body), budget=200, scale=10.0)
    assert small.triangles <= 200 and small.input_triangles == result.triangles and small.solid.is_valid


# --------------------------------------------------------------------------------------------------
# pipeline and CLI


@pytest.fixture
def model_files(tmp_path: Path) -> dict[str, Path]:
    out = {}
    for name, mesh in (("sphere", sphere()), ("plate", trimesh.creation.box(extents=(100.0, 100.0, 6.0)))):
        path = tmp_path / f"{name}.stl"
        mesh.export(path)
        out[name] = path
    return out


def _make(model: Path, out: Path, formats=("stl",), **kw):
    kw.setdefault("voxels", 9)
    kw.setdefault("pieces", 5)
    result = interlock.make(model, surface="smooth", **kw)
    result.write(out, formats=formats, render=False, force=True)
    return result


def test_pipeline_is_deterministic_and_writes_smooth_outputs(model_files, tmp_path):
    a = _make(model_files["sphere"], tmp_path / "a", formats=("stl", "step", "3mf"))
    b = _make(model_files["sphere"], tmp_path / "b")
    doc = json.loads((tmp_path / "a" / "puzzle.json").read_bytes())
    assert doc["surface"] == "smooth" and doc["min_wall"] == 0.8
    assert (tmp_path / "a" / "source.stl").read_bytes() == (tmp_path / "b" / "source.stl").read_bytes()
    for piece in doc["pieces"]:
        for kind in ("stl", "step"):
            assert (tmp_path / "a" / piece["files"][kind]).is_file()
        stl = trimesh.load(tmp_path / "a" / piece["files"]["stl"])
        assert stl.is_watertight and stl.volume == pytest.approx(piece["volume"], rel=1e-4)
    assert (tmp_path / "a" / "plate-1.3mf").is_file()
    assert all(c["ok"] for c in a.summary["verification"])
    assert a.summary["smooth"]["lost_volume"] >= 0
    # same seed, same bytes (formats do not change puzzle.json's pieces but do change its files: compare b twice)
    c = _make(model_files["sphere"], tmp_path / "c")
    assert (tmp_path / "c" / "puzzle.json").read_bytes() == (tmp_path / "b" / "puzzle.json").read_bytes()
    assert b.summary["smooth"]["triangles"] == c.summary["smooth"]["triangles"]


@pytest.mark.external
def test_freecad_opens_the_smooth_step_pieces_as_valid_solids(model_files, tmp_path):
    """The STEP assembly of a smooth puzzle opens in FreeCAD as one valid solid per piece, with the pieces'
    volumes, no overlaps, and at least 2 x clearance between every two."""
    result = _make(model_files["sphere"], tmp_path / "s", formats=("step",))
    report = freecad_step_report(tmp_path / "s" / "assembly.step", tmp_path)
    volumes = {piece_label(p["id"], result.puzzle.piece_count, result.puzzle.key): p["volume"]
               for p in result.summary["pieces"]}
    assert sorted(report["pieces"]) == sorted(volumes)
    for label, got in report["pieces"].items():
        assert got["solids"] == 1 and got["valid"], label
        assert got["volume"] == pytest.approx(volumes[label], rel=1e-5), label
    for a, b, common, distance in report["pairs"]:
        assert common == pytest.approx(0.0, abs=1e-6), (a, b)
        assert distance >= 2 * 0.1 - 1e-5, (a, b)


def test_voxel_output_has_no_surface_key(model_files, tmp_path):
    interlock.make(model_files["sphere"], voxels=8, pieces=4).write(tmp_path / "v", formats=("stl",), render=False)
    assert "surface" not in json.loads((tmp_path / "v" / "puzzle.json").read_text())


def test_cli_smooth_end_to_end_and_exit_codes(model_files, tmp_path, capsys):
    code, out, _ = run_cli(capsys, "make", model_files["sphere"], "--surface", "smooth", "--voxels", "9",
                           "--pieces", "5", "--formats", "stl", "--no-render", "--out", tmp_path / "s", "--quiet")
    assert code == 0 and (tmp_path / "s" / "source.stl").is_file()
    code, _, err = run_cli(capsys, "make", model_files["sphere"], "--surface", "round", "--out", tmp_path / "x")
    assert code == 2
    code, _, err = run_cli(capsys, "make", model_files["sphere"], "--surface", "smooth", "--min-wall", "-1",
                           "--out", tmp_path / "x")
    assert code == 2
    code, _, err = run_cli(capsys, "make", model_files["sphere"], "--surface", "smooth", "--min-wall", "9",
                           "--voxels", "9", "--out", tmp_path / "x")
    assert code == 3 and "--min-wall" in one_line(err)
    code, _, err = run_cli(capsys, "make", model_files["plate"], "--surface", "smooth", "--voxels", "10",
                           "--pieces", "6", "--out", tmp_path / "x")
    assert code == 3 and "too thin for --surface smooth" in one_line(err)
    assert not (tmp_path / "x").exists()


@pytest.mark.shared
@pytest.mark.parametrize("voxels,pieces", [(12, 10), (20, 24)])
def test_bunny_smooth_puzzles_verify(voxels, pieces, tmp_path):
    model = shared_model("wt_organic_bunny_closed.off")
    result = interlock.make(model, size=120.0, voxels=voxels, pieces=pieces, surface="smooth")
    result.write(tmp_path / "b", formats=("stl",), render=False)
    assert result.puzzle.piece_count == pieces
    assert all(c["ok"] for c in result.summary["verification"])
    doc = json.loads((tmp_path / "b" / "puzzle.json").read_text())
    volumes = [p["volume"] for p in doc["pieces"]]
    assert min(volumes) > 0
    # the printed volume plus what was lost stays within the gaps of the model's volume
    assert sum(volumes) + doc["lost_volume"] <= doc["mesh_volume"] * (1 + 1e-6)
    assert sum(volumes) + doc["lost_volume"] >= 0.9 * doc["mesh_volume"]
    for piece in doc["pieces"]:
        mesh = trimesh.load(tmp_path / "b" / piece["files"]["stl"])
        assert mesh.is_watertight and mesh.is_volume
    report = interlock.verify(tmp_path / "b")  # the printed geometry itself: gaps, slides, blocking graphs
    assert report.ok, [(c.name, c.detail) for c in report.failed]
    assert {"gaps", "slides", "interlocking (geometry)", "coverage"} <= {c.name for c in report.checks}


def test_diagonal_flank_cells_are_the_unowned_cells_beside_edge_and_corner_contacts():
    labels = np.zeros((5, 5, 5), dtype=np.int32)
    labels[0, 0, 0], labels[1, 1, 0] = 1, 2  # an edge contact of two pieces, both flanks unowned
    labels[3, 3, 3], labels[4, 4, 4] = 3, 3  # one piece touching itself at a corner: no flank
    flanks = diagonal_flank_cells(labels)
    assert sorted(map(tuple, np.argwhere(flanks))) == [(0, 1, 0), (1, 0, 0)]
    labels[0, 1, 0] = 1  # an owned flank is not a flank cell; the other stays
    assert sorted(map(tuple, np.argwhere(diagonal_flank_cells(labels)))) == [(1, 0, 0)]
    corner = np.zeros((2, 2, 2), dtype=np.int32)
    corner[0, 0, 0], corner[1, 1, 1] = 1, 2
    assert int(diagonal_flank_cells(corner).sum()) == 6


def test_default_model_smooth_pieces_keep_two_clearances_beside_cells_outside_the_model(tmp_path):
    """The built-in model's pieces meet along edges beside cells outside the model (its chamfers reach those
    edges): eroded against those cells too, every pair stays 2 x clearance apart (it was sqrt(2) x before)."""
    result = interlock.make(None, surface="smooth")
    result.write(tmp_path / "d", formats=("stl",), render=False)
    assert diagonal_flank_cells(result.puzzle.labels).any()
    report = interlock.verify(tmp_path / "d")
    assert report.ok, [(c.name, c.detail) for c in report.failed]
    assert "gaps" in {c.name for c in report.checks}
