"""Engraved piece numbers (--labels, issue 20): placement on hidden contact faces, exact volumes in every
format (meshes, STEP, OpenSCAD, FreeCAD), puzzle.json unchanged but for the record, determinism."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh
from export_fixtures import cup_and_plug, freecad_check, require_program, three_piece_cube

import interlock
from interlock.cli import main as cli_main
from interlock.errors import BadInputError
from interlock.export.freecad import build_fcstd, write_freecad_macro
from interlock.export.scad import scad_source
from interlock.options import WriteOptions, check_labels
from interlock.pipeline import write
from interlock.puzzle import DisassemblyStep, Puzzle, piece_label
from interlock.solids.brep import piece_solid
from interlock.solids.erosion import eroded_volume, piece_mesh
from interlock.solids.labels import (
    GLYPHS,
    LABEL_DEPTH_MM,
    LABEL_PIXEL_MAX_MM,
    LABEL_PIXEL_MIN_MM,
    _axes_of_text,
    _fit,
    _up_axis,
    engrave_mesh,
    engrave_solid,
    plan_labels,
    text_boxes,
)

CLEARANCE = 0.1
MIN_WALL = 0.8


def slabs(count: int = 12, pitch: float = 10.0) -> Puzzle:
    """``count`` 1 x 3 x 3 slabs side by side along x (ids up to two digits); not an interlocking puzzle."""
    labels = np.repeat(np.arange(1, count + 1, dtype=np.int64), 9).reshape(count, 3, 3)
    return Puzzle(labels=labels, pitch=pitch, origin=np.array([1.0, -2.0, 0.5]),
                  disassembly=tuple(DisassemblyStep(p, "-x") for p in range(1, count)))


PUZZLES = {"three_piece_cube": three_piece_cube, "cup_and_plug": cup_and_plug, "slabs": slabs}


# --- the font -------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("text", ["0", "1", "7", "10", "58", "1234567890"])
def test_text_boxes_cover_exactly_the_glyph_pixels(text):
    rects = text_boxes(text)
    painted = np.zeros((5, 4 * len(text) - 1), dtype=np.int64)
    for c0, c1, r0, r1 in rects:
        painted[r0:r1, c0:c1] += 1
    expected = np.zeros_like(painted)
    for n, char in enumerate(text):
        for row, line in enumerate(GLYPHS[char]):
            for col, mark in enumerate(line):
                expected[row, 4 * n + col] = mark == "#"
    assert np.array_equal(painted, expected)  # every pixel once: the boxes are disjoint and cover the glyphs


def test_unknown_character_is_refused():
    with pytest.raises(ValueError, match="no glyph"):
        text_boxes("1a")


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("normal", [1, -1])
@pytest.mark.parametrize("rank", [0, 1])
def test_text_reads_the_right_way_round_from_outside(axis, normal, rank):
    up_axis = _up_axis(axis, rank)
    assert up_axis != axis
    right, up = _axes_of_text(axis, normal, up_axis)
    outward = np.zeros(3, dtype=np.int64)
    outward[axis] = normal
    assert np.array_equal(np.cross(right, up), outward) and up[up_axis] == 1


@pytest.mark.parametrize("axis", [0, 1])
def test_on_a_square_vertical_face_the_text_stands_upright(axis):
    pixel, rank = _fit(20.0, 20.0, 3, axis)
    assert pixel == LABEL_PIXEL_MAX_MM and _up_axis(axis, rank) == 2


# --- placement ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(PUZZLES))
def test_every_engraving_is_on_a_hidden_contact_face(name):
    puzzle = PUZZLES[name]()
    labels, pitch, origin = puzzle.labels, puzzle.pitch, np.asarray(puzzle.origin)
    engravings, skipped = plan_labels(labels, pitch, CLEARANCE, MIN_WALL)
    assert skipped == [] and sorted(engravings) == list(range(1, puzzle.piece_count + 1))
    hull_lo, hull_hi = origin, origin + pitch * np.asarray(labels.shape)
    meshes = {p: piece_mesh(puzzle.piece_voxels(p), pitch, CLEARANCE, origin) for p in engravings}
    for piece, engraving in engravings.items():
        assert engraving.text == str(piece)
        assert LABEL_PIXEL_MIN_MM <= engraving.pixel <= LABEL_PIXEL_MAX_MM
        a, n = engraving.axis, engraving.normal
        boxes = engraving.boxes(pitch, CLEARANCE, origin)
        assert len(boxes) == len(text_boxes(engraving.text))
        for lo, hi in boxes:
            assert np.all(lo >= hull_lo) and np.all(hi <= hull_hi)  # inside the assembled puzzle's box
            assert np.all(hi > lo)
            # the open side lies on the cell boundary, in the 2 * clearance gap
            open_side = hi[a] if n > 0 else lo[a]
            assert open_side == pytest.approx(origin[a] + pitch * engraving.boundary)
            assert abs(hi[a] - lo[a]) == pytest.approx(CLEARANCE + LABEL_DEPTH_MM)
            # every cell under the box is the piece's, every cell across is another piece's (it hides the number)
            corners = np.stack([lo, hi])
            cells_lo = np.floor((corners[0] - origin) / pitch + 1e-9).astype(int)
            cells_hi = np.ceil((corners[1] - origin) / pitch - 1e-9).astype(int)
            layer = engraving.boundary - 1 if n > 0 else engraving.boundary
            mine = [slice(cells_lo[k], cells_hi[k]) for k in range(3)]
            across = list(mine)
            mine[a], across[a] = slice(layer, layer + 1), slice(layer + n, layer + n + 1)
            assert np.all(labels[tuple(mine)] == piece)
            others = labels[tuple(across)]
            assert np.all((others > 0) & (others != piece))
            # seen from the gap: points just beyond the open side are inside another piece's solid (or in the
            # 2 * clearance seam where two such pieces meet), never in this piece
            u, v = (a + 1) % 3, (a + 2) % 3
            points = []
            for fu in (0.1, 0.5, 0.9):
                for fv in (0.1, 0.5, 0.9):
                    point = np.empty(3)
                    point[u], point[v] = lo[u] + fu * (hi[u] - lo[u]), lo[v] + fv * (hi[v] - lo[v])
                    point[a] = open_side + n * (CLEARANCE + 1e-3)
                    points.append(point)
            holders = {q: mesh.contains(np.array(points)) for q, mesh in meshes.items()}
            assert not holders[piece].any()
            assert np.any(np.any([inside for q, inside in holders.items() if q != piece], axis=0))
        # the wall left behind the cut is at least min_wall: the piece's cells go on behind every box
        for lo, hi in boxes:
            depth_needed = CLEARANCE + LABEL_DEPTH_MM + MIN_WALL + CLEARANCE
            behind = (lo + hi) / 2
            behind[a] = origin[a] + pitch * engraving.boundary - n * (depth_needed - 1e-6)
            cell = np.floor((behind - origin) / pitch).astype(int)
            assert labels[tuple(cell)] == piece


def test_choice_is_the_largest_contact_rectangle():
    """The 3x3 base of the cube offers a 2x3 contact rectangle under the top layer; the key's largest is 1x3."""
    engravings, _ = plan_labels(three_piece_cube().labels, 10.0, CLEARANCE, MIN_WALL)
    base = engravings[3]
    u0, u1, v0, v1 = base.rect
    assert (base.axis, base.normal, (u1 - u0) * (v1 - v0)) == (2, 1, 6)
    assert set(base.other) == {1, 2}


