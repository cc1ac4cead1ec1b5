"""Bad input through ``interlock`` itself: each failure is one line on stderr with its exit code, and is found
before any output (or temporary) folder exists.

Every case runs ``interlock.cli.main([...])`` in-process and reads stderr and the exit status; meshes are
built in code (the real broken models of ../shared/models are used when present).
"""

from __future__ import annotations

import copy
import json
import os
import random
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import one_line, run_cli, shared_models

from interlock.cli import build_parser, main
from interlock.solids.erosion import eroded_volume

SMALL = ["--pieces", "3", "--voxels", "6", "--formats", "stl", "--no-render", "--time-limit", "30"]


run = run_cli



def leftovers(root: Path) -> list[str]:
    """Temporary output folders (``.NAME.partial-*`` / ``.NAME.old-*``) anywhere under ``root``."""
    return sorted(str(p) for p in root.rglob(".*") if ".partial-" in p.name or ".old-" in p.name)


def refused(capsys, tmp_path: Path, *argv) -> tuple[int, str]:
    """Run ``make ... --out tmp/out/result``; assert nothing was created; return (status, message)."""
    dest = tmp_path / "out" / "result"
    code, _, err = run(capsys, "make", *argv, "--out", dest)
    line = one_line(err)
    assert not (tmp_path / "out").exists(), "the output parent was created for a refused run"
    assert leftovers(tmp_path) == []
    return code, line


def write(mesh: trimesh.Trimesh, path: Path) -> Path:
    mesh.export(path)
    return path


def box(extents=(40.0, 30.0, 20.0), at=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation(at)
    return mesh


# ------------------------------------------------------------------------------------------ input files


def test_missing_file(capsys, tmp_path):
    code, line = refused(capsys, tmp_path, tmp_path / "missing.stl", *SMALL)
    assert code == 2
    assert line == f"interlock: error: missing.stl: file not found (check the path: {tmp_path / 'missing.stl'})"


def test_directory(capsys, tmp_path):
    (tmp_path / "models.stl").mkdir()
    code, line = refused(capsys, tmp_path, tmp_path / "models.stl", *SMALL)
    assert code == 2
    assert line == ("interlock: error: models.stl: is a directory, not a mesh file (give the path of one "
                    "model file)")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_named_pipe_is_not_read(capsys, tmp_path):
    os.mkfifo(tmp_path / "pipe.stl")  # reading it would block forever
    code, line = refused(capsys, tmp_path, tmp_path / "pipe.stl", *SMALL)
    assert code == 2
    assert line == ("interlock: error: pipe.stl: is not a regular file (a pipe or a device?); give the path of a "
                    "model file")


def test_nul_in_paths(capsys, tmp_path):
    code, line = refused(capsys, tmp_path, "bad\0name.stl", *SMALL)
    assert code == 2 and line.startswith("interlock: error: bad\\x00name.stl: file not found")  # NUL shown escaped
    code, _, err = run(capsys, "make", write(box(), tmp_path / "box.stl"), *SMALL, "--out", "out\0put")
    assert code == 4
    assert one_line(err).startswith("interlock: error: out\\x00put: cannot use this path as --out (")


def test_empty_file(capsys, tmp_path):
    (tmp_path / "empty.stl").write_bytes(b"")
    code, line = refused(capsys, tmp_path, tmp_path / "empty.stl", *SMALL)
    assert code == 2
    assert line == "interlock: error: empty.stl: file is empty (0 bytes); export the model again"


def test_unknown_extension(capsys, tmp_path):
    write(box(), tmp_path / "box.stl").rename(tmp_path / "box.xyz")
    code, line = refused(capsys, tmp_path, tmp_path / "box.xyz", *SMALL)
    assert code == 2
    assert line.startswith("interlock: error: box.xyz: unsupported file type ('.xyz'); use one of STL, OBJ")


@pytest.mark.parametrize("ext", [".stl", ".obj", ".ply", ".off"])
def test_random_bytes_with_a_mesh_extension(capsys, tmp_path, ext):
    data = random.Random(7).randbytes(3000)
    (tmp_path / f"noise{ext}").write_bytes(data)
    code, line = refused(capsys, tmp_path, tmp_path / f"noise{ext}", *SMALL)
    assert code == 2
    assert line.startswith(f"interlock: error: noise{ext}: ")
    if ext == ".stl":
        count = int.from_bytes(data[80:84], "little")
        assert line == (f"interlock: error: noise.stl: truncated or corrupt binary STL: the header announces "
                        f"{count} triangles ({84 + 50 * count} bytes) but the file has 3000 bytes; export the "
                        f"model again")
    else:
        assert ("cannot read the file as" in line or "no triangles found" in line), line
        assert line.endswith("export it again)")


def test_truncated_binary_stl(capsys, tmp_path):
    data = trimesh.exchange.stl.export_stl(box())
    assert len(data) == 84 + 50 * 12
    (tmp_path / "cut.stl").write_bytes(data[:351])
    code, line = refused(capsys, tmp_path, tmp_path / "cut.stl", *SMALL)
    assert code == 2
    assert line == ("interlock: error: cut.stl: truncated or corrupt binary STL: the header announces 12 triangles "
                    "(684 bytes) but the file has 351 bytes; export the model again")


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "NaN"])
def test_ascii_stl_with_non_finite_coordinates(capsys, tmp_path, value):
    text = trimesh.exchange.stl.export_stl_ascii(box())
    lines = text.splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.strip().startswith("vertex"))
    lines[first] = f"vertex {value} 0 0"
    (tmp_path / "bad.stl").write_text("\n".join(lines) + "\n")
    code, line = refused(capsys, tmp_path, tmp_path / "bad.stl", *SMALL)
    assert code == 2
    assert line == ("interlock: error: bad.stl: 1 vertex has NaN or infinite coordinates (export the model "
                    "again, or repair it in a mesh editor)")


