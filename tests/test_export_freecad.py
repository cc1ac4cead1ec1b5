"""The FreeCAD macro and the parametric FCStd it builds (driven through the real freecadcmd)."""

from __future__ import annotations

import subprocess
import zipfile

import pytest
from export_fixtures import cup_and_plug, freecad_check, layered_bar, require_program, three_piece_cube

from interlock.errors import BadInputError, OutputError
from interlock.export import freecad as export_freecad
from interlock.export.freecad import MISSING_FREECAD, build_fcstd, failure_detail, macro_source, write_freecad_macro
from interlock.solids.erosion import eroded_volume

CLEARANCE = 0.1

# Runs inside freecadcmd: measure every piece, change the sheet's clearance, measure again.
CHECK_BODY = r'''
def measure():
    out = {}
    for obj in doc.Objects:
        if obj.Label.startswith("piece-") and " box " not in obj.Label:
            shape = obj.Shape
            out[obj.Label] = {"valid": bool(shape.isValid()), "solids": len(shape.Solids),
                              "volume": shape.Volume, "type": obj.TypeId,
                              "bounds": [shape.BoundBox.XMin, shape.BoundBox.YMin, shape.BoundBox.ZMin]}
    return out
sheet = doc.getObject("Params")
result = {"before": measure(), "pitch": sheet.get("pitch"), "clearance": sheet.get("clearance"),
          "expressions": len(doc.getObject("piece_01_box001").ExpressionEngine)}
sheet.set("clearance", os.environ["CHECK_CLEARANCE"])
doc.recompute()
result["after"] = measure()
'''


def test_macro_is_valid_python_with_expressions():
    source = macro_source(three_piece_cube(), CLEARANCE)
    compile(source, "puzzle_freecad.py", "exec")
    assert "@@" not in source
    assert "setExpression" in source and "Part::MultiFuse" in source and "Spreadsheet::Sheet" in source
    assert "'piece-01 (key)'" in source and "'piece-03'" in source
    assert "CLEARANCE = 0.1" in source


def test_missing_freecad_is_a_clear_error(tmp_path, monkeypatch):
    macro = write_freecad_macro(three_piece_cube(), CLEARANCE, tmp_path)
    monkeypatch.setattr(export_freecad, "freecad_command", lambda: None)
    with pytest.raises(BadInputError) as err:
        build_fcstd(macro)
    assert err.value.message == MISSING_FREECAD
    assert err.value.cli_message().endswith("drop fcstd from --formats")


def test_clearance_out_of_range_is_rejected(tmp_path):
    with pytest.raises(BadInputError):
        write_freecad_macro(three_piece_cube(), 5.0, tmp_path)


def run_check(fcstd, clearance, tmp_path):
    return freecad_check(fcstd, CHECK_BODY, tmp_path, timeout=300, CHECK_CLEARANCE=str(clearance))


@pytest.mark.external
@pytest.mark.parametrize("make", [three_piece_cube, cup_and_plug])
def test_fcstd_is_parametric_in_clearance(make, tmp_path):
    require_program("freecadcmd")
    puzzle = make()
    macro = write_freecad_macro(puzzle, CLEARANCE, tmp_path)
    fcstd = build_fcstd(macro)
    assert fcstd == tmp_path / "puzzle.FCStd" and fcstd.is_file()
    with zipfile.ZipFile(fcstd) as archive:
        gui = archive.read("GuiDocument.xml").decode()
    assert gui.count('name="ShapeColor"') == puzzle.piece_count

    new_clearance = 0.25
    result = run_check(fcstd, new_clearance, tmp_path)
    assert result["pitch"] == pytest.approx(puzzle.pitch) and result["clearance"] == pytest.approx(CLEARANCE)
    assert result["expressions"] == 6  # Length, Width, Height and the three placement coordinates
    labels = ["piece-01 (key)"] + [f"piece-{p:02d}" for p in range(2, puzzle.piece_count + 1)]
    for stage, clearance in (("before", CLEARANCE), ("after", new_clearance)):
        pieces = result[stage]
        assert sorted(pieces) == labels
        for piece, label in enumerate(labels, start=1):
            info = pieces[label]
            assert info["valid"] and info["solids"] == 1
            expected = eroded_volume(puzzle.piece_voxels(piece), puzzle.pitch, clearance)
            assert info["volume"] == pytest.approx(expected, rel=1e-4), (stage, label)
            cells = puzzle.piece_voxels(piece)
            low = puzzle.origin + puzzle.pitch * cells.min(axis=0) + clearance
            assert info["bounds"] == pytest.approx(low.tolist(), abs=1e-6)


@pytest.mark.external
def test_failing_macro_reports_an_error(tmp_path):
    require_program("freecadcmd")
    macro = write_freecad_macro(three_piece_cube(), CLEARANCE, tmp_path)
    # a malformed piece entry makes the macro raise; FreeCAD itself would still exit 0
    text = macro.read_text().replace("PIECES = [", "PIECES = [(9, 'bad', 'bad', (0, 0, 0), 'not boxes'),", 1)
    macro.write_text(text)
    with pytest.raises(OutputError) as err:
        build_fcstd(macro)
    assert "FreeCAD failed to build puzzle.FCStd" in str(err.value)
    # the reason itself, not FreeCAD's last progress line
    assert str(err.value) == ("FreeCAD failed to build puzzle.FCStd from puzzle_freecad.py: ValueError: not enough "
                              "values to unpack (expected 4, got 1)")
    assert not (tmp_path / "puzzle.FCStd").exists()