def test_no_room_skips_the_piece():
    puzzle = three_piece_cube(pitch=2.0)  # a face of 2 mm cells leaves no room for 2.5 mm digits in one cell
    engravings, skipped = plan_labels(puzzle.labels, 2.0, CLEARANCE, MIN_WALL)
    assert 1 in skipped and not (set(engravings) & set(skipped))
    engravings, skipped = plan_labels(puzzle.labels, 2.0, CLEARANCE, min_wall=50.0)  # no wall that thick
    assert engravings == {} and skipped == [1, 2, 3]


# --- exact volumes: meshes and B-rep --------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(PUZZLES))
def test_mesh_and_solid_lose_exactly_the_engraved_volume(name):
    puzzle = PUZZLES[name]()
    engravings, _ = plan_labels(puzzle.labels, puzzle.pitch, CLEARANCE, MIN_WALL)
    for piece, engraving in engravings.items():
        cells = puzzle.piece_voxels(piece)
        full = eroded_volume(cells, puzzle.pitch, CLEARANCE)
        cut = engraving.volume(puzzle.pitch, CLEARANCE)
        assert cut == pytest.approx(sum(int(r[1] - r[0]) * int(r[3] - r[2]) for r in text_boxes(engraving.text))
                                    * engraving.pixel ** 2 * LABEL_DEPTH_MM)
        mesh = engrave_mesh(piece_mesh(cells, puzzle.pitch, CLEARANCE, puzzle.origin), engraving, puzzle.pitch,
                            CLEARANCE, puzzle.origin)
        assert mesh.is_watertight and mesh.is_volume
        assert mesh.volume == pytest.approx(full - cut, rel=1e-9, abs=1e-9)
        solid = engrave_solid(piece_solid(cells, puzzle.pitch, CLEARANCE, puzzle.origin), engraving, puzzle.pitch,
                              CLEARANCE, puzzle.origin)
        assert solid.is_valid
        assert solid.volume == pytest.approx(full - cut, rel=1e-9)