def test_zero_volume_flat_mesh(capsys, tmp_path):
    square = trimesh.Trimesh([[0, 0, 0], [40, 0, 0], [40, 30, 0], [0, 30, 0]], [[0, 1, 2], [0, 2, 3]], process=False)
    code, line = refused(capsys, tmp_path, write(square, tmp_path / "flat.stl"), *SMALL)
    assert code == 2
    assert line == ("interlock: error: flat.stl: the mesh is flat (extents 40 x 30 x 0), so it encloses no "
                    "volume (give it thickness, e.g. with Blender's Solidify modifier)")


def test_open_surface(capsys, tmp_path):
    mesh = box()
    mesh.update_faces(np.arange(len(mesh.faces)) != 0)  # drop a triangle that is half of a 40 x 30 face
    code, line = refused(capsys, tmp_path, write(mesh, tmp_path / "open.stl"), *SMALL)
    assert code == 2
    assert line.startswith("interlock: error: open.stl: the mesh is not watertight: 3 open edges around 1 hole")


def test_model_thinner_than_one_voxel(capsys, tmp_path):
    slab = write(box((60.0, 60.0, 1.0)), tmp_path / "slab.stl")
    code, line = refused(capsys, tmp_path, slab, "--pieces", "3", "--voxels", "10", "--formats", "stl",
                         "--no-render")
    assert code == 2
    assert line == ("interlock: error: slab.stl: model is thinner than one voxel: 1 mm along z, under half the "
                    "pitch of 6 mm; use more --voxels")


def test_too_few_voxels_for_the_pieces(capsys, tmp_path):
    code, line = refused(capsys, tmp_path, write(box(), tmp_path / "box.stl"), "--pieces", "20", "--voxels", "4",
                         "--formats", "stl", "--no-render")
    assert code == 2
    # 40 x 30 x 20 mm at pitch 10: 4 x 3 x 2 = 24 cells, and 20 pieces need 40
    assert line == ("interlock: error: box.stl: 24 voxels are too few for 20 pieces (at least 40); use more "
                    "--voxels or fewer --pieces")


