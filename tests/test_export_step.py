"""STEP and STL files of the eroded pieces, read back by build123d, trimesh, FreeCAD and admesh."""

from __future__ import annotations

import itertools
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh
from build123d import import_step
from export_fixtures import freecad_step_report
from test_erosion import three_cube_labels

from interlock.export.step import default_piece_colors, write_assembly_step, write_piece_steps
from interlock.export.stl import write_piece_stls
from interlock.puzzle import DisassemblyStep, Puzzle, piece_filename, piece_label
from interlock.solids.brep import puzzle_solids
from interlock.solids.erosion import eroded_volume, piece_mesh

PITCH, CLEARANCE = 10.0, 0.25


@pytest.fixture(scope="module")
def puzzle() -> Puzzle:
    return Puzzle(labels=three_cube_labels(), pitch=PITCH, origin=np.array([5.0, -3.0, 1.0]),
                  disassembly=(DisassemblyStep(4, "+x"), DisassemblyStep(3, "-x"), DisassemblyStep(2, "+z")))


@pytest.fixture(scope="module")
def solids(puzzle):
    return puzzle_solids(puzzle, CLEARANCE)


@pytest.fixture(scope="module")
def meshes(puzzle):
    return {k: piece_mesh(puzzle.piece_voxels(k), PITCH, CLEARANCE, puzzle.origin) for k in range(1, 5)}


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory, puzzle, solids, meshes) -> Path:
    out = tmp_path_factory.mktemp("out")
    write_piece_steps(solids, out, key=puzzle.key)
    write_assembly_step(solids, out / "assembly.step", key=puzzle.key)
    write_piece_stls(meshes, out)
    return out


def expected_volume(puzzle: Puzzle, piece: int) -> float:
    return eroded_volume(puzzle.piece_voxels(piece), PITCH, CLEARANCE)


def test_piece_file_names():
    assert piece_filename(3, 12, "stl") == "piece-03.stl"
    assert piece_filename(3, 99, ".step") == "piece-03.step"
    assert piece_filename(7, 100, "3mf") == "piece-007.3mf"
    assert piece_label(1, 4, key=1) == "piece-01 (key)" and piece_label(2, 4, key=1) == "piece-02"


def test_piece_steps_read_back_with_the_same_volume(out_dir, puzzle, solids):
    names = sorted(p.name for p in (out_dir / "pieces").glob("*.step"))
    assert names == ["piece-01.step", "piece-02.step", "piece-03.step", "piece-04.step"]
    for k in range(1, 5):
        shape = import_step(out_dir / "pieces" / piece_filename(k, 4, "step"))
        assert len(shape.solids()) == 1 and shape.solids()[0].is_valid
        assert shape.volume == pytest.approx(expected_volume(puzzle, k), rel=1e-6)
        assert len(shape.faces()) == len(solids[k].faces())
    text = (out_dir / "pieces" / "piece-04.step").read_text()
    assert "'piece-04 (key)'" in text


def test_assembly_holds_named_coloured_pieces_in_place(out_dir, puzzle, solids):
    assembly = import_step(out_dir / "assembly.step")
    children = list(assembly.children)
    assert len(children) == 4
    colors = default_piece_colors(4)
    text = (out_dir / "assembly.step").read_text()
    for k, child in enumerate(children, start=1):
        assert f"'{piece_label(k, 4, puzzle.key)}'" in text  # build123d sanitises names on import
        assert child.label.startswith(f"piece-0{k}")
        assert child.color is not None
        assert tuple(child.color)[:3] == pytest.approx(colors[k], abs=1e-6)
        assert child.volume == pytest.approx(expected_volume(puzzle, k), rel=1e-6)
        assert tuple(child.center()) == pytest.approx(tuple(solids[k].center()), abs=1e-9)


def test_files_are_byte_identical_when_written_again(out_dir, puzzle, solids, meshes, tmp_path):
    write_assembly_step(solids, tmp_path / "assembly.step", key=puzzle.key)
    write_piece_steps(solids, tmp_path, key=puzzle.key)
    write_piece_stls(meshes, tmp_path)
    assert (tmp_path / "assembly.step").read_bytes() == (out_dir / "assembly.step").read_bytes()
    for name in ("piece-02.step", "piece-02.stl"):
        assert (tmp_path / "pieces" / name).read_bytes() == (out_dir / "pieces" / name).read_bytes()


def test_stl_matches_the_mesh_and_the_tessellated_brep(out_dir, puzzle, solids, meshes):
    for k in range(1, 5):
        stl = trimesh.load_mesh(out_dir / "pieces" / piece_filename(k, 4, "stl"))
        assert stl.is_watertight
        assert stl.volume == pytest.approx(meshes[k].volume, rel=1e-6)
        vertices, triangles = solids[k].tessellate(tolerance=1e-3)
        brep = trimesh.Trimesh(np.array([tuple(v) for v in vertices]), np.array(triangles))
        assert brep.volume == pytest.approx(meshes[k].volume, rel=1e-6)
        assert meshes[k].volume == pytest.approx(expected_volume(puzzle, k), rel=1e-9)


