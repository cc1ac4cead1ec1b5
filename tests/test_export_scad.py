"""puzzle.scad: parametric box coordinates, the convex-edge list, and real OpenSCAD renders of every part."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import manifold3d
import numpy as np
import pytest
import trimesh
from export_fixtures import SAMPLES, require_program, three_piece_cube, two_cubes

from interlock.errors import BadInputError
from interlock.export.scad import (
    convex_edges,
    coordinate_expr,
    piece_meshes,
    scad_source,
    template_path,
    write_scad,
)
from interlock.solids.erosion import eroded_boxes, eroded_volume, piece_mesh
from interlock.solids.plate import layout_plates

CLEARANCE = 0.1
TERM = r"pitch\*(\d+) ([+-]) clearance\*([01])"
BOX_LINE = re.compile(rf"_box\(\[{TERM}, {TERM}, {TERM}\], \[{TERM}, {TERM}, {TERM}\]\);")


def parse_boxes(module_text: str) -> np.ndarray:
    """(m, 2, 3, 2) array of (cell, sign) per box corner, read back from the scad text."""
    rows = []
    for match in BOX_LINE.finditer(module_text):
        g = match.groups()
        vals = [(int(g[i]), (1 if g[i + 1] == "+" else -1) * int(g[i + 2])) for i in range(0, 18, 3)]
        rows.append([vals[:3], vals[3:]])
    return np.array(rows, dtype=np.int64)


def module_text(source: str, piece: int) -> str:
    start = source.index(f"module piece_{piece:02d}()")
    return source[start:source.index("\n}\n", start)]


def test_template_is_found():
    assert template_path("puzzle.scad.in").is_file()
    assert template_path("puzzle_freecad.py.in").is_file()


def test_coordinate_expr():
    assert coordinate_expr(3, 1) == "pitch*3 + clearance*1"
    assert coordinate_expr(2, -1) == "pitch*2 - clearance*1"
    assert coordinate_expr(0, 0) == "pitch*0 + clearance*0"


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_boxes_are_written_parametrically(name):
    puzzle = SAMPLES[name]()
    source = scad_source(puzzle, CLEARANCE)
    assert "@@" not in source
    assert re.search(r"^clearance = 0\.1;", source, re.M) and re.search(r"^bevel = 0;", source, re.M)
    assert re.search(r'^part = "assembled";', source, re.M) and re.search(r"^piece = 1;", source, re.M)
    total = 0
    for piece in range(1, puzzle.piece_count + 1):
        text = module_text(source, piece)
        parsed = parse_boxes(text)
        boxes = eroded_boxes(puzzle.piece_voxels(piece))
        assert text.count("_box(") == len(boxes) == len(parsed)
        assert np.array_equal(parsed[:, 0, :, 0], boxes.lo_cell) and np.array_equal(parsed[:, 0, :, 1], boxes.lo_sign)
        assert np.array_equal(parsed[:, 1, :, 0], boxes.hi_cell) and np.array_equal(parsed[:, 1, :, 1], boxes.hi_sign)
        total += len(boxes)
    assert source.count("_box([") == total


def convex_length_from_mesh(mesh) -> float:
    """Total length of the convex 90-degree edges of a mesh (independent of the refined grid)."""
    convex = mesh.face_adjacency_convex & (mesh.face_adjacency_angles > 1.0)
    edges = mesh.face_adjacency_edges[convex]
    return float(np.linalg.norm(mesh.vertices[edges[:, 0]] - mesh.vertices[edges[:, 1]], axis=1).sum())


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_convex_edges_match_the_mesh(name):
    puzzle = SAMPLES[name]()
    pitch, clearance = puzzle.pitch, 0.3
    for piece in range(1, puzzle.piece_count + 1):
        cells = puzzle.piece_voxels(piece)
        edges = convex_edges(cells)

        def mm(r):
            cell = (r + 1) // 3
            return pitch * cell + clearance * (r - 3 * cell)

        length = float(sum(mm(b) - mm(a) for a, b in zip(edges.start, edges.stop)))
        mesh = piece_mesh(cells, pitch, clearance)
        assert length == pytest.approx(convex_length_from_mesh(mesh), rel=1e-9)


def test_single_cube_has_twelve_convex_edges():
    edges = convex_edges(np.array([[0, 0, 0]]))
    assert len(edges) == 12
    assert sorted(np.bincount(edges.axis).tolist()) == [4, 4, 4]


# ---------------------------------------------------------------- external: OpenSCAD renders


def openscad(scad, out, *defines):
    program = require_program("openscad")
    args = [program, "--export-format", "binstl", "-o", str(out)]
    for d in defines:
        args += ["-D", d]
    proc = subprocess.run(args + [str(scad)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "WARNING" not in proc.stderr, proc.stderr
    return trimesh.load(out, file_type="stl")


@pytest.mark.external
@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_openscad_renders_every_piece_at_two_clearances(name, tmp_path):
    require_program("openscad")
    puzzle = SAMPLES[name]()
    scad = write_scad(puzzle, CLEARANCE, tmp_path)[0]
    for clearance in (CLEARANCE, 0.2):
        for piece in range(1, puzzle.piece_count + 1):
            defines = ['part="piece"', f"piece={piece}"]
            if clearance != CLEARANCE:
                defines.append(f"clearance={clearance}")
            mesh = openscad(scad, tmp_path / f"p{piece}.stl", *defines)
            assert mesh.is_watertight
            expected = eroded_volume(puzzle.piece_voxels(piece), puzzle.pitch, clearance)
            assert mesh.volume == pytest.approx(expected, rel=1e-4)
            reference = piece_mesh(puzzle.piece_voxels(piece), puzzle.pitch, clearance, puzzle.origin)
            assert np.allclose(mesh.bounds, reference.bounds, atol=1e-4)


@pytest.mark.external
def test_openscad_plate_part_matches_the_layout(tmp_path):
    require_program("openscad")
    puzzle = three_piece_cube()
    meshes = piece_meshes(puzzle, CLEARANCE)
    layout = layout_plates(meshes)
    scad = write_scad(puzzle, CLEARANCE, tmp_path, layout=layout)[0]
    plate = openscad(scad, tmp_path / "plate.stl", 'part="plate"', "plate_number=1")
    expected = [m.copy().apply_transform(layout.placement(p).transform) for p, m in meshes.items()]
    assert plate.volume == pytest.approx(sum(m.volume for m in expected), rel=1e-4)
    assert np.allclose(plate.bounds, trimesh.util.concatenate(expected).bounds, atol=1e-4)
    # at another clearance the pieces still sit on the plate
    wider = openscad(scad, tmp_path / "plate2.stl", 'part="plate"', "clearance=0.3")
    assert wider.bounds[0][2] == pytest.approx(0.0, abs=1e-5)
    assert wider.volume == pytest.approx(
        sum(eroded_volume(puzzle.piece_voxels(p), puzzle.pitch, 0.3) for p in meshes), rel=1e-4)


@pytest.mark.external
def test_openscad_bevel_of_a_cube_is_the_chamfered_box(tmp_path):
    require_program("openscad")
    puzzle = two_cubes()
    scad = write_scad(puzzle, CLEARANCE, tmp_path)[0]
    bevel = 1.5
    mesh = openscad(scad, tmp_path / "b.stl", 'part="piece"', "piece=2", f"bevel={bevel}")
    assert mesh.is_watertight
    # reference: the eroded cube cut by the 12 edge planes (manifold3d, independent of the scad code)
    lo, hi = CLEARANCE, 10 - CLEARANCE
    ref = manifold3d.Manifold.cube([hi - lo] * 3).translate([10 + lo, lo, lo])
    centre = np.array([10 + 5.0, 5.0, 5.0])
    half = 5.0 - CLEARANCE
    for a in range(3):
        for sb in (-1, 1):
            for sc in (-1, 1):
                n = np.zeros(3)
                n[(a + 1) % 3], n[(a + 2) % 3] = sb, sc
                n /= np.linalg.norm(n)
                # keep the side of the plane at distance (2*half - bevel)/sqrt(2) from the centre
                offset = float(n @ centre) + (2 * half - bevel) / np.sqrt(2.0)
                ref = ref.trim_by_plane((-n).tolist(), -offset)
    assert mesh.volume == pytest.approx(ref.volume(), rel=1e-4)
    assert mesh.volume < eroded_volume(puzzle.piece_voxels(2), puzzle.pitch, CLEARANCE)


@pytest.mark.external
def test_openscad_bevel_keeps_pieces_closed(tmp_path):
    require_program("openscad")
    puzzle = three_piece_cube()
    scad = write_scad(puzzle, CLEARANCE, tmp_path)[0]
    for piece in range(1, puzzle.piece_count + 1):
        mesh = openscad(scad, tmp_path / f"b{piece}.stl", 'part="piece"', f"piece={piece}", "bevel=0.8")
        assert mesh.is_watertight and mesh.is_winding_consistent
        full = eroded_volume(puzzle.piece_voxels(piece), puzzle.pitch, CLEARANCE)
        assert 0.9 * full < mesh.volume < full


@pytest.mark.external
def test_openscad_other_parts_render(tmp_path):
    require_program("openscad")
    puzzle = three_piece_cube()
    scad = write_scad(puzzle, CLEARANCE, tmp_path)[0]
    total = sum(eroded_volume(puzzle.piece_voxels(p), puzzle.pitch, CLEARANCE) for p in (1, 2, 3))
    for part in ("assembled", "exploded"):
        mesh = openscad(scad, tmp_path / f"{part}.stl", f'part="{part}"')
        assert mesh.volume == pytest.approx(total, rel=1e-4)
    exploded = openscad(scad, tmp_path / "e.stl", 'part="exploded"')
    assembled = openscad(scad, tmp_path / "a.stl", 'part="assembled"')
    assert exploded.bounds[1][2] > assembled.bounds[1][2] + 20  # the key slid out along +z
    program = require_program("openscad")
    bad = subprocess.run([program, "-o", str(tmp_path / "x.stl"), "-D", 'part="nonsense"', str(scad)],
                         capture_output=True, text=True, timeout=120)
    assert "unknown part" in bad.stderr


def test_pieces_too_large_for_the_plate_leave_the_plate_part_empty(tmp_path):
    puzzle = three_piece_cube(pitch=100.0)  # 300 mm pieces do not fit the default 220 mm plate
    scad = write_scad(puzzle, CLEARANCE, tmp_path)[0]
    text = scad.read_text()
    assert re.search(r"^plate_count = 0;", text, re.M)
    if shutil.which("openscad"):
        proc = subprocess.run(["openscad", "-o", str(tmp_path / "x.stl"), "-D", 'part="plate"', str(scad)],
                              capture_output=True, text=True, timeout=120)
        assert "no plate layout" in proc.stderr


def test_clearance_out_of_range_is_rejected(tmp_path):
    with pytest.raises(BadInputError):
        write_scad(three_piece_cube(), 6.0, tmp_path)


def test_customizer_annotations_tabs_and_hidden_arrays(tmp_path):
    """OpenSCAD's Customizer: two tabs, a dropdown for part, sliders for piece, clearance and bevel, the
    generated arrays under [Hidden] (nothing after it shows as a setting)."""
    puzzle = three_piece_cube()
    text = write_scad(puzzle, CLEARANCE, tmp_path)[0].read_text()
    settings = text[:text.index("/* [Hidden] */")]
    assert settings.index("/* [Fit] */") < settings.index("/* [Show] */")
    assert re.search(r'^part = "assembled"; // \[assembled, exploded, plate, piece\]$', settings, re.M)
    assert re.search(rf"^piece = 1; // \[1:1:{puzzle.piece_count}\]$", settings, re.M)
    slider = re.search(r"^clearance = ([0-9.]+); // \[([0-9.]+):([0-9.]+):([0-9.]+)\]$", settings, re.M)
    assert slider and float(slider.group(1)) == CLEARANCE
    assert 0 < float(slider.group(2)) <= CLEARANCE < float(slider.group(4)) < puzzle.pitch / 4
    assert re.search(r"^bevel = 0; // \[0:", settings, re.M)
    for generated in ("piece_colors", "piece_directions", "piece_bboxes", "plate_layout", "origin"):
        assert not re.search(rf"^{generated} =", settings, re.M)
        assert re.search(rf"^{generated} =", text, re.M)


@pytest.mark.external
def test_openscad_applies_the_parameter_sets(tmp_path):
    """`openscad -p puzzle.params.json -P NAME` sets the clearance of that set: the piece has the exact
    eroded volume at that clearance."""
    require_program("openscad")
    puzzle = three_piece_cube()
    scad, params = write_scad(puzzle, CLEARANCE, tmp_path)
    sets = json.loads(params.read_text())["parameterSets"]
    assert set(sets) == {"as-made", "fdm", "resin"} and sets["as-made"]["clearance"] == f"{CLEARANCE:g}"
    for name in ("fdm", "resin"):
        out = tmp_path / f"{name}.stl"
        done = subprocess.run(["openscad", "-p", str(params), "-P", name, "-D", 'part="piece"', "-D", "piece=2",
                               "-o", str(out), str(scad)], capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-500:]
        mesh = trimesh.load(out, force="mesh")
        expected = eroded_volume(puzzle.piece_voxels(2), puzzle.pitch, float(sets[name]["clearance"]))
        assert mesh.volume == pytest.approx(expected, rel=1e-4)
