"""Printability warnings, the support analysis and the report's "First print" guide (interlock.advice)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from conftest import run_cli

import interlock
from interlock.advice import GOOD_CELL_MM, MIN_CELL_MM, make_warnings, placed_overhang, printable_size
from interlock.errors import render


def _box(*extents: float) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=list(extents))


def test_printable_size_is_tens_of_mm_at_good_cells():
    assert printable_size(10) == 80
    assert printable_size(12) == 100
    assert printable_size(1) == 30
    for cells in range(1, 60):
        assert printable_size(cells) % 10 == 0 and printable_size(cells) / cells >= GOOD_CELL_MM


def test_no_warning_for_a_sensible_puzzle():
    assert make_warnings(100.0, 10.0, {1: 20, 2: 30, 3: 40}, scaled=True) == []


def test_each_warning_is_provoked_alone():
    cell = make_warnings(20.0, 2.0, {1: 20, 2: 30, 3: 40}, scaled=True)
    assert [render(w, cli=True) for w in cell] == [
        f"cells are 2 mm, below the {MIN_CELL_MM:g} mm that prints well with a 0.4 mm nozzle (thin arms break, "
        f"gaps fuse); use e.g. --size 80 or --voxels 6 or fewer"]
    tiny = make_warnings(5.0, 0.5, {1: 20, 2: 30, 3: 40}, scaled=True)  # no voxel count makes 5 mm printable
    assert render(tiny[0]).endswith("use e.g. size=80")
    single = make_warnings(100.0, 10.0, {1: 1, 2: 40, 3: 40}, scaled=True)
    assert [render(w) for w in single] == [
        "piece 1 is a single voxel (a loose cube, easily lost); try another seed or fewer pieces"]
    big = make_warnings(100.0, 10.0, {1: 10, 2: 10, 3: 61, 4: 19}, scaled=True)
    assert [render(w, cli=True) for w in big] == [
        "piece 3 holds 61 % of the model (61 of 100 voxels), so the puzzle is mostly one block; use more "
        "--pieces or more --voxels"]
    huge = make_warnings(2000.0, 200.0, {1: 20, 2: 30, 3: 40}, scaled=False)
    assert [render(w, cli=True) for w in huge] == [
        "the model is 2000 mm long, over 1000 mm (the file may be in metres, inches or other units); for a puzzle "
        "that prints in hand size use e.g. --size 80"]


def test_a_tiny_model_warns_about_units_and_cells_in_order():
    warnings = [render(w) for w in make_warnings(3.0, 0.3, {1: 20, 2: 30, 3: 40}, scaled=False)]
    assert len(warnings) == 2
    assert warnings[0].startswith("the model is 3 mm long, under 5 mm (the file may be in metres")
    assert warnings[0].endswith("use e.g. size=80")
    assert warnings[1].startswith("cells are 0.3 mm, below the 3 mm")


def test_the_api_summary_collects_the_warnings():
    result = interlock.make(_box(5, 4, 3), size=5, voxels=10, pieces=3, clearance=0.1)  # cells of 0.5 mm
    warnings = result.summary["warnings"]
    assert any(w.startswith("cells are 0.5 mm, below the 3 mm") and "size=80" in w for w in warnings)
    counts = np.bincount(result.puzzle.labels.ravel())[1:]
    assert any("holds" in w for w in warnings) == bool((counts > counts.sum() / 2).any())
    assert not any("single voxel" in w for w in warnings) or (counts == 1).any()


def test_the_cli_prints_warnings_on_stderr_and_in_the_report(capsys, tmp_path):
    model = tmp_path / "small.stl"
    _box(5, 4, 3).export(model)
    out = tmp_path / "o"
    code, stdout, stderr = run_cli(capsys, "make", model, "--size", "5", "--voxels", "10", "--pieces", "3",
                                   "--no-render", "--formats", "stl", "--out", out)
    assert code == 0, stderr
    lines = [line for line in stderr.splitlines() if line.startswith("interlock: warning: ")]
    assert any("cells are 0.5 mm" in line and "--size 80" in line for line in lines)
    assert all("\n" not in line for line in lines)
    report = (out / "report.md").read_text()
    assert "## Warnings" in report and "cells are 0.5 mm" in report
    code, stdout, stderr = run_cli(capsys, "make", model, "--size", "5", "--voxels", "10", "--pieces", "3",
                                   "--no-render", "--formats", "stl", "--out", out, "--force", "--json")
    assert "interlock: warning: cells are 0.5 mm" in stderr
    assert any("cells are 0.5 mm" in w for w in json.loads(stdout)["warnings"])


def test_overhangs_tell_mid_air_faces_from_faces_over_the_piece():
    column = trimesh.creation.box(bounds=[[0, 0, 0], [10, 10, 30]])
    arm = trimesh.creation.box(bounds=[[10, 0, 20], [30, 10, 30]])
    gamma = trimesh.boolean.union([column, arm], engine="manifold")
    over_air = placed_overhang(1, gamma)
    assert over_air.area == pytest.approx(200) and over_air.over_piece == 0 and over_air.height == pytest.approx(20)
    foot = trimesh.creation.box(bounds=[[10, 0, 0], [30, 10, 10]])
    c_shape = trimesh.boolean.union([column, arm, foot], engine="manifold")
    over_self = placed_overhang(2, c_shape)
    assert over_self.area == pytest.approx(200) and over_self.over_piece == pytest.approx(200)
    assert placed_overhang(3, _box(5, 5, 5)).area == 0


def test_the_first_print_guide_is_accurate_for_the_puzzle(tmp_path):
    result = interlock.make(_box(40, 30, 20), voxels=8, pieces=4, clearance=0.1)
    folder = result.write(tmp_path / "o", formats="stl,3mf,scad", render=False)
    report = (folder / "report.md").read_text()
    section = report.split("## First print", 1)[1].split("\n## ", 1)[0]
    assert "**Slice `plate-1.3mf`**" in section and "**Edit `puzzle.scad`**" in section
    assert "cut with 0.1 mm per face (a 0.2 mm gap)" in section
    first = result.summary["first_print"]
    needing = [o for o in first["overhangs"] if o["area_mm2"] > 0]
    assert len(first["overhangs"]) == 4
    assert ("Supports: none needed" in section) == (not needing)
    for o in needing:
        assert f"piece {o['piece']} ({o['area_mm2']:.0f} mm^2" in section
    # assembling: the disassembly in reverse, one step per moving piece, the key last
    steps = [line for line in section.splitlines() if line[:1].isdigit()]
    order = result.puzzle.disassembly
    assert len(steps) == len(order) + 1
    assert steps[0].startswith(f"1. Put piece {result.puzzle.piece_count} (the one that stays)")
    for line, step in zip(steps[1:], reversed(order)):
        back = ("-" if step.direction[0] == "+" else "+") + step.direction[1:]
        assert line.split(". ", 1)[1].startswith(f"Slide piece {step.piece}")
        assert f"from the {step.direction} side, moving it along {back}" in line
    assert "(the key, last" in steps[-1]


def _readme_file_table() -> str:
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    return text.split("What `make` writes into the output folder:", 1)[1].split("\n\n", 2)[1]


def test_the_readme_file_table_lists_every_file_make_can_write():
    import re

    from interlock.export.formats import FORMATS
    from interlock.show.report import IMAGE_CAPTIONS

    table = _readme_file_table()
    names = set(IMAGE_CAPTIONS) | {"viewer.html", "report.md", "puzzle.json"}
    for fmt in FORMATS.values():
        names |= set(re.findall(r"[\w/-]+\.[A-Za-z0-9]+", fmt.description.split(",")[0]))
    assert "disassembly.png" in names and "plate-1.3mf" in names
    missing = sorted(name for name in names if f"`{name}`" not in table and name not in table)
    assert not missing


def test_the_readme_first_print_section_exists_and_names_its_facts():
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    section = text.split("## First print", 1)[1].split("\n## ", 1)[0]
    for fact in ("plate-1.3mf", "--up", "--repair", "--size", "--voxels", "--pieces", "0.1 to 0.15 mm for FDM",
                 "0.05 to 0.08 mm for resin", "disassembly.png", "report.md", f"{MIN_CELL_MM:g} mm",
                 f"{GOOD_CELL_MM:g} mm"):
        assert fact in section, fact