# --- the whole pipeline ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def demo_runs(tmp_path_factory):
    """The demo puzzle written with and without labels (STL, STEP, SCAD, FreeCAD macro, 3MF; no pictures)."""
    base = tmp_path_factory.mktemp("labels")
    result = interlock.make(None, pieces=6, voxels=10)
    formats = ("stl", "step", "scad", "3mf", "freecad")
    plain = result.write(base / "plain", formats=formats, render=False)
    labelled = result.write(base / "labelled", formats=formats, render=False, labels=True)
    labelled_serial = base / "serial"  # computed again, and written on one process (the others on every core)
    again = interlock.make(None, pieces=6, voxels=10)
    write(again._computed, labelled_serial, WriteOptions(formats=formats, render=False, labels=True, jobs=1))
    return result, plain, labelled, labelled_serial


def _json(folder: Path) -> dict:
    return json.loads((folder / "puzzle.json").read_text())


def test_puzzle_json_only_records_the_labels(demo_runs):
    result, plain, labelled, _ = demo_runs
    with_labels, without = _json(labelled), _json(plain)
    record = with_labels["generator"].pop("labels")
    assert record["depth"] == LABEL_DEPTH_MM and record["min_wall"] == MIN_WALL
    assert record["pieces"] == list(range(1, result.puzzle.piece_count + 1))
    assert with_labels == without


def test_written_files_lose_exactly_the_engraved_volume(demo_runs):
    from build123d import import_step

    result, plain, labelled, _ = demo_runs
    puzzle = result.puzzle
    engravings, _ = plan_labels(puzzle.labels, puzzle.pitch, CLEARANCE, MIN_WALL)
    for piece in range(1, puzzle.piece_count + 1):
        cut = engravings[piece].volume(puzzle.pitch, CLEARANCE)
        assert cut > 0
        before = trimesh.load(plain / "pieces" / f"piece-{piece:02d}.stl")
        after = trimesh.load(labelled / "pieces" / f"piece-{piece:02d}.stl")
        assert after.is_watertight
        assert before.volume - after.volume == pytest.approx(cut, rel=1e-5)  # float32 STL coordinates
        step_before = import_step(str(plain / "pieces" / f"piece-{piece:02d}.step"))
        step_after = import_step(str(labelled / "pieces" / f"piece-{piece:02d}.step"))
        assert step_after.is_valid
        assert step_before.volume - step_after.volume == pytest.approx(cut, rel=1e-6)
    # the 3MF plates hold the engraved meshes too (rigid moves keep volumes)
    total_cut = sum(e.volume(puzzle.pitch, CLEARANCE) for e in engravings.values())

    def plate_volume(folder: Path) -> float:
        plates = sorted(folder.glob("plate*.3mf"))
        assert plates
        return sum(g.volume for plate in plates for g in trimesh.load(plate, force="scene").dump())

    assert plate_volume(plain) - plate_volume(labelled) == pytest.approx(total_cut, rel=1e-5)
    report = interlock.verify(labelled)
    assert report.ok, [(c.name, c.detail) for c in report.failed]
    assert any(c.name == "labels" and c.ok for c in report.checks)


def test_labelled_outputs_are_deterministic(demo_runs):
    _, _, labelled, serial = demo_runs
    names = sorted(p.relative_to(labelled).as_posix() for p in labelled.rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(serial).as_posix() for p in serial.rglob("*") if p.is_file())
    for name in names:
        if name != "report.md":  # its timings differ
            assert (labelled / name).read_bytes() == (serial / name).read_bytes(), name


