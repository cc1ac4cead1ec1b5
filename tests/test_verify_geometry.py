"""The geometric verifier of smooth puzzles (interlock.core.verify_geometry), on a fixture built in code."""

from __future__ import annotations

import dataclasses
import json
import shutil

import manifold3d
import numpy as np
import pytest
import smooth_fixtures as sf
import trimesh
from conftest import run_cli

from interlock.core.verify import verify_directory
from interlock.core.verify_geometry import GEOMETRY_CHECKS, cells_solid, piece_region, sweep_solids, verify_smooth
from interlock.puzzle import DisassemblyStep
from interlock.puzzle_file import read_puzzle_json


@pytest.fixture(scope="module")
def meshes():
    return sf.piece_meshes()


@pytest.fixture(scope="module")
def folder(tmp_path_factory, meshes):
    return sf.write_folder(tmp_path_factory.mktemp("smooth") / "puzzle", meshes)


def _failed(checks) -> dict[str, str]:
    return {c.name: c.detail for c in checks if not c.ok}


def _tampered(tmp_path, meshes, piece, mesh):
    changed = dict(meshes)
    changed[piece] = mesh
    return sf.write_folder(tmp_path / "tampered", changed)


def test_the_fixture_passes_every_check(folder, capsys):
    checks = verify_directory(folder)
    assert _failed(checks) == {}
    names = [c.name for c in checks]
    for name in ("partition", "disassembly", "interlocking", *GEOMETRY_CHECKS):
        assert name in names
    assert "volumes" not in names  # the voxel erosion volumes do not apply to smooth pieces
    code, out, err = run_cli(capsys, "verify", folder)
    assert code == 0, err
    assert "FAIL" not in out and "ok   interlocking (geometry):" in out


def test_the_numbers_add_up(folder, meshes):
    """Model volume = pieces + gaps (no fragment is lost in the fixture); the gap is exactly 2 x clearance."""
    checks = {c.name: c.detail for c in verify_smooth(read_puzzle_json(folder / "puzzle.json"), folder)}
    assert "fragments 0 " in checks["coverage"] and "uncovered 0 " in checks["coverage"]
    assert "smallest 0.4 mm" in checks["gaps"]
    assert "all 2 stages" in checks["interlocking (geometry)"]
    pieces = sum(m.volume for m in meshes.values())
    assert pieces < sf.model().volume()


def test_a_mirrored_piece_fails(tmp_path, meshes):
    mesh = meshes[1].copy()
    centre = mesh.bounds.mean(axis=0)
    flip = np.eye(4)
    flip[0, 0], flip[0, 3] = -1.0, 2 * centre[0]
    mesh.apply_transform(flip)  # trimesh keeps the winding outward
    assert mesh.volume == pytest.approx(meshes[1].volume)
    failed = _failed(verify_directory(_tampered(tmp_path, meshes, 1, mesh)))
    assert "inside cells" in failed and failed["inside cells"].startswith("piece 1:")
    assert "inside model" not in failed  # piece 1 lies inside the box: only its cells tell
    assert "slides" in failed


def test_a_piece_moved_by_1_mm_fails(tmp_path, meshes):
    mesh = meshes[2].copy()
    mesh.apply_translation([1.0, 0.0, 0.0])
    failed = _failed(verify_directory(_tampered(tmp_path, meshes, 2, mesh)))
    for name in ("inside model", "inside cells", "coverage", "gaps"):
        assert failed[name].startswith("piece") or failed[name].startswith("pieces"), name
    assert "piece 2" in failed["inside cells"]


def test_a_piece_grown_past_the_model_surface_fails(tmp_path, meshes):
    piece = meshes[1]
    outer = piece.vertices[np.argmax(np.linalg.norm(piece.vertices - [20.0, 20.0, 15.0], axis=1))]
    bump = trimesh.creation.box([2.0, 2.0, 2.0])
    bump.apply_translation(outer)
    grown = trimesh.boolean.union([piece, bump], engine="manifold")
    failed = _failed(verify_directory(_tampered(tmp_path, meshes, 1, grown)))
    assert failed["inside model"].startswith("piece 1: ")
    assert "lies outside the model" in failed["inside model"]