ORIGINAL_OPEN = {
    "nwt_box_not_manifold.obj": "the mesh is not watertight: 4 open edges around 1 hole",
    "nwt_open_bunny_scan.ply": "the mesh is not manifold: 150 edges are shared by more than two faces and 123 "
                               "open edges",
    "nwt_open_teapot.obj": "the mesh is not watertight: 160 open edges around 6 holes",
    "nwt_triangle_soup.stl": "the mesh is not watertight: 300 open edges around 100 holes",
    # closed but tiny (0.74 mm): its winding is repaired, then the clearance rule refuses it, naming --size
    "nwt_bad_winding_multibody.stl": "--clearance 0.1 mm is not below a quarter of the voxel pitch",
}
NWT = shared_models("nwt_")


@pytest.mark.shared
@pytest.mark.parametrize("model", NWT, ids=[p.name for p in NWT])
def test_real_broken_models(capsys, tmp_path, model):
    code, line = refused(capsys, tmp_path, model, *SMALL)
    assert code == 2
    assert line.startswith(f"interlock: error: {model.name}: {ORIGINAL_OPEN[model.name]}"), line


# ------------------------------------------------------------------------- repaired inputs still make


def make_json(capsys, tmp_path: Path, model: Path) -> dict:
    out = tmp_path / "made"
    code, stdout, err = run(capsys, "make", model, *SMALL, "--out", out, "--json")
    assert code == 0, err
    assert (out / "puzzle.json").is_file() and leftovers(tmp_path) == []
    return json.loads(stdout)


def test_inconsistent_winding_is_fixed(capsys, tmp_path):
    mesh = box()
    faces = mesh.faces.copy()
    faces[[4, 9]] = faces[[4, 9]][:, ::-1]
    mesh = trimesh.Trimesh(mesh.vertices, faces, process=False)
    summary = make_json(capsys, tmp_path, write(mesh, tmp_path / "wound.stl"))
    assert summary["input"]["repairs"] == ["fixed winding of 2 faces"]
    assert summary["input"]["volume"] == pytest.approx(40 * 30 * 20)


def test_inside_out_mesh_is_flipped(capsys, tmp_path):
    mesh = box()
    mesh.invert()
    summary = make_json(capsys, tmp_path, write(mesh, tmp_path / "inverted.stl"))
    assert summary["input"]["repairs"] == ["mesh was inside out (negative volume): flipped all its faces"]
    assert summary["input"]["volume"] == pytest.approx(40 * 30 * 20)


def test_several_bodies_apart_keep_the_largest(capsys, tmp_path):
    bodies = trimesh.util.concatenate([box(), box((10.0, 10.0, 10.0), at=(60.0, 0.0, 0.0))])
    summary = make_json(capsys, tmp_path, write(bodies, tmp_path / "two.stl"))
    assert summary["input"]["repairs"] == ["2 separate bodies: kept the largest (2.4e+04 mm^3), dropped 1 with 4% of "
                                                "the volume"]
    assert summary["input"]["extents_mm"] == [40.0, 30.0, 20.0]


def test_overlapping_bodies_are_united(capsys, tmp_path):
    bodies = trimesh.util.concatenate([box(), box((40.0, 30.0, 20.0), at=(20.0, 0.0, 0.0))])
    summary = make_json(capsys, tmp_path, write(bodies, tmp_path / "overlap.stl"))
    assert summary["input"]["repairs"] == ["2 overlapping bodies united"]
    assert summary["input"]["volume"] == pytest.approx(60 * 30 * 20, rel=1e-9)


# ---------------------------------------------------------------------------------------- absurd options


@pytest.fixture
def model(tmp_path) -> Path:
    return write(box(), tmp_path / "box.stl")