def test_plain_cad_files_have_no_label_code(demo_runs):
    _, plain, labelled, _ = demo_runs
    assert "labels = true" not in (plain / "puzzle.scad").read_text()
    assert "LABEL_BOXES" not in (plain / "puzzle_freecad.py").read_text()
    assert "labels = true;" in (labelled / "puzzle.scad").read_text()
    assert "LABEL_BOXES" in (labelled / "puzzle_freecad.py").read_text()


def test_a_verify_of_edited_labels_record_fails(demo_runs, tmp_path):
    _, _, labelled, _ = demo_runs
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(labelled, copy)
    document = _json(copy)
    document["generator"]["labels"]["pieces"] = [1]
    (copy / "puzzle.json").write_text(json.dumps(document))
    report = interlock.verify(copy)
    assert not report.ok and report.failed[0].name == "labels"


def test_skipped_pieces_are_warned_in_the_report(tmp_path):
    result = interlock.make(None, pieces=6, voxels=10, min_wall=500.0)  # no wall that thick: nothing fits
    result.write(tmp_path / "out", formats=("stl",), render=False, labels=True)
    assert result.summary["labels"]["skipped"] == list(range(1, 7))
    report = (tmp_path / "out" / "report.md").read_text()
    assert report.count("no hidden contact face has room for its engraved number") == 6
    assert interlock.verify(tmp_path / "out").ok