def test_a_piece_replaced_by_an_equal_volume_box_fails(tmp_path, meshes):
    box = trimesh.creation.box([1.0, 1.0, 1.0])
    box.apply_scale(meshes[3].volume ** (1 / 3))
    box.apply_translation(meshes[3].center_mass)
    failed = _failed(verify_directory(_tampered(tmp_path, meshes, 3, box)))
    assert failed["inside cells"].startswith("piece 3: ")
    assert failed["coverage"].startswith("piece 3: ")


def test_a_missing_piece_fails(tmp_path, folder, capsys):
    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    (copy / "pieces" / "piece-03.stl").unlink()
    failed = _failed(verify_directory(copy))
    assert failed["solids"] == "piece 3 (pieces/piece-03.stl): file not found"
    assert failed["coverage"].startswith("not checked")
    code, _, err = run_cli(capsys, "verify", copy)
    assert code == 1 and "checks failed" in err


def test_a_missing_or_broken_model_fails(tmp_path, folder):
    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    (copy / "source.stl").unlink()
    assert _failed(verify_directory(copy))["model"] == "source.stl: file not found"
    broken = trimesh.creation.box([10.0, 10.0, 10.0])
    broken.update_faces(np.arange(len(broken.faces)) != 0)
    (copy / "source.stl").write_bytes(trimesh.exchange.stl.export_stl(broken))
    assert _failed(verify_directory(copy))["model"].startswith("source.stl: not closed")


def test_a_wrong_clearance_in_puzzle_json_fails(tmp_path, folder):
    """Pieces made at 0.2 mm but recorded at 0.3 mm do not keep the recorded erosion."""
    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    doc = json.loads((copy / "puzzle.json").read_text())
    doc["clearance"] = 0.3
    (copy / "puzzle.json").write_text(json.dumps(doc))
    failed = _failed(verify_directory(copy))
    assert "inside cells" in failed and "gaps" in failed


def test_blocking_lost_on_the_printed_geometry_fails_only_the_geometric_interlocking(tmp_path):
    """Cut a 3 mm slab out of the model on piece 2's side of its +x faces against piece 4: the cells still
    interlock, but printed piece 2 can slide along +x at the first stage."""
    boxes = []
    for cell in np.argwhere(sf.LABELS == 2):
        if cell[0] + 1 < sf.LABELS.shape[0] and sf.LABELS[cell[0] + 1, cell[1], cell[2]] == 4:
            lo = sf.PITCH * cell.astype(float) + [sf.PITCH - 3.0, 0.0, 0.0]
            boxes.append(manifold3d.Manifold.cube([3.0, sf.PITCH, sf.PITCH]).translate(lo.tolist()))
    assert boxes
    original = sf.model
    try:
        sf.model = lambda: original() - manifold3d.Manifold.batch_boolean(boxes, manifold3d.OpType.Add)
        cut = sf.write_folder(tmp_path / "cut")
    finally:
        sf.model = original
    failed = _failed(verify_directory(cut))
    assert list(failed) == ["interlocking (geometry)"]
    assert failed["interlocking (geometry)"].startswith("stage 1 (4 pieces left, key 1): piece 2 (not the key 1) "
                                                        "can move along +x")


def test_a_step_whose_slide_collides_fails(folder):
    record = read_puzzle_json(folder / "puzzle.json")
    steps = list(record.puzzle.disassembly)
    steps[0] = DisassemblyStep(steps[0].piece, "-z")  # the key cannot leave downwards: piece 4 is below it
    record = dataclasses.replace(record, puzzle=dataclasses.replace(record.puzzle, disassembly=tuple(steps)))
    failed = _failed(verify_smooth(record, folder))
    assert failed["slides"].startswith("stage 1: piece 1 sliding -z hits piece ")


