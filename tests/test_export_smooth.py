"""Smooth puzzles in the CAD files (live OpenSCAD intersection, FreeCAD common) and in the real print tools."""

from __future__ import annotations

import re
import subprocess

import numpy as np
import pytest
import smooth_fixtures as sf
import trimesh
from export_fixtures import freecad_check, require_program

from interlock.core.verify_geometry import piece_region
from interlock.export.freecad import build_fcstd, macro_source, write_freecad_macro
from interlock.export.scad import SmoothSurface, scad_source, write_scad
from interlock.export.threemf import write_plate_3mf
from interlock.puzzle import diagonal_flank_cells
from interlock.solids.erosion import region_boxes
from interlock.solids.plate import layout_plates


@pytest.fixture(scope="module")
def meshes():
    return sf.piece_meshes()


@pytest.fixture(scope="module")
def folder(tmp_path_factory, meshes):
    return sf.write_folder(tmp_path_factory.mktemp("smooth-cad") / "puzzle", meshes)


def test_region_boxes_are_the_contract_region():
    """The parametric boxes of the CAD files give the same region as the verifier's cube booleans."""
    for clearance in (0.2, 1.5):
        for piece in range(1, 5):
            boxes = region_boxes(sf.LABELS, piece)
            expected = piece_region(sf.LABELS, piece, sf.PITCH, (0.0, 0.0, 0.0), clearance).volume()
            assert boxes.volumes(sf.PITCH, clearance).sum() == pytest.approx(expected, rel=1e-12)


def test_region_boxes_keep_clearance_from_unowned_flanks_and_dropped_cells():
    """With unowned cells (a corner of the grid emptied, one cell dropped) the CAD files' boxes still give the
    verifier's region: eroded against the flanks of edge contacts and against the cells holding material."""
    labels = sf.LABELS.copy()
    labels[0, 0, :] = 0  # outside the model: flanks of the edge contacts of cells (1, 0, z) and (0, 1, z)
    labels[3, 3, 2] = 0  # a dropped cell holding model material
    material = np.zeros(labels.shape, dtype=bool)
    material[3, 3, 2] = True
    obstacles = material | diagonal_flank_cells(labels)
    assert obstacles[0, 0].any()
    for piece in range(1, 5):
        boxes = region_boxes(labels, piece, obstacles)
        expected = piece_region(labels, piece, sf.PITCH, (0.0, 0.0, 0.0), 0.2, material).volume()
        assert boxes.volumes(sf.PITCH, 0.2).sum() == pytest.approx(expected, rel=1e-12)


def test_scad_smooth_pieces_cut_the_model_and_voxel_files_do_not(meshes):
    puzzle = sf.puzzle()
    smooth = scad_source(puzzle, sf.CLEARANCE, smooth=SmoothSurface("source.stl", meshes))
    voxel = scad_source(puzzle, sf.CLEARANCE)
    assert 'source_file = "source.stl";' in smooth and "import(source_file" in smooth
    assert smooth.count("        _model();") == 4 and smooth.count("]) intersection() {") == 4
    assert "import(" not in voxel and "_model" not in voxel and "SMOOTH" not in voxel


def test_freecad_smooth_macro_is_python_and_voxel_macro_has_no_model(meshes):
    smooth = macro_source(sf.puzzle(), sf.CLEARANCE, SmoothSurface("source.stl", meshes))
    compile(smooth, "puzzle_freecad.py", "exec")
    assert "SOURCE_STL = 'source.stl'" in smooth and "bodies = _smooth(doc, bodies)" in smooth
    voxel = macro_source(sf.puzzle(), sf.CLEARANCE)
    assert "SOURCE_STL" not in voxel and "_smooth" not in voxel and "@@" not in voxel


