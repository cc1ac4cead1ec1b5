"""BurrTools .xmpuzzle and puzzlecad exports decode back to the same cells."""

from __future__ import annotations

import gzip
import re

import numpy as np
import pytest
from export_fixtures import SAMPLES, three_piece_cube
from lxml import etree

from interlock.export.burr import (
    puzzlecad_layers,
    voxel_string,
    write_puzzlecad_scad,
    write_xmpuzzle,
)


def normalized(cells: np.ndarray) -> set[tuple[int, int, int]]:
    cells = np.asarray(cells)
    return {tuple(int(v) for v in c) for c in cells - cells.min(axis=0)}


def decode_voxel(element) -> set[tuple[int, int, int]]:
    """Cells of a BurrTools voxel element, decoding index x + X * (y + Y * z) independently."""
    x, y, z = (int(element.get(k)) for k in "xyz")
    text = element.text
    assert len(text) == x * y * z and set(text) <= {"#", "_"}
    out = set()
    for index, char in enumerate(text):
        if char == "#":
            out.add((index % x, (index // x) % y, index // (x * y)))
    return out


def test_voxel_string_index_order():
    mask = np.zeros((3, 2, 2), dtype=bool)
    mask[2, 0, 0] = mask[0, 1, 0] = mask[1, 1, 1] = True
    text = voxel_string(mask)
    assert [i for i, c in enumerate(text) if c == "#"] == [2, 0 + 3 * 1, 1 + 3 * (1 + 2 * 1)]


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_xmpuzzle_round_trip(name, tmp_path):
    puzzle = SAMPLES[name]()
    path = write_xmpuzzle(puzzle, tmp_path / "puzzle.xmpuzzle")
    raw = path.read_bytes()
    assert raw[:2] == b"\x1f\x8b" and raw[4:8] == b"\x00\x00\x00\x00"  # gzip, mtime 0
    root = etree.fromstring(gzip.decompress(raw))
    assert root.tag == "puzzle" and root.get("version") == "2"
    assert root.find("gridType").get("type") == "0"
    voxels = root.findall("shapes/voxel")
    count = puzzle.piece_count
    assert len(voxels) == count + 1
    for piece in range(1, count + 1):
        element = voxels[piece - 1]
        assert element.get("name") == f"piece-{piece:02d}" and element.get("type") == "0"
        assert element.text.count("#") == int((puzzle.labels == piece).sum())
        assert decode_voxel(element) == normalized(puzzle.piece_voxels(piece))
    assert decode_voxel(voxels[count]) == normalized(np.argwhere(puzzle.labels > 0))
    problem = root.find("problems/problem")
    shapes = problem.findall("shapes/shape")
    assert [(s.get("id"), s.get("count")) for s in shapes] == [(str(i), "1") for i in range(count)]
    assert problem.find("result").get("id") == str(count)
    # reproducible bytes
    assert write_xmpuzzle(puzzle, tmp_path / "again.xmpuzzle").read_bytes() == raw


def decode_puzzlecad(layers: list[str]) -> set[tuple[int, int, int]]:
    out = set()
    for z, layer in enumerate(layers):
        for y, row in enumerate(layer.split("|")):
            for x, char in enumerate(row):
                assert char in "x."
                if char == "x":
                    out.add((x, y, z))
    return out


def test_puzzlecad_layers_order():
    mask = np.zeros((3, 2, 2), dtype=bool)
    mask[2, 0, 0] = mask[0, 1, 1] = True
    assert puzzlecad_layers(mask) == ["..x|...", "...|x.."]


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_puzzlecad_round_trip(name, tmp_path):
    puzzle = SAMPLES[name]()
    path = write_puzzlecad_scad(puzzle, tmp_path / "puzzlecad.scad", clearance=0.12)
    text = path.read_text()
    assert text.count("include <puzzlecad.scad>") == 1
    assert f"$burr_scale = {puzzle.pitch:g};" in text and "$burr_inset = 0.12;" in text
    body = text[text.index("burr_plate([") + len("burr_plate(["):text.rindex("]);")]
    specs = re.findall(r"\[((?:\"[x.|]*\"(?:, )?)+)\]", body)
    assert len(specs) == puzzle.piece_count
    for piece, spec in enumerate(specs, start=1):
        layers = re.findall(r"\"([x.|]*)\"", spec)
        assert decode_puzzlecad(layers) == normalized(puzzle.piece_voxels(piece))


def test_puzzlecad_without_clearance_leaves_inset_default(tmp_path):
    text = write_puzzlecad_scad(three_piece_cube(), tmp_path / "p.scad").read_text()
    assert "// $burr_inset" in text and "\n$burr_inset" not in text


def test_puzzlecad_follows_the_plate_layout(tmp_path):
    from interlock.export.scad import piece_meshes
    from interlock.solids.plate import layout_plates

    puzzle = three_piece_cube()
    layout = layout_plates(piece_meshes(puzzle, 0.1), plate=(60.0, 60.0), gap=2.0, margin=8.0)
    assert layout.plate_count == 2
    text = write_puzzlecad_scad(puzzle, tmp_path / "p.scad", clearance=0.1, layout=layout).read_text()
    assert "$plate_width = 44;" in text and "plate = 1;" in text
    assert "if (plate == 1) plate_1();" in text and "if (plate == 2) plate_2();" in text
    for plate in range(layout.plate_count):
        start = text.index(f"module plate_{plate + 1}() burr_plate([")
        body = text[start:text.index("]);", start)]
        specs = re.findall(r"\[((?:\"[x.|]*\"(?:, )?)+)\]", body)
        pieces = layout.on_plate(plate)
        assert len(specs) == len(pieces)
        for placement, spec in zip(pieces, specs):
            cells = decode_puzzlecad(re.findall(r"\"([x.|]*)\"", spec))
            turned = puzzle.piece_voxels(placement.piece) @ placement.rotation.T
            assert cells == normalized(turned)
            # the print orientation: as tall as the layout says (cells times pitch, less 2 c)
            height = max(z for _, _, z in cells) + 1
            assert height * puzzle.pitch - 0.2 == pytest.approx(placement.height)