@pytest.mark.parametrize("argv, message", [
    (["--pieces", "1"], "--pieces 1: an interlocking puzzle needs at least 3 pieces"),
    (["--pieces", "10000"], "--pieces 10000 is above the limit of 2000"),
    (["--voxels", "0"], "--voxels 0 must be at least 1 (cells along the longest side)"),
    (["--voxels", "2000"], "--voxels 2000 is above the limit of 400 cells along the longest side"),
    (["--clearance", "-0.1"], "--clearance -0.1 must be a positive number of millimetres (0.05 to 0.15 is usual "
                              "for FDM)"),
    (["--clearance", "0"], "--clearance 0 must be a positive number of millimetres (0.05 to 0.15 is usual for FDM)"),
    (["--clearance", "nan"], "--clearance nan must be a positive number of millimetres (0.05 to 0.15 is usual "
                             "for FDM)"),
    (["--formats", "obj"], "--formats: unknown format 'obj'; use a comma list of stl, step, scad, 3mf, freecad, "
                           "fcstd, xmpuzzle, puzzlecad or 'all'"),
    (["--formats", ","], "--formats is empty; give a comma list such as stl,step,scad,3mf or 'all'"),
    (["--seed", "-1"], "--seed -1 must be 0 or more"),
    (["--time-limit", "nan"], "--time-limit nan must be a positive number of seconds"),
    (["--time-limit", "0"], "--time-limit 0 must be a positive number of seconds"),
    (["--plate", "nanx200"], "--plate nanx200 must be positive millimetres, e.g. 220x220"),
    (["--plate-margin", "150"], "--plate-margin 150 must be 0 or more and less than half the plate (default 8 mm)"),
    (["--key-direction", "up"], "--key-direction 'up': use one of +x -x +y -y +z -z"),
    (["--max-memory", "0"], "--max-memory 0 must be a positive number of megabytes"),
    (["--pitch", "2", "--clearance", "0.5"], "--clearance 0.5 mm is not below a quarter of --pitch 2 mm; use "
                                             "e.g. --pitch 4 (cells of 3 mm or more print well) or a --clearance "
                                             "below 0.5"),
    (["--up", "y"], "--up 'y': use one of +x -x +y -y +z -z (the model axis that points up)"),
    (["--size", "-3"], "--size -3 must be a positive number of millimetres"),
])
def test_absurd_options_are_refused_before_reading_the_model(capsys, tmp_path, argv, message):
    # the model does not exist: the option is refused before the file is even opened
    code, line = refused(capsys, tmp_path, tmp_path / "never-read.stl", *argv)
    assert code == 2
    assert line == f"interlock: error: {message}"


def test_argument_parse_errors_are_one_line(capsys, tmp_path, model):
    code, line = refused(capsys, tmp_path, model, "--pieces", "many")
    assert code == 2
    assert line == "interlock: error: argument --pieces/-k: invalid int value: 'many' (see --help)"


@pytest.mark.parametrize("fraction, refused_", [(0.5, True), (0.25, True), (0.24, False)])
def test_clearance_against_the_quarter_pitch_rule(capsys, tmp_path, model, fraction, refused_):
    pitch = 40.0 / 6  # 40 mm long side, --voxels 6
    clearance = round(pitch * fraction, 6) if fraction != 0.25 else pitch / 4 + 1e-9
    if refused_:
        code, line = refused(capsys, tmp_path, model, *SMALL, "--clearance", repr(clearance))
        assert code == 2
        assert line.startswith(f"interlock: error: box.stl: --clearance {clearance:g} mm is not below a quarter of "
                               f"the voxel pitch 6.667 mm: the model is only 40 mm long (units may not be mm); "
                               f"scale it with e.g. --size ")
    else:
        code, _, err = run(capsys, "make", model, *SMALL, "--clearance", repr(clearance), "--out", tmp_path / "o")
        assert code == 0, err
        assert json.loads((tmp_path / "o" / "puzzle.json").read_text())["clearance"] == clearance