@pytest.mark.external
def test_admesh_finds_no_disconnected_facets(out_dir):
    admesh = shutil.which("admesh")
    if admesh is None:
        pytest.skip("admesh is not installed")
    for path in sorted((out_dir / "pieces").glob("*.stl")):
        report = subprocess.run([admesh, "-e", str(path)], capture_output=True, text=True, check=True).stdout
        found = re.search(r"Total disconnected facets\s*:\s*(\d+)\s+(\d+)", report)
        assert found, report
        assert found.group(1) == "0" and found.group(2) == "0", report
        facets = re.search(r"Number of facets\s*:\s*(\d+)", report)
        assert int(facets.group(1)) == len(trimesh.load_mesh(path).faces)




@pytest.mark.external
def test_freecad_opens_the_assembly_as_valid_separate_solids(out_dir, puzzle, tmp_path):
    result = freecad_step_report(out_dir / "assembly.step", tmp_path)
    assert sorted(result["pieces"]) == sorted(piece_label(k, 4, puzzle.key) for k in range(1, 5))
    for k in range(1, 5):
        got = result["pieces"][piece_label(k, 4, puzzle.key)]
        assert got["solids"] == 1 and got["valid"]
        assert got["volume"] == pytest.approx(expected_volume(puzzle, k), rel=1e-6)
    # every two pieces of this cube touch by a face: no overlap, and exactly 2c apart
    assert len(result["pairs"]) == len(list(itertools.combinations(range(4), 2)))
    for a, b, common, distance in result["pairs"]:
        assert common == pytest.approx(0.0, abs=1e-6), (a, b)
        assert distance == pytest.approx(2 * CLEARANCE, rel=1e-6), (a, b)


def test_one_writer_on_two_processes_writes_the_same_bytes(out_dir, puzzle, solids, tmp_path):
    """write_steps (piece files and the assembly, one file per item, on two processes) gives the
    bytes of the one-process writers, and writes no p-curves (every face is a plane)."""
    from interlock.export.step import write_steps

    pieces, assembly = write_steps(solids, tmp_path, puzzle.key, tmp_path / "assembly.step", jobs=2)
    assert sorted(pieces) == [1, 2, 3, 4] and assembly == tmp_path / "assembly.step"
    for path in [*pieces.values(), assembly]:
        assert path.read_bytes() == (out_dir / path.relative_to(tmp_path)).read_bytes(), path.name
    text = assembly.read_text()
    assert "PCURVE" not in text and text.count("PLANE(") >= 4 * 6


def test_colour_blocks_are_put_in_one_order(out_dir):
    """OCCT orders the per-part colour blocks by shape address (so by process); the writer sorts them by
    content: the same blocks in another order give the same bytes, and the file keeps every block."""
    from interlock.export.step import _canonical_styles

    text = (out_dir / "assembly.step").read_bytes()
    assert _canonical_styles(text) == text  # already canonical
    begin = text.rfind(b"\n", 0, text.find(b"MECHANICAL_DESIGN_GEOMETRIC_PRESENTATION_REPRESENTATION")) + 1
    end = text.find(b"ENDSEC;", begin)
    lines = text[begin:end].splitlines(keepends=True)
    starts = [n for n, line in enumerate(lines) if b"MECHANICAL_DESIGN_GEOMETRIC" in line] + [len(lines)]
    assert len(starts) - 1 == 4  # one colour block per piece
    blocks = [lines[a:b] for a, b in zip(starts, starts[1:])]
    size = len(blocks[0])
    assert all(len(b) == size for b in blocks)
    first = int(lines[0].split(b" ")[0][1:])
    import re as _re

    def renumber(block, old, new):
        return [_re.sub(rb"#(\d+)", lambda m: b"#%d" % (int(m.group(1)) - old + new)
                        if old <= int(m.group(1)) < old + size else m.group(0), line) for line in block]

    swapped = renumber(blocks[1], first + size, first) + renumber(blocks[0], first, first + size) + \
        [line for block in blocks[2:] for line in block]
    shuffled = text[:begin] + b"".join(swapped) + text[end:]
    assert shuffled != text
    assert _canonical_styles(shuffled) == text
def test_header_names_interlock_and_stays_deterministic(out_dir, puzzle, solids, tmp_path, monkeypatch):
    from interlock import __version__

    text = (out_dir / "assembly.step").read_text()
    header = text[: text.index("ENDSEC;")]
    tool = f"interlock {__version__}"
    assert f"FILE_NAME('interlock puzzle','2000-01-01T00:00:00',('{tool}'),('interlock')," in header
    assert f"'Open CASCADE STEP processor','{tool}','');" in header
    assert "'Author'" not in header and "build123d" not in header
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1765843200")  # 2025-12-16 00:00 UTC
    write_assembly_step(solids, tmp_path / "a.step", key=puzzle.key)
    write_assembly_step(solids, tmp_path / "b.step", key=puzzle.key)
    again = (tmp_path / "a.step").read_bytes()
    assert again == (tmp_path / "b.step").read_bytes()
    assert b"'2025-12-16T00:00:00'" in again[:600]
