"""The Python API: make computes in memory, Result.write writes as the CLI does, verify and load read back."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

import interlock
from interlock.cli import main
from interlock.errors import BadInputError, InterlockError, OutputError, UnreachableError


@pytest.fixture
def box_stl(tmp_path: Path) -> Path:
    path = tmp_path / "model" / "block.stl"
    path.parent.mkdir()
    trimesh.creation.box(extents=(30.0, 20.0, 12.0)).export(path)
    return path


def _files(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*"))


def test_make_writes_nothing_and_write_gives_the_cli_bytes(tmp_path: Path, box_stl: Path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    before = _files(tmp_path)
    result = interlock.make(box_stl, pieces=4, voxels=8, seed=3)
    assert _files(tmp_path) == before  # nothing written anywhere (no outputs/ either)
    assert isinstance(result.puzzle, interlock.Puzzle) and result.puzzle.piece_count == 4
    assert result.checks and all(check.ok for check in result.checks)
    assert result.summary["pieces"][0]["id"] == 1 and result.summary["out_dir"] is None

    written = result.write(tmp_path / "api", formats="stl,step,scad,3mf,freecad", render=False)
    assert written == tmp_path / "api" and result.summary["out_dir"] == str(tmp_path / "api")
    assert main(["make", str(box_stl), "--pieces", "4", "--voxels", "8", "--seed", "3", "--no-render",
                 "--out", str(tmp_path / "cli"), "--quiet"]) == 0
    capsys.readouterr()
    assert _files(tmp_path / "api") == _files(tmp_path / "cli")
    for name in ("puzzle.json", "puzzle.scad", "puzzle_freecad.py", "pieces/piece-01.stl", "plate-1.3mf"):
        assert (tmp_path / "api" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes(), name


def test_jobs_reach_the_partition_search_from_the_cli_and_the_api(tmp_path: Path, box_stl: Path, monkeypatch,
                                                                   capsys):
    from interlock.core import partition as voxel_partition
    from interlock.core import smooth_partition

    seen: list[tuple[str, int | None]] = []

    def spy(module, name):
        real = module.partition

        def partition(grid, options, progress=None):
            seen.append((name, options.jobs))
            return real(grid, options, progress)
        monkeypatch.setattr(module, "partition", partition)

    spy(voxel_partition, "voxel")
    spy(smooth_partition, "smooth")
    assert main(["make", str(box_stl), "--pieces", "4", "--voxels", "8", "--jobs", "1", "--no-render",
                 "--formats", "stl", "--out", str(tmp_path / "cli"), "--quiet"]) == 0
    capsys.readouterr()
    one = interlock.make(box_stl, pieces=4, voxels=8, jobs=1)
    every = interlock.make(box_stl, pieces=4, voxels=8)
    interlock.make(box_stl, pieces=4, voxels=8, surface="smooth", jobs=2)
    assert seen[:3] == [("voxel", 1), ("voxel", 1), ("voxel", None)]
    assert set(seen[3:]) == {("smooth", 2)}
    assert np.array_equal(one.puzzle.labels, every.puzzle.labels)
    with pytest.raises(BadInputError, match="jobs"):
        interlock.make(box_stl, pieces=4, voxels=8, jobs=0)


def test_make_takes_an_in_memory_mesh_and_verify_and_load_read_it_back(tmp_path: Path):
    mesh = trimesh.creation.box(extents=(24.0, 16.0, 16.0))
    result = interlock.make(mesh, pieces=4, voxels=6)
    result.write(tmp_path / "out", formats=("stl",), render=False)
    report = interlock.verify(tmp_path / "out")
    assert report.ok and not report.failed
    assert {check.name for check in report.checks} >= {"partition", "disassembly", "interlocking", "volumes"}
    puzzle = interlock.load(tmp_path / "out")
    assert np.array_equal(puzzle.labels, result.puzzle.labels)
    assert puzzle.disassembly == result.puzzle.disassembly


def test_bad_options_raise_value_errors_that_name_the_parameter():
    with pytest.raises(ValueError, match=r"^pieces=1: an interlocking puzzle needs at least 3 pieces$") as info:
        interlock.make(pieces=1)
    assert isinstance(info.value, BadInputError) and isinstance(info.value, InterlockError)
    with pytest.raises(BadInputError, match=r"^key_direction='up': use one of"):
        interlock.make(key_direction="up")
    with pytest.raises(BadInputError, match="model must be a file path or a trimesh.Trimesh"):
        interlock.make(model=42)


def test_the_cli_shows_the_same_message_with_flags(capsys):
    assert main(["make", "--pieces", "1"]) == 2
    assert capsys.readouterr().err == "interlock: error: --pieces 1: an interlocking puzzle needs at least 3 pieces\n"


def test_write_refuses_an_existing_folder_with_an_os_error(tmp_path: Path):
    result = interlock.make(trimesh.creation.box(extents=(20.0, 20.0, 20.0)), pieces=3, voxels=4)
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "notes.txt").write_text("mine")
    with pytest.raises(OSError, match="already exists; use force=True to replace it or choose another folder") as info:
        result.write(tmp_path / "taken", render=False)
    assert isinstance(info.value, OutputError)
    with pytest.raises(OutputError, match="is not an interlock output folder"):
        result.write(tmp_path / "taken", render=False, force=True)
    assert os.listdir(tmp_path / "taken") == ["notes.txt"]
    assert not [p for p in os.listdir(tmp_path) if "partial" in p]


def test_an_unreachable_puzzle_is_its_own_error():
    with pytest.raises(UnreachableError) as info:
        interlock.make(trimesh.creation.box(extents=(40.0, 40.0, 4.0)), pieces=12, voxels=10)
    assert not isinstance(info.value, ValueError) and info.value.exit_code == 3
