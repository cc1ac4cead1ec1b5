"""One palette everywhere: every format written for the same puzzle carries the same colour per piece.

Each format stores colours at its own precision (3MF and the viewer as 8-bit hex, SCAD and the FreeCAD macro
to 4 decimals, STEP as reals), so colours are compared as 8-bit sRGB triples.
"""

from __future__ import annotations

import ast
import re
import zipfile

import numpy as np
import pytest
from build123d import import_step
from export_fixtures import three_piece_cube

from interlock.export.freecad import macro_source
from interlock.export.scad import piece_meshes, scad_source
from interlock.export.step import default_piece_colors, write_assembly_step, write_piece_steps
from interlock.export.threemf import write_plate_3mf
from interlock.puzzle import piece_filename
from interlock.show import render
from interlock.show.palette import hex_to_rgb, piece_colors_uint8
from interlock.show.viewer import viewer_data
from interlock.solids.brep import puzzle_solids
from interlock.solids.plate import layout_plates

CLEARANCE = 0.2


def as_bytes(rgb) -> tuple[int, int, int]:
    return tuple(int(round(float(c) * 255)) for c in rgb[:3])


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    puzzle = three_piece_cube()
    out = tmp_path_factory.mktemp("palette")
    solids = puzzle_solids(puzzle, CLEARANCE)
    meshes = piece_meshes(puzzle, CLEARANCE)
    write_assembly_step(solids, out / "assembly.step", key=puzzle.key)
    write_piece_steps(solids, out, key=puzzle.key)
    write_plate_3mf(meshes, layout_plates(meshes), out / "plate.3mf")
    return puzzle, out, meshes


def test_every_format_uses_the_one_palette(written):
    puzzle, out, meshes = written
    count = puzzle.piece_count
    expected = [tuple(int(v) for v in row) for row in piece_colors_uint8(count)]
    found: dict[str, list[tuple[int, int, int]]] = {}

    assembly = import_step(out / "assembly.step")
    found["assembly.step"] = [as_bytes(tuple(child.color)) for child in assembly.children]
    found["piece steps"] = [as_bytes(tuple(import_step(out / "pieces" / piece_filename(p, count, "step")).color))
                            for p in range(1, count + 1)]

    with zipfile.ZipFile(out / "plate-1.3mf") as archive:
        model = archive.read("3D/3dmodel.model").decode()
    found["plate-1.3mf"] = [as_bytes(hex_to_rgb(h)) for h in re.findall(r'displaycolor="(#[0-9A-F]{6})FF"', model)]

    scad = scad_source(puzzle, CLEARANCE)
    block = re.search(r"^piece_colors = (\[.*?\]);", scad, re.MULTILINE | re.DOTALL).group(1)
    found["puzzle.scad"] = [as_bytes(rgb) for rgb in ast.literal_eval(block)]

    macro = macro_source(puzzle, CLEARANCE)
    pieces = ast.literal_eval(re.search(r"^PIECES = (\[.*?^\])", macro, re.MULTILINE | re.DOTALL).group(1))
    found["puzzle_freecad.py"] = [as_bytes(entry[3]) for entry in pieces]

    found["viewer.html"] = [as_bytes(hex_to_rgb(p["color"])) for p in viewer_data(meshes, puzzle)["pieces"]]
    found["pictures"] = [as_bytes(p.color) for p in render._pieces(meshes, puzzle)]

    for name, colors in found.items():
        assert colors == expected, name
    assert len(set(expected)) == count


def test_step_alias_is_the_palette():
    colors = default_piece_colors(30)
    assert [as_bytes(colors[p]) for p in range(1, 31)] == [tuple(int(v) for v in row)
                                                           for row in piece_colors_uint8(30)]
    assert np.allclose(colors[1], hex_to_rgb("#e6194b"))