def test_labels_with_a_smooth_surface_are_refused(capsys, tmp_path):
    with pytest.raises(BadInputError, match="labels=True is not supported with surface='smooth'"):
        check_labels("smooth", True)
    check_labels("smooth", False)
    check_labels("voxel", True)
    code = cli_main(["make", "--surface", "smooth", "--labels", "-o", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--labels is not supported with --surface 'smooth'" in err[0]
    assert not (tmp_path / "x").exists()


# --- external programs ----------------------------------------------------------------------------------------

@pytest.mark.external
@pytest.mark.parametrize("clearance", [CLEARANCE, 0.2])
def test_openscad_renders_the_engraved_volume(tmp_path, clearance):
    """OpenSCAD renders each labelled piece to the eroded volume less the engraving, also at another clearance
    (the engraving follows the face); ``-D labels=false`` gives the plain piece."""
    program = require_program("openscad")
    puzzle = three_piece_cube()
    engravings, _ = plan_labels(puzzle.labels, puzzle.pitch, CLEARANCE, MIN_WALL)
    scad = tmp_path / "puzzle.scad"
    scad.write_text(scad_source(puzzle, CLEARANCE, engravings=engravings))
    for piece, labels_on in ((1, True), (3, True), (3, False)):
        out = tmp_path / f"piece-{piece}-{labels_on}.stl"
        run = subprocess.run([program, "-D", 'part="piece"', "-D", f"piece={piece}", "-D", f"clearance={clearance}",
                              "-D", f"labels={'true' if labels_on else 'false'}", "-o", str(out), str(scad)],
                             capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr[-2000:]
        mesh = trimesh.load(out)
        full = eroded_volume(puzzle.piece_voxels(piece), puzzle.pitch, clearance)
        cut = engravings[piece].volume(puzzle.pitch, clearance) if labels_on else 0.0
        assert mesh.is_watertight
        assert mesh.volume == pytest.approx(full - cut, rel=1e-6)


FREECAD_BODY = r'''
wanted = json.loads(os.environ["CHECK_LABELS"])
def measure():
    found = {o.Label: o for o in doc.Objects}
    return {label: {"valid": bool(found[label].Shape.isValid()), "solids": len(found[label].Shape.Solids),
                    "volume": found[label].Shape.Volume, "type": found[label].TypeId} for label in wanted}
result = {"before": measure()}
doc.getObject("Params").set("clearance", os.environ["CHECK_CLEARANCE"])
doc.recompute()
result["after"] = measure()
'''


@pytest.mark.external
def test_freecad_document_is_valid_and_engraved(tmp_path):
    require_program("freecadcmd")
    puzzle = three_piece_cube()
    engravings, _ = plan_labels(puzzle.labels, puzzle.pitch, CLEARANCE, MIN_WALL)
    fcstd = build_fcstd(write_freecad_macro(puzzle, CLEARANCE, tmp_path, engravings=engravings))
    names = {piece: piece_label(piece, 3) for piece in (1, 2, 3)}
    result = freecad_check(fcstd, FREECAD_BODY, tmp_path, CHECK_CLEARANCE="0.2",
                           CHECK_LABELS=json.dumps(sorted(names.values())))
    for when, clearance in (("before", CLEARANCE), ("after", 0.2)):
        for piece, label in names.items():
            info = result[when][label]
            assert info["valid"] and info["solids"] == 1 and info["type"] == "Part::Cut", (when, label)
            expected = (eroded_volume(puzzle.piece_voxels(piece), puzzle.pitch, clearance)
                        - engravings[piece].volume(puzzle.pitch, clearance))
            assert info["volume"] == pytest.approx(expected, rel=1e-6), (when, label)


def test_report_lists_the_engraved_numbers(demo_runs):
    result, plain, labelled, _ = demo_runs
    text = (labelled / "report.md").read_text()
    assert "## Engraved numbers" in text and "## Engraved numbers" not in (plain / "report.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| ") and " face towards piece" in line]
    assert len(rows) == result.puzzle.piece_count


def test_cli_flag_engraves(tmp_path, capsys):
    out = tmp_path / "cli"
    assert cli_main(["make", "--labels", "--formats", "stl", "--no-render", "-q", "-o", str(out)]) == 0
    record = _json(out)["generator"]["labels"]
    assert record["pieces"] == list(range(1, 7))
    assert interlock.verify(out).ok


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_partitions_keep_every_invariant(seed):
    """Any labelling (here a random Voronoi split of a 7x6x5 block, pitch 4 mm): each engraving lies on the
    piece's cells with another piece across, leaves min_wall behind, and the mesh loses exactly its volume."""
    rng = np.random.default_rng(seed)
    shape = (7, 6, 5)
    sites = rng.integers(0, shape, size=(9, 3))
    grid = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), axis=-1)
    labels = 1 + np.abs(grid[..., None, :] - sites).sum(axis=-1).argmin(axis=-1)
    pitch, origin = 4.0, np.array([-3.0, 5.0, 1.0])
    engravings, skipped = plan_labels(labels, pitch, CLEARANCE, MIN_WALL)
    assert sorted(list(engravings) + skipped) == sorted(int(p) for p in np.unique(labels))
    assert engravings  # 4 mm cells: most pieces have a 2x2 contact rectangle
    for piece, engraving in engravings.items():
        a, n = engraving.axis, engraving.normal
        u0, u1, v0, v1 = engraving.rect
        u, v = (a + 1) % 3, (a + 2) % 3
        layer = engraving.boundary - 1 if n > 0 else engraving.boundary
        need = int(np.ceil((2 * CLEARANCE + LABEL_DEPTH_MM + MIN_WALL) / pitch))
        for du in range(u0, u1):
            for dv in range(v0, v1):
                cell = np.zeros(3, dtype=int)
                cell[u], cell[v], cell[a] = du, dv, layer
                assert labels[tuple(cell)] == piece
                across = cell.copy()
                across[a] += n
                assert 0 <= across[a] < shape[a] and labels[tuple(across)] not in (0, piece)
                for k in range(need):  # the wall behind
                    behind = cell.copy()
                    behind[a] -= n * k
                    assert labels[tuple(behind)] == piece
        boxes = engraving.boxes(pitch, CLEARANCE, origin)
        rect_lo = origin[[u, v]] + pitch * np.array([u0, v0]) + CLEARANCE
        rect_hi = origin[[u, v]] + pitch * np.array([u1, v1]) - CLEARANCE
        assert np.all(boxes[:, 0][:, [u, v]] >= rect_lo - 1e-9) and np.all(boxes[:, 1][:, [u, v]] <= rect_hi + 1e-9)
        cells = np.argwhere(labels == piece)
        mesh = piece_mesh(cells, pitch, CLEARANCE, origin)
        cut = engrave_mesh(mesh, engraving, pitch, CLEARANCE, origin)
        assert cut.is_watertight and cut.is_volume
        assert mesh.volume - cut.volume == pytest.approx(engraving.volume(pitch, CLEARANCE), rel=1e-9)
