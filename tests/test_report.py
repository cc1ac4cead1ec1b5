"""report.md and the end-of-run table: the numbers the summary holds, in the right places."""

from __future__ import annotations

import re

import numpy as np
import pytest
from _render_helpers import toy_puzzle

from interlock.errors import OutputError
from interlock.puzzle import VoxelGrid
from interlock.show import report


def make_summary(tmp_path) -> dict:
    puzzle = toy_puzzle()
    grid = VoxelGrid(filled=puzzle.labels > 0, pitch=2.0, origin=puzzle.origin, mesh_volume=200.0,
                     notes=("filled 1 cavity",))
    return {
        "input": {"file": "block.stl", "sha256": "ab" * 32, "bytes": 3 * 1024 * 1024, "triangles": 12,
                  "volume": 192.0, "repairs": ["merged 8 duplicate vertices", "fixed | normals"]},
        "grid": report.grid_summary(grid),
        "puzzle": {"pieces": 4, "seed": 7, "clearance": 0.125, "key": 1},
        "pieces": report.pieces_summary(puzzle),
        "verification": [{"name": "interlocking", "ok": True, "detail": "only piece 1 moves"},
                         {"name": "printable", "ok": False, "detail": "piece 3 too thin"}],
        "timings": {"load": 0.25, "voxelize": 1.5, "partition": 2.0},
        "files": ["puzzle.json", str(tmp_path / "pieces" / "piece-01.stl")],
        "images": [str(tmp_path / "assembled.png"), "disassembly.gif"],
    }


def test_neighbours_are_face_contacts_only():
    labels = np.zeros((3, 3, 1), dtype=np.int32)
    labels[0, 0, 0], labels[1, 0, 0], labels[1, 1, 0], labels[2, 2, 0] = 1, 2, 3, 4  # 4 touches 3 at an edge only
    assert report.neighbours(labels) == {1: [2], 2: [1, 3], 3: [2], 4: []}


def test_pieces_summary_of_the_toy_puzzle():
    rows = report.pieces_summary(toy_puzzle(), volumes={1: 40.5})
    assert [r["voxels"] for r in rows] == [6, 6, 4, 8]
    assert [r["direction"] for r in rows] == ["+x", "+x", "-y", None]
    assert [r["neighbours"] for r in rows] == [[2], [1, 3, 4], [2, 4], [2, 3]]
    assert rows[0]["volume"] == 40.5 and rows[1]["volume"] == 6 * 8.0


def test_report_sections_and_numbers(tmp_path):
    path = report.write_report(make_summary(tmp_path), tmp_path)
    text = path.read_text()
    assert path == tmp_path / "report.md"
    for heading in ("# Interlock puzzle: block", "## Input", "## Voxel grid", "## Pieces", "## Verification",
                    "## Timings", "## Files", "## Pictures"):
        assert heading + "\n" in text
    assert "| sha256 | `" + "ab" * 32 + "` |" in text
    assert "| size | 3.0 MiB |" in text
    assert "fixed \\| normals" in text  # a pipe inside a cell is escaped
    assert "| shape | 4 x 3 x 2 |" in text and "| voxels | 24 |" in text
    assert "| fill ratio | 0.960 " in text  # 24 * 2^3 / 200
    assert "| 3 | 4 | 32.0 | -y | 2 4 |" in text
    assert "| 4 | 8 | 64.0 | stays | 2 3 |" in text
    assert "1 of 2 checks passed." in text and "- **FAIL** printable: piece 3 too thin" in text
    assert "| **total** | **3.75** |" in text
    assert "- [pieces/piece-01.stl](pieces/piece-01.stl)" in text  # absolute paths made relative
    assert "![Assembled](assembled.png)" in text and "![Disassembly (animation)](disassembly.gif)" in text
    assert not re.search(r"\d{4}-\d\d-\d\d", text)  # no date stamp


def test_report_without_optional_sections(tmp_path):
    text = report.write_report({"pieces": report.pieces_summary(toy_puzzle())}, tmp_path).read_text()
    assert text.startswith("# Interlock puzzle: puzzle\n") and "## Pieces" in text
    assert "## Input" not in text and "## Timings" not in text


def test_report_into_missing_folder_is_an_output_error(tmp_path):
    with pytest.raises(OutputError, match="cannot write"):
        report.write_report({}, tmp_path / "absent")


def test_summary_table_has_fixed_columns(tmp_path):
    table = report.summary_table(make_summary(tmp_path))
    lines = table.splitlines()
    assert lines[0].split() == ["piece", "voxels", "volume", "mm^3", "direction", "neighbours"]
    rows = lines[2:6]
    assert [r.split()[:4] for r in rows] == [["1", "6", "48.0", "+x"], ["2", "6", "48.0", "+x"],
                                              ["3", "4", "32.0", "-y"], ["4", "8", "64.0", "stays"]]
    # fixed width: every column starts at the same place on every row
    column = lines[0].index("direction")
    assert all(r[column:].split()[0] == r.split()[3] for r in rows)
    assert all(r[:column].endswith("  ") and len(r[:column].split()) == 3 for r in rows)
    assert lines[6] == "verification: 1/2 passed; FAILED: printable"
    assert lines[7] == "grid: 4x3x2 cells of 2 mm, 24 voxels, fill 0.960 of the mesh volume"
    assert lines[8].startswith("time: 3.8 s (") and "partition" in lines[8]


def test_summary_table_reports_the_piece_size_spread(tmp_path):
    summary = make_summary(tmp_path)
    summary["partition"] = {"piece_cv": 0.25, "piece_min_mean": 0.6667, "piece_last_mean": 1.3333}
    lines = report.summary_table(summary).splitlines()
    assert lines[6] == "piece sizes: CV 0.250, smallest/mean 0.667, last/mean 1.333"
    assert lines[7] == "verification: 1/2 passed; FAILED: printable"
    assert not any(line.startswith("piece sizes") for line in report.summary_table(make_summary(tmp_path)).splitlines())
