"""End to end: `interlock make` on code-built meshes, `interlock verify` on what it wrote."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import shared_models

import interlock
from interlock.cli import main
from interlock.core.verify import verify_puzzle
from interlock.export.formats import parse_formats
from interlock.puzzle_file import read_puzzle_json
from interlock.solids.erosion import eroded_volume


def _write_mesh(tmp_path: Path, mesh: trimesh.Trimesh, name: str) -> Path:
    path = tmp_path / name
    mesh.export(path)
    return path


@pytest.fixture
def box_file(tmp_path: Path) -> Path:
    return _write_mesh(tmp_path, trimesh.creation.box(extents=(40, 30, 20)), "box.stl")


def test_make_writes_a_verified_puzzle(tmp_path: Path, box_file: Path, capsys) -> None:
    out = tmp_path / "out"
    code = main(["make", str(box_file), "--pieces", "6", "--voxels", "8", "--formats", "stl",
                 "--no-render", "--out", str(out)])
    assert code == 0
    record = read_puzzle_json(out / "puzzle.json")
    puzzle = record.puzzle
    assert puzzle.piece_count == 6
    assert len(puzzle.disassembly) == 5
    assert puzzle.disassembly[0].direction == "+z"      # the key leaves upwards by default
    assert (puzzle.labels > 0).sum() == 8 * 6 * 4       # 40x30x20 mm at 5 mm pitch, every cell kept
    assert all(c.ok for c in verify_puzzle(puzzle.labels, puzzle.disassembly))
    for piece in record.pieces:
        cells = np.array(piece["voxels"])
        assert piece["volume"] == pytest.approx(eroded_volume(cells, puzzle.pitch, 0.1), rel=1e-12)
        mesh = trimesh.load(out / piece["files"]["stl"], force="mesh")
        assert mesh.is_watertight and mesh.is_volume
        assert mesh.volume == pytest.approx(piece["volume"], rel=1e-6)
    capsys.readouterr()
    assert main(["verify", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "FAIL" not in printed and printed.count("\n") >= 4


def test_same_seed_gives_identical_puzzle_json(tmp_path: Path, box_file: Path) -> None:
    texts = []
    for run, seed in enumerate((3, 3, 4)):
        out = tmp_path / f"run{run}"
        assert main(["make", str(box_file), "--pieces", "5", "--voxels", "8", "--seed", str(seed),
                     "--formats", "stl", "--no-render", "--out", str(out), "--quiet"]) == 0
        texts.append((out / "puzzle.json").read_bytes())
    assert texts[0] == texts[1]
    assert texts[0] != texts[2]


def test_existing_output_needs_force(tmp_path: Path, box_file: Path, capsys) -> None:
    out = tmp_path / "out"
    args = ["make", str(box_file), "--pieces", "4", "--voxels", "6", "--formats", "stl", "--no-render",
            "--out", str(out), "--quiet"]
    assert main(args) == 0
    before = (out / "puzzle.json").read_bytes()
    assert main(args) == 4
    assert "--force" in capsys.readouterr().err
    assert (out / "puzzle.json").read_bytes() == before
    assert main(args + ["--force", "--seed", "1"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["box.stl", "out"]   # no temporary folder left


def test_force_replaces_a_folder_of_every_format_s_files_and_nothing_else(tmp_path: Path) -> None:
    from interlock.export.formats import FORMATS
    from interlock.pipeline import replaceable_output

    folder = tmp_path / "out"
    interlock.make(pieces=4, voxels=6).write(folder, formats=("stl",), render=False)
    for entry in FORMATS.values():
        assert entry.suffix, entry.name   # every format says what it writes
        (folder / f"extra_{entry.name}.{entry.suffix}").write_text("")
    assert replaceable_output(folder) is None
    (folder / "notes.txt").write_text("mine")
    assert replaceable_output(folder) == "notes.txt is not a file interlock writes"


def test_clearance_too_large_for_the_pitch_names_the_size(tmp_path: Path, capsys) -> None:
    small = _write_mesh(tmp_path, trimesh.creation.box(extents=(1.0, 1.0, 1.0)), "tiny.stl")
    code = main(["make", str(small), "--voxels", "10", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    assert "quarter of the voxel pitch" in err and "--size" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_default_model_makes_all_default_formats(tmp_path: Path) -> None:
    result = interlock.make()
    result.write(tmp_path / "demo", render=False)
    names = {p.name for p in (tmp_path / "demo").iterdir()}
    assert {"puzzle.json", "assembly.step", "puzzle.scad", "plate-1.3mf", "puzzle_freecad.py", "pieces",
            "report.md"} <= names
    plates = result.summary["plates"]  # print plates: files, margin, per-piece height and support
    assert plates["files"] == ["plate-1.3mf"] and plates["margin"] == 8.0
    assert [p["id"] for p in plates["pieces"]] == list(range(1, 7)) and all(p["height"] > 0 for p in plates["pieces"])
    assert len(list((tmp_path / "demo" / "pieces").glob("*.step"))) == result.puzzle.piece_count == 6
    assert result.summary["grid"]["voxels"] == int((result.puzzle.labels > 0).sum())
    assert all(v["ok"] for v in result.summary["verification"])


def test_json_summary_is_machine_readable(tmp_path: Path, box_file: Path, capsys) -> None:
    assert main(["make", str(box_file), "--pieces", "4", "--voxels", "6", "--formats", "stl", "--no-render",
                 "--out", str(tmp_path / "o"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [p["id"] for p in summary["pieces"]] == [1, 2, 3, 4]
    assert sum(p["voxels"] for p in summary["pieces"]) == summary["grid"]["voxels"]


def test_formats_parse_all_and_reject_unknown() -> None:
    assert parse_formats("all")[:4] == ("stl", "step", "scad", "3mf")
    assert parse_formats("STL, step") == ("stl", "step")
    with pytest.raises(Exception, match="unknown format 'obj'"):
        parse_formats("stl,obj")


# Corpus runs: every watertight model at --size 120 --voxels 12, with 6 and 10 pieces. A model thinner than
# a cell must give its clear error instead of a puzzle; where no puzzle of that many pieces exists at this
# resolution, the run must say so with exit 3 and the reason.
CORPUS = shared_models("wt_")

#: (model, pieces) not reached yet (issue 2 stays open for them). Non-strict, so the day one of them starts
#: to pass it is reported as XPASS. At 12 voxels the grid (centred on the model) gives quadknot 316 voxels,
#: where the growth search gets to 6 pieces in a 120 s run (7 in 600 s); fertility 89, where the exact
#: solver finds 6 pieces in about 30 s but neither finds nor disproves 10 within its budget.
NOT_REACHED_YET = {("wt_genus1_quadknot.obj", 10), ("wt_genus4_fertility.off", 10)}

#: What a run must end with when no puzzle exists: the reason named in its one-line error. The Arduino lid
#: has only 2 pairs of voxels touching along x, so at most 3 pieces. The knight (58 voxels) has no puzzle
#: of 6 or more pieces with the key up: the exact solver proves 6 inside the run (about 100 deterministic
#: seconds, 55-65 s here), and test_partition_exact proves 7, which rules out 10 as well (its run cannot
#: say why within the time limit, only that 10 pieces were not cut).
NO_PUZZLE = {
    ("wt_thin_arduino_case_top_thingi65004.stl", 6): "at most 3 are possible",
    ("wt_thin_arduino_case_top_thingi65004.stl", 10): "at most 3 are possible",
    ("wt_organic_knight.off", 6): "exhaustive search proves that no 6-piece puzzle",
    ("wt_organic_knight.off", 10): "could not cut 10 pieces",
}
#: Runs whose expected end is a proof get more wall-clock time, so that a slower machine still reaches the
#: end of the proof (its work is fixed in deterministic seconds, not in wall-clock time).
TIME_LIMIT = {("wt_organic_knight.off", 6): "300"}


def _corpus_params():
    for model in CORPUS:
        for pieces in (6, 10):
            marks = []
            if (model.name, pieces) in NOT_REACHED_YET:
                marks.append(pytest.mark.xfail(reason=f"partitioner does not reach {pieces} pieces on "
                                                      f"{model.name} at 12 voxels yet", strict=False))
            yield pytest.param(model, pieces, id=f"{model.name}-{pieces}", marks=marks)


@pytest.mark.shared
@pytest.mark.parametrize("model, pieces", list(_corpus_params()))
def test_corpus_model_gives_a_verified_puzzle(tmp_path: Path, model: Path, pieces: int, capsys) -> None:
    out = tmp_path / "out"
    code = main(["make", str(model), "--size", "120", "--voxels", "12", "--pieces", str(pieces),
                 "--formats", "stl", "--no-render", "--out", str(out), "--quiet",
                 "--time-limit", TIME_LIMIT.get((model.name, pieces), "120")])
    err = capsys.readouterr().err
    assert not out.exists() or code == 0
    if code == 2 and "thinner than one voxel" in err:
        assert err.count("\n") == 1
        return
    if (model.name, pieces) in NO_PUZZLE:
        assert code == 3 and NO_PUZZLE[model.name, pieces] in err, err
        assert err.count("\n") == 1
        return
    assert code == 0, err
    capsys.readouterr()
    assert main(["verify", str(out)]) == 0


def test_pieces_have_no_enclosed_cavity_so_step_keeps_one_solid_each() -> None:
    """A hollow model: the voxelizer fills the cavity, so every piece's B-rep is one closed shell."""
    from interlock.core.load import prepare_mesh
    from interlock.core.partition import PartitionOptions, partition
    from interlock.core.voxelize import voxelize
    from interlock.solids.brep import piece_solid

    outer = trimesh.creation.box(extents=(30, 30, 30))
    inner = trimesh.creation.box(extents=(12, 12, 12))
    inner.invert()
    hollow = trimesh.util.concatenate([outer, inner])
    grid = voxelize(prepare_mesh(hollow, name="hollow").mesh, voxels=6)
    assert grid.count == 6 ** 3                      # the 2x2x2-cell cavity was filled
    puzzle = partition(grid, PartitionOptions(pieces=5, seed=0))
    for piece in range(1, puzzle.piece_count + 1):
        solid = piece_solid(puzzle.piece_voxels(piece), puzzle.pitch, 0.1, puzzle.origin)
        assert len(solid.shells()) == 1
