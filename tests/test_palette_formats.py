"""One palette everywhere: every format written for the same puzzle carries the same colour per piece.

The colours are the puzzle's colouring (:func:`interlock.show.palette.puzzle_colors`, computed once by the
export job and passed to every writer), not the palette in piece order: the test puzzle is chosen so the two
differ. Each format stores colours at its own precision (3MF and the viewer as 8-bit hex, SCAD and the FreeCAD
macro to 4 decimals, STEP as reals), so colours are compared as 8-bit sRGB triples.
"""

from __future__ import annotations

import ast
import re
import zipfile

import numpy as np
import pytest
from build123d import import_step
from identity_fixtures import voronoi_puzzle

from interlock.export.formats import ExportJob, write_formats
from interlock.export.scad import piece_meshes
from interlock.export.step import default_piece_colors
from interlock.puzzle import piece_filename
from interlock.show import render
from interlock.show.palette import hex_to_rgb, piece_colors, piece_colors_uint8, puzzle_colors, rgb_uint8
from interlock.show.viewer import viewer_data

CLEARANCE = 0.2


def as_bytes(rgb) -> tuple[int, int, int]:
    return tuple(int(round(float(c) * 255)) for c in rgb[:3])


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    puzzle = voronoi_puzzle(4, 7, seed=1, pitch=6.0)
    out = tmp_path_factory.mktemp("palette")
    meshes = piece_meshes(puzzle, CLEARANCE)
    job = ExportJob(puzzle=puzzle, clearance=CLEARANCE, folder=out, meshes=meshes)
    list(write_formats(job, ("step", "scad", "3mf", "freecad")))
    return puzzle, out, meshes, job


def test_every_format_uses_the_one_colouring(written):
    puzzle, out, meshes, job = written
    count = puzzle.piece_count
    expected = [tuple(int(v) for v in row) for row in rgb_uint8(puzzle_colors(puzzle.labels, puzzle.key))]
    assert job.colors == puzzle_colors(puzzle.labels, puzzle.key)  # the job's colours are the puzzle's colouring
    assert expected != [tuple(int(v) for v in row) for row in piece_colors_uint8(count)]  # not the piece order
    found: dict[str, list[tuple[int, int, int]]] = {}

    assembly = import_step(out / "assembly.step")
    found["assembly.step"] = [as_bytes(tuple(child.color)) for child in assembly.children]
    found["piece steps"] = [as_bytes(tuple(import_step(out / "pieces" / piece_filename(p, count, "step")).color))
                            for p in range(1, count + 1)]

    with zipfile.ZipFile(out / "plate-1.3mf") as archive:
        model = archive.read("3D/3dmodel.model").decode()
    bases = re.findall(r'<base name="piece-(\d+)[^"]*" displaycolor="(#[0-9A-F]{6})FF"', model)
    assert len(bases) == count
    by_piece = {int(n): h for n, h in bases}
    found["plate-1.3mf"] = [as_bytes(hex_to_rgb(by_piece[p])) for p in range(1, count + 1)]

    scad = (out / "puzzle.scad").read_text()
    block = re.search(r"^piece_colors = (\[.*?\]);", scad, re.MULTILINE | re.DOTALL).group(1)
    found["puzzle.scad"] = [as_bytes(rgb) for rgb in ast.literal_eval(block)]

    macro = (out / "puzzle_freecad.py").read_text()
    pieces = ast.literal_eval(re.search(r"^PIECES = (\[.*?^\])", macro, re.MULTILINE | re.DOTALL).group(1))
    found["puzzle_freecad.py"] = [as_bytes(entry[3]) for entry in pieces]

    found["viewer.html"] = [as_bytes(hex_to_rgb(p["color"])) for p in viewer_data(meshes, puzzle)["pieces"]]
    found["pictures"] = [as_bytes(p.color) for p in render._pieces(meshes, puzzle)]

    for name, colors in found.items():
        assert colors == expected, name
    assert len(set(expected)) == count
    assert expected[puzzle.key - 1] == as_bytes(hex_to_rgb("#e6194b"))  # the key keeps the red


def test_step_alias_is_the_palette():
    colors = default_piece_colors(30)
    assert [as_bytes(colors[p]) for p in range(1, 31)] == [tuple(int(v) for v in row)
                                                           for row in piece_colors_uint8(30)]
    assert np.allclose(colors[1], hex_to_rgb("#e6194b"))
    assert [as_bytes(c) for c in piece_colors(30)] == [as_bytes(colors[p]) for p in range(1, 31)]