def test_the_sweep_is_exact(meshes):
    """The patch solids plus the piece equal the union of one prism per forward triangle (the definition)."""
    piece = manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(meshes[4].vertices, dtype=np.float32),
                                                tri_verts=np.asarray(meshes[4].faces, dtype=np.uint32)))
    for direction, reach in (("+z", 50.0), ("-x", 10.0)):
        solids = sweep_solids(piece, direction, reach)
        fast = manifold3d.Manifold.batch_boolean([piece, *solids], manifold3d.OpType.Add)
        axis = "xyz".index(direction[1])
        sign = 1.0 if direction[0] == "+" else -1.0
        d = np.zeros(3)
        d[axis] = sign
        mesh = piece.to_mesh()
        v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
        t = np.asarray(mesh.tri_verts)
        normal = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
        top = max(reach, float(sign * v[:, axis].max() if sign > 0 else sign * v[:, axis].min())) + 1.0
        prisms = []
        for tri in t[normal @ d > 0]:
            p = v[tri]
            q = p.copy()
            q[:, axis] = sign * top
            prisms.append(manifold3d.Manifold.hull_points(np.concatenate([p, q])))
        slow = manifold3d.Manifold.batch_boolean([piece, *prisms], manifold3d.OpType.Add)
        assert fast.volume() == pytest.approx(slow.volume(), rel=1e-9), direction
        assert (slow - fast).volume() < 1e-6 and (fast - slow).volume() < 1e-6


def test_piece_region_matches_the_definition():
    """R(P) equals own cells minus every other piece's grown cells (all of them, not only the neighbours)."""
    origin = (0.0, 0.0, 0.0)
    for piece in range(1, 5):
        region = piece_region(sf.LABELS, piece, sf.PITCH, origin, sf.CLEARANCE)
        own = cells_solid(np.argwhere(piece == sf.LABELS), sf.PITCH, origin)
        others = cells_solid(np.argwhere((sf.LABELS > 0) & (piece != sf.LABELS)), sf.PITCH, origin, sf.CLEARANCE)
        assert region.volume() == pytest.approx((own - others).volume(), rel=1e-12)


def test_a_dropped_cell_is_fine_for_cover_and_coverage_when_its_volume_is_reported_lost(tmp_path):
    """A shell cell dropped (label 0) leaves its model volume uncovered: fine when lost_volume says so."""
    labels = sf.LABELS.copy()
    corner = (3, 3, 2)  # a rounded corner cell of piece 1
    assert labels[corner] == 1
    labels[corner] = 0
    box = manifold3d.Manifold.cube([sf.PITCH] * 3).translate((sf.PITCH * np.array(corner, dtype=float)).tolist())
    lost = (sf.model() ^ box).volume()
    assert 0 < lost < sf.PITCH**3
    meshes = sf.piece_meshes(labels=labels)
    honest = sf.write_folder(tmp_path / "honest", meshes, labels=labels, lost_volume=lost)
    failed = _failed(verify_directory(honest))
    # Pieces meeting diagonally across the dropped cell keep only sqrt(2) x clearance there (the contract erodes
    # against other pieces' cells only): the gaps check says so, nothing else fails.
    assert list(failed) == ["gaps"]
    assert "apart, less than 2 x clearance = 0.4 mm (sqrt(2) x clearance" in failed["gaps"]
    gap = float(failed["gaps"].split(" mm apart")[0].split()[-1])
    assert gap == pytest.approx(np.sqrt(2) * sf.CLEARANCE, abs=1e-5)
    silent = sf.write_folder(tmp_path / "silent", meshes, labels=labels, lost_volume=0.0)
    failed = _failed(verify_directory(silent))
    assert set(failed) == {"cover", "coverage", "gaps"}
    assert "lies in no owned cell, but puzzle.json reports 0 mm^3 lost" in failed["cover"]


def test_a_wrong_lost_volume_fails_coverage(tmp_path, meshes):
    folder = sf.write_folder(tmp_path / "wrong", meshes, lost_volume=50.0)
    failed = _failed(verify_directory(folder))
    assert list(failed) == ["coverage"]
    assert failed["coverage"].startswith("puzzle.json reports 50 mm^3 lost but the dropped fragments and cells hold 0")