@pytest.mark.external
def test_openscad_renders_a_smooth_piece_at_another_clearance(folder, meshes, tmp_path):
    openscad = require_program("openscad")
    write_scad(sf.puzzle(), sf.CLEARANCE, folder, smooth=SmoothSurface("source.stl", meshes))
    volumes = {}
    for clearance, bevel in ((0.35, 0), (0.35, 0.6)):
        out = tmp_path / f"piece-{clearance}-{bevel}.stl"
        proc = subprocess.run([openscad, "-D", 'part="piece"', "-D", "piece=2", "-D", f"clearance={clearance}",
                               "-D", f"bevel={bevel}", "-o", str(out), str(folder / "puzzle.scad")],
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        mesh = trimesh.load(str(out), force="mesh")
        assert mesh.is_watertight
        volumes[bevel] = mesh.volume
    expected = sf.piece_meshes(0.35)[2].volume
    assert expected < meshes[2].volume  # the clearance really changed the piece
    assert volumes[0] == pytest.approx(expected, rel=1e-5)
    assert volumes[0.6] < volumes[0] - 1.0  # the bevel stays live on smooth pieces


FREECAD_BODY = r'''
def measure():
    return {obj.Label: {"valid": bool(obj.Shape.isValid()), "solids": len(obj.Shape.Solids),
                        "volume": obj.Shape.Volume}
            for obj in doc.Objects if obj.TypeId == "Part::Common"}
result = {"before": measure()}
doc.getObject("Params").set("clearance", os.environ["CHECK_CLEARANCE"])
doc.recompute()
result["after"] = measure()
'''


@pytest.mark.external
def test_freecad_builds_valid_smooth_solids_live_in_clearance(folder, meshes, tmp_path):
    require_program("freecadcmd")
    macro = write_freecad_macro(sf.puzzle(), sf.CLEARANCE, folder, smooth=SmoothSurface("source.stl", meshes))
    fcstd = build_fcstd(macro)
    result = freecad_check(fcstd, FREECAD_BODY, tmp_path, CHECK_CLEARANCE="0.35")
    labels = ["piece-01 (key)", "piece-02", "piece-03", "piece-04"]
    for stage, expected in (("before", meshes), ("after", sf.piece_meshes(0.35))):
        assert sorted(result[stage]) == labels
        for piece, label in enumerate(labels, start=1):
            info = result[stage][label]
            assert info["valid"] and info["solids"] == 1, (stage, label)
            assert info["volume"] == pytest.approx(expected[piece].volume, rel=1e-5), (stage, label)


@pytest.mark.external
def test_admesh_finds_no_errors_in_smooth_piece_stls(folder):
    admesh = require_program("admesh")
    stls = sorted((folder / "pieces").glob("piece-*.stl"))
    assert len(stls) == 4
    for stl in stls:
        proc = subprocess.run([admesh, "-e", str(stl)], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        for field in ("Degenerate facets", "Edges fixed", "Facets removed", "Facets added", "Facets reversed",
                      "Backwards edges"):
            match = re.search(field + r"\s*:\s*(\d+)", proc.stdout)
            assert match and match.group(1) == "0", f"{stl.name}: {field}: {proc.stdout}"
        match = re.search(r"Total disconnected facets\s*:\s*(\d+)\s+(\d+)", proc.stdout)
        assert match and match.groups() == ("0", "0"), f"{stl.name}: {proc.stdout}"


@pytest.mark.external
def test_prusa_slicer_slices_a_plate_of_smooth_pieces(meshes, tmp_path):
    slicer = require_program("prusa-slicer")
    layout = layout_plates(meshes)
    path = write_plate_3mf(meshes, layout, tmp_path / "plate.3mf")[0]
    gcode = tmp_path / "plate.gcode"
    proc = subprocess.run([slicer, "--export-gcode", "--bed-shape", "0x0,220x220", "-o", str(gcode), str(path)],
                          capture_output=True, text=True, timeout=600)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log
    assert gcode.is_file() and gcode.stat().st_size > 1000
    for word in ("warning", "error", "empty layer"):
        assert word not in log.lower(), log


def test_an_export_job_with_a_smooth_source_writes_smooth_cad_files(folder, meshes):
    from interlock.export.formats import ExportJob, write_formats

    job = ExportJob(puzzle=sf.puzzle(), clearance=sf.CLEARANCE, folder=folder, meshes=dict(meshes),
                    smooth_source="source.stl")
    assert list(write_formats(job, ["scad", "freecad"])) == ["scad", "freecad"]
    assert "import(source_file" in (folder / "puzzle.scad").read_text()
    assert "bodies = _smooth(doc, bodies)" in (folder / "puzzle_freecad.py").read_text()
    voxel = ExportJob(puzzle=sf.puzzle(), clearance=sf.CLEARANCE, folder=folder, meshes=dict(meshes))
    list(write_formats(voxel, ["scad", "freecad"]))
    assert (folder / "puzzle.scad").read_text() == scad_source(sf.puzzle(), sf.CLEARANCE, voxel.layout)
    assert (folder / "puzzle_freecad.py").read_text() == macro_source(sf.puzzle(), sf.CLEARANCE)