@pytest.mark.parametrize("longest, voxels", [(3.0, 10), (1.0, 6), (0.05, 20)])
def test_following_the_clearance_hint_gives_printable_cells(capsys, tmp_path, longest, voxels):
    """A model in the wrong units is refused with a --size; at that size the cells print well and the
    clearance fits (the hint used to give 0.5 mm cells for a 3-unit torus)."""
    import re

    from interlock.advice import MIN_CELL_MM

    path = tmp_path / "tiny.stl"
    trimesh.creation.box(extents=[longest, longest / 2, longest / 3]).export(path)
    code, line = refused(capsys, tmp_path, path, "--voxels", str(voxels))
    assert code == 2
    size = float(re.search(r"--size (\d+)", line).group(1))
    assert size % 10 == 0
    assert size / voxels >= MIN_CELL_MM
    assert size / voxels / 4 > 0.1


# ------------------------------------------------------------------------------------------------ verify


@pytest.fixture(scope="module")
def puzzle_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("made")
    write(box(), root / "box.stl")
    assert main(["make", str(root / "box.stl"), "--pieces", "5", "--voxels", "8", "--formats", "stl",
                 "--no-render", "--quiet", "--out", str(root / "puzzle")]) == 0
    return root / "puzzle"


def edited(puzzle_dir: Path, tmp_path: Path, change=None, text: str | bytes | None = None) -> Path:
    """A copy of the puzzle folder whose puzzle.json is changed by ``change(doc)`` or replaced by ``text``."""
    folder = tmp_path / "edited"
    shutil.copytree(puzzle_dir, folder)
    if change is not None:
        doc = json.loads((folder / "puzzle.json").read_text())
        change(doc)
        text = json.dumps(doc)
    if text is not None:
        data = text if isinstance(text, bytes) else text.encode()
        (folder / "puzzle.json").write_bytes(data)
    return folder


def test_verify_accepts_what_make_wrote(capsys, puzzle_dir):
    code, out, err = run(capsys, "verify", puzzle_dir)
    assert code == 0 and err == ""
    assert "FAIL" not in out
    assert "ok   volumes: the recorded volumes of all 5 pieces match their voxels at clearance 0.1 mm" in out