def test_exporter_runs_the_macro_without_extra_arguments(tmp_path, monkeypatch):
    """The output path travels in the environment: freecadcmd would open extra arguments as files."""
    calls = []

    def fake_run(args, **kwargs):
        calls.append((args, kwargs["env"].get("INTERLOCK_FCSTD")))
        open(kwargs["env"]["INTERLOCK_FCSTD"], "wb").close()
        return subprocess.CompletedProcess(args, 0, "", "")

    macro = write_freecad_macro(three_piece_cube(), CLEARANCE, tmp_path)
    monkeypatch.setattr(export_freecad, "freecad_command", lambda: "/usr/bin/freecadcmd")
    monkeypatch.setattr(export_freecad.subprocess, "run", fake_run)
    assert build_fcstd(macro) == tmp_path / "puzzle.FCStd"
    assert calls == [(["/usr/bin/freecadcmd", str(macro)], str(tmp_path / "puzzle.FCStd"))]


# Runs inside freecadcmd: every piece's validity, solid count, volume and Refine flag.
SURVEY_BODY = r'''
result = {}
for obj in doc.Objects:
    if obj.Label.startswith("piece-") and " box " not in obj.Label:
        shape = obj.Shape
        result[obj.Label] = {"valid": bool(shape.isValid()), "solids": len(shape.Solids), "volume": shape.Volume,
                             "refine": bool(getattr(obj, "Refine", False))}
'''


def survey(fcstd, tmp_path):
    return freecad_check(fcstd, SURVEY_BODY, tmp_path)


@pytest.mark.external
def test_hundred_piece_macro_builds_valid_solids(tmp_path):
    """100 pieces (three-digit names): every piece one valid solid of the exact eroded volume."""
    require_program("freecadcmd")
    puzzle = layered_bar(100)
    fcstd = build_fcstd(write_freecad_macro(puzzle, CLEARANCE, tmp_path))
    pieces = survey(fcstd, tmp_path)
    labels = ["piece-001 (key)"] + [f"piece-{p:03d}" for p in range(2, 101)]
    assert sorted(pieces) == labels
    for piece, label in enumerate(labels, start=1):
        info = pieces[label]
        assert info["valid"] and info["solids"] == 1 and info["refine"], label
        expected = eroded_volume(puzzle.piece_voxels(piece), puzzle.pitch, CLEARANCE)
        assert info["volume"] == pytest.approx(expected, rel=1e-6), label


@pytest.mark.external
def test_piece_whose_refine_fails_is_kept_unrefined(tmp_path):
    """The fallback path: a refined shape judged invalid is rebuilt without Refine, still exact."""
    require_program("freecadcmd")
    puzzle = three_piece_cube()
    macro = write_freecad_macro(puzzle, CLEARANCE, tmp_path)
    text = macro.read_text()
    probe = "body.Refine and not _one_valid_solid(body.Shape)"
    assert text.count(probe) == 1
    # pretend FreeCAD's Refine broke piece 2
    macro.write_text(text.replace(probe, "body.Refine and (body.Label == 'piece-02' or not _one_valid_solid("
                                         "body.Shape))"))
    pieces = survey(build_fcstd(macro), tmp_path)
    assert [pieces[label]["refine"] for label in ("piece-01 (key)", "piece-02", "piece-03")] == [True, False, True]
    for piece, label in enumerate(("piece-01 (key)", "piece-02", "piece-03"), start=1):
        info = pieces[label]
        assert info["valid"] and info["solids"] == 1
        expected = eroded_volume(puzzle.piece_voxels(piece), puzzle.pitch, CLEARANCE)
        assert info["volume"] == pytest.approx(expected, rel=1e-6)


def test_failure_detail_skips_progress_lines():
    stdout = "FreeCAD 0.20\nRecompute......\n\t\t(0 %)\t\t(50 %)\r\t\t(100 %)\t\n"
    stderr = "Traceback (most recent call last):\nRuntimeError: piece-066 did not build\n" \
             "interlock-error: RuntimeError: piece-066 did not build one valid solid (1 solids, valid=False)\n"
    assert failure_detail(stdout, stderr, 1) == "RuntimeError: piece-066 did not build one valid solid " \
                                                "(1 solids, valid=False)"
    assert failure_detail(stdout, "Exception: boom\n", 1) == "Exception: boom"
    assert failure_detail(stdout + "saved nothing\n\t(100 %)\n", "", 1) == "saved nothing"
    assert failure_detail("\t(100 %)\n", "", 7) == "exit status 7"


def test_box_count_sets_the_timeout():
    from interlock.solids.erosion import eroded_boxes

    puzzle = layered_bar(100)
    expected = sum(len(eroded_boxes(puzzle.piece_voxels(p)).lo_cell) for p in range(1, 101))
    assert export_freecad.macro_box_count(macro_source(puzzle, CLEARANCE)) == expected > 100