def test_verify_malformed_json(capsys, tmp_path, puzzle_dir):
    text = (puzzle_dir / "puzzle.json").read_text()
    folder = edited(puzzle_dir, tmp_path, text=text[: len(text) // 2])
    code, out, err = run(capsys, "verify", folder)
    assert code == 2 and out == ""
    line = one_line(err)
    assert line.startswith(f"interlock: error: {folder / 'puzzle.json'}: line ")
    assert line.endswith("(not valid JSON)")


def test_verify_binary_garbage(capsys, tmp_path, puzzle_dir):
    folder = edited(puzzle_dir, tmp_path, text=b"\x89PNG\r\n\x1a\n\xff\xfe")
    code, _, err = run(capsys, "verify", folder)
    assert code == 2
    assert one_line(err) == (f"interlock: error: {folder / 'puzzle.json'}: not UTF-8 text (byte 0); "
                             f"expected a JSON document")


def test_verify_empty_puzzle_json(capsys, tmp_path, puzzle_dir):
    folder = edited(puzzle_dir, tmp_path, text="")
    code, _, err = run(capsys, "verify", folder)
    assert code == 2
    assert one_line(err) == f"interlock: error: {folder / 'puzzle.json'}: file is empty (0 bytes); make the puzzle again"


def test_verify_newer_version(capsys, tmp_path, puzzle_dir):
    folder = edited(puzzle_dir, tmp_path, change=lambda d: d.update(version=2))
    code, _, err = run(capsys, "verify", folder)
    assert code == 2
    assert one_line(err) == (f"interlock: error: {folder / 'puzzle.json'}: version 2 is newer than this interlock "
                             f"understands (1); upgrade interlock")


def _move_voxel(doc: dict) -> None:
    """Move the last voxel of piece 2 to piece 3 (both keep a valid-looking voxel list)."""
    voxel = doc["pieces"][1]["voxels"].pop()
    doc["pieces"][2]["voxels"].append(voxel)


def test_verify_voxel_moved_to_another_piece(capsys, tmp_path, puzzle_dir):
    doc = json.loads((puzzle_dir / "puzzle.json").read_text())
    folder = edited(puzzle_dir, tmp_path, change=_move_voxel)
    code, out, err = run(capsys, "verify", folder)
    assert code == 1
    cells = np.array(doc["pieces"][1]["voxels"][:-1])
    expected = eroded_volume(cells, doc["grid"]["pitch"], doc["clearance"])
    failure = (f"volumes: piece 2: its {len(cells)} voxels give {expected:.9g} mm^3 at clearance 0.1 mm, but "
               f"puzzle.json records {doc['pieces'][1]['volume']:.9g} mm^3 (were its voxels edited?)")
    assert f"FAIL {failure}" in out.splitlines()
    line = one_line(err)
    assert line.startswith("interlock: verify: ") and f"checks failed for {folder}; first: " in line


def test_verify_disassembly_steps_swapped(capsys, tmp_path, puzzle_dir):
    def swap(doc):
        steps = doc["disassembly"]
        steps[1], steps[2] = steps[2], steps[1]

    folder = edited(puzzle_dir, tmp_path, change=swap)
    code, out, err = run(capsys, "verify", folder)
    assert code == 1
    third = json.loads((puzzle_dir / "puzzle.json").read_text())["disassembly"][2]
    # piece 3 cannot leave before piece 2: in the original, piece 2 was the only movable piece at that stage
    fails = [ln for ln in out.splitlines() if ln.startswith("FAIL disassembly: ")]
    assert len(fails) == 1
    assert fails[0].startswith(f"FAIL disassembly: stage 2 (4 pieces left): piece 3 sliding {third['direction']} "
                               f"hits piece ")
    assert one_line(err).startswith("interlock: verify: ")


def test_verify_key_step_swapped(capsys, tmp_path, puzzle_dir):
    def swap(doc):
        steps = doc["disassembly"]
        steps[0], steps[1] = steps[1], steps[0]

    folder = edited(puzzle_dir, tmp_path, change=swap)
    code, _, err = run(capsys, "verify", folder)
    assert code == 2
    assert one_line(err) == (f"interlock: error: {folder / 'puzzle.json'}: key: 1 is not the piece of the first "
                             f"disassembly step (2)")


def test_verify_voxel_in_two_pieces(capsys, tmp_path, puzzle_dir):
    folder = edited(puzzle_dir, tmp_path,
                    change=lambda d: d["pieces"][0]["voxels"].append(copy.copy(d["pieces"][1]["voxels"][0])))
    code, _, err = run(capsys, "verify", folder)
    assert code == 2
    assert "is also in piece" in one_line(err)


def test_verify_missing_piece_mesh(capsys, tmp_path, puzzle_dir):
    folder = edited(puzzle_dir, tmp_path)
    (folder / "pieces" / "piece-02.stl").unlink()
    code, out, err = run(capsys, "verify", folder)
    assert code == 1
    assert "FAIL meshes: piece 2 (pieces/piece-02.stl): file not found" in out.splitlines()
    assert one_line(err) == (f"interlock: verify: 1 of 11 checks failed for {folder}; first: meshes: piece 2 "
                             f"(pieces/piece-02.stl): file not found")


@pytest.mark.parametrize("command", ["verify", "render", "view"])
def test_folder_commands_on_a_missing_folder(capsys, tmp_path, command):
    code, out, err = run(capsys, command, tmp_path / "nowhere")
    assert code == 2 and out == ""
    assert one_line(err) == (f"interlock: error: {tmp_path / 'nowhere'}: no such folder (give a folder written by "
                             f"'interlock make')")


@pytest.mark.parametrize("command", ["verify", "render", "view"])
def test_folder_commands_on_an_empty_folder(capsys, tmp_path, command):
    (tmp_path / "empty").mkdir()
    code, out, err = run(capsys, command, tmp_path / "empty")
    assert code == 2 and out == ""
    assert one_line(err) == (f"interlock: error: {tmp_path / 'empty'}: no puzzle.json here (give a folder written "
                             f"by 'interlock make')")
    assert list((tmp_path / "empty").iterdir()) == []


@pytest.mark.parametrize("command", ["render", "view"])
def test_drawing_commands_on_a_malformed_puzzle(capsys, tmp_path, puzzle_dir, command):
    folder = edited(puzzle_dir, tmp_path, text='{"format": "interlock-puzzle"\n')
    code, out, err = run(capsys, command, folder)
    assert code == 2 and out == ""
    assert one_line(err) == (f"interlock: error: {folder / 'puzzle.json'}: line 2, column 1: Expecting ',' "
                             f"delimiter (not valid JSON)")


@pytest.mark.parametrize("command", ["render", "view"])
def test_drawing_commands_without_the_piece_meshes(capsys, tmp_path, puzzle_dir, command):
    folder = edited(puzzle_dir, tmp_path)
    shutil.rmtree(folder / "pieces")
    code, out, err = run(capsys, command, folder)
    assert code == 2 and out == ""
    assert one_line(err) == (f"interlock: error: {folder}: piece 1's mesh pieces/piece-01.stl is missing; make the "
                             f"puzzle again")
    assert sorted(os.listdir(folder)) == ["puzzle.json", "report.md"]


def test_bench_out_is_a_file(capsys, tmp_path):
    (tmp_path / "results").write_text("not a folder")
    code, _, err = run(capsys, "bench", "--quick", "--out", tmp_path / "results")
    assert code == 4
    assert one_line(err) == f"interlock: error: {tmp_path / 'results'}: exists and is not a folder; choose another --out"


# -------------------------------------------------------------------------------------------------- help


def test_no_command_prints_help_and_exits_2(capsys):
    code, out, err = run(capsys)
    assert code == 2
    assert out.startswith("usage: interlock") and "example:" in out
    assert one_line(err) == "interlock: error: no command given; choose one of make, verify, render, view, bench"


def test_every_help_text_has_an_example():
    parser = build_parser()
    assert "example:\n  interlock make" in parser.format_help()
    sub = next(a for a in parser._actions if a.dest == "command")  # argparse keeps subparsers here
    assert sorted(sub.choices) == ["bench", "coupon", "make", "render", "verify", "view"]
    for name, command in sub.choices.items():
        assert f"example:\n  interlock {name}" in command.format_help(), name


def test_max_memory_option_is_documented():
    make = next(a for a in build_parser()._actions if a.dest == "command").choices["make"]
    text = " ".join(make.format_help().split())
    assert "--max-memory MB" in text and "exit 3" in text


def test_debug_shows_the_traceback(capsys, tmp_path):
    """--debug prints the traceback, then the usual line, and keeps the documented exit status."""
    assert main(["make", str(tmp_path / "missing.stl"), "--debug"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and err.splitlines()[-1].startswith("interlock: error: missing.stl: file not found")


# -------------------------------------------------------------------------------------------------- help


def test_every_command_says_what_it_does_and_what_its_arguments_are(capsys):
    import argparse

    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(commands.choices) == {"make", "verify", "render", "view", "bench", "coupon"}
    for name, sub in commands.choices.items():
        assert sub.description and len(sub.description) > 40, name
        for action in sub._actions:
            assert action.help and action.help != argparse.SUPPRESS or action.dest == "debug", (name, action.dest)
        code, out, _ = run(capsys, name, "--help")
        assert code == 0 and sub.description.split()[0] in out


def test_help_lists_the_values_of_up_and_key_direction_and_explains_beta(capsys):
    code, out, _ = run(capsys, "make", "--help")
    text = " ".join(out.split())
    assert code == 0
    for flag in ("--up", "--key-direction"):
        assert f"{flag} {{+x,-x,+y,-y,+z,-z}}" in text
    assert "+x -x +y -y +z -z" in text
    assert "near the outside of what is left" in text and "sharpness" not in text
    assert "--repair" in text and "MeshFix" in text


# ------------------------------------------------------------------------------------------ --repair, --up


@pytest.mark.shared
def test_repair_turns_the_open_bunny_scan_into_a_verified_puzzle(capsys, tmp_path):
    from conftest import shared_model

    scan = shared_model("nwt_open_bunny_scan.ply")
    code, line = refused(capsys, tmp_path, scan, "--size", "120")
    assert code == 2 and "not manifold" in line and "use --repair to repair it with MeshFix" in line
    out = tmp_path / "bunny"
    code, stdout, err = run(capsys, "make", scan, "--repair", "--size", "120", "--voxels", "12", "--pieces", "6",
                            "--no-render", "--formats", "stl", "--out", out, "--json")
    assert code == 0, err
    summary = json.loads(stdout)
    repair = summary["input"]["repair"]
    assert repair["repaired"] and repair["holes_closed"] >= 1 and repair["non_manifold_edges"] == 150
    assert repair["area_added_mm2"] != 0 and repair["volume_after_mm3"] > 0
    assert summary["input"]["repairs"][0].startswith("MeshFix repair: closed ")
    assert all(check["ok"] for check in summary["verification"])
    assert run(capsys, "verify", out)[0] == 0


@pytest.mark.shared
def test_repair_of_a_triangle_soup_ends_with_exit_2_and_the_reason(capsys, tmp_path):
    from conftest import shared_model

    code, line = refused(capsys, tmp_path, shared_model("nwt_triangle_soup.stl"), "--repair")
    assert code == 2
    assert line == ("interlock: error: nwt_triangle_soup.stl: --repair could not turn the surface into one closed "
                    "solid (MeshFix kept 1 of 100 triangles: the file is loose triangles rather than a surface "
                    "around a volume); model it as a closed solid in a mesh editor")


@pytest.mark.shared
def test_up_y_stands_the_cow_on_its_feet(capsys, tmp_path):
    """spot the cow is modelled y-up: with --up +y --size 100 the grid's z extent is the cow's height."""
    from conftest import shared_model

    path = shared_model("wt_organic_spot_cow.obj")
    raw = trimesh.load(path, force="mesh")
    height = 100.0 * raw.extents[1] / raw.extents.max()
    code, stdout, err = run(capsys, "make", path, "--up", "+y", "--size", "100", "--no-render", "--formats", "stl",
                            "--out", tmp_path / "cow", "--json")
    assert code == 0, err
    summary = json.loads(stdout)
    assert summary["input"]["up"] == "+y"
    assert summary["input"]["extents_mm"][2] == pytest.approx(height, abs=1e-3)
    grid = summary["grid"]
    assert abs(grid["shape"][2] * grid["pitch"] - height) < grid["pitch"]  # z extent of the grid = its height


def test_help_loads_no_geometry_library():
    """``interlock --help`` (and every subcommand's) builds the parser without numpy, trimesh, manifold3d,
    OCP, VTK or OR-Tools: they load in the stages that use them (the coupon subcommand used to pull in
    trimesh; the option defaults used to pull in numpy through the plate and direction tables)."""
    import subprocess
    import sys

    code = ("import sys\nfrom interlock.cli import build_parser\nbuild_parser()\n"
            "heavy = [m for m in ('numpy', 'trimesh', 'manifold3d', 'OCP', 'build123d', 'vtk', 'pyvista', 'ortools', 'scipy')"
            " if m in sys.modules]\nassert not heavy, heavy\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
