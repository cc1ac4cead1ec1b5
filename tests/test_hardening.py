"""Hostile conditions: full or read-only destinations, Ctrl-C and SIGTERM mid-run, memory and time limits,
odd path names, and fuzzed mesh and puzzle.json files.

Signals and resource limits act on a whole process, so those cases run ``.venv/bin/interlock`` as a
subprocess; the rest call ``interlock.cli.main([...])`` in-process.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from conftest import one_line, run_cli
from interlock.cli import main
from interlock.errors import BadInputError, UnreachableError
from interlock.core.load import load_mesh
from interlock.pipeline import time_limit
from interlock.puzzle_file import read_puzzle_json

INTERLOCK = Path(sys.executable).parent / "interlock"
FAST = ["--formats", "stl", "--no-render", "--quiet"]


run = run_cli



def leftovers(root: Path) -> list[str]:
    return sorted(p.name for p in root.rglob(".*") if ".partial-" in p.name or ".old-" in p.name)


def box_file(folder: Path, name: str = "box.stl") -> Path:
    path = folder / name
    trimesh.creation.box(extents=(40.0, 30.0, 20.0)).export(path)
    return path


_EARLIER: list[Path] = []


def earlier_output(folder: Path) -> bytes:
    """A real earlier run's folder (made once per session, then copied); returns its puzzle.json bytes."""
    if not _EARLIER:
        import tempfile

        root = Path(tempfile.mkdtemp(prefix="interlock-earlier-"))
        assert main(["make", str(box_file(root)), "--pieces", "3", "--voxels", "6", *FAST,
                     "--out", str(root / "earlier")]) == 0
        _EARLIER.append(root / "earlier")
    shutil.copytree(_EARLIER[0], folder)
    return (folder / "puzzle.json").read_bytes()


def cli(*argv, **kwargs) -> subprocess.Popen:
    if not INTERLOCK.exists():
        pytest.skip(f"{INTERLOCK} is not installed (pip install -e .)")
    return subprocess.Popen([str(INTERLOCK), *map(str, argv)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **kwargs)


# ------------------------------------------------------------------------------------------- output folder


def test_output_folder_is_not_private(capsys, tmp_path):
    """The temporary folder is made with mkdtemp (mode 0700); the finished folder follows the umask."""
    code, _, err = run(capsys, "make", box_file(tmp_path), "--pieces", "3", "--voxels", "6", *FAST,
                       "--out", tmp_path / "o")
    assert code == 0, err
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "o").stat().st_mode & 0o777 == 0o777 & ~umask


@pytest.mark.parametrize("case", ["not a puzzle folder", "a file", "the current folder", "holds the model"])
def test_force_never_replaces_what_is_not_an_output(capsys, tmp_path, monkeypatch, case):
    model = box_file(tmp_path)
    if case == "not a puzzle folder":
        dest = tmp_path / "photos"
        dest.mkdir()
        (dest / "holiday.jpg").write_bytes(b"precious")
        message = f"{dest}: is not an interlock output folder (no puzzle.json), so --force will not replace it"
    elif case == "a file":
        dest = tmp_path / "notes.txt"
        dest.write_text("precious")
        message = f"{dest}: exists and is not a folder; choose another --out"
    elif case == "the current folder":
        dest = Path(".")
        (tmp_path / "puzzle.json").write_text("{}")
        monkeypatch.chdir(tmp_path)
        message = ".: is the current folder or holds it, so it cannot be replaced"
    else:
        dest = tmp_path
        (tmp_path / "puzzle.json").write_text("{}")
        message = f"{tmp_path}: holds the input model box.stl, so it cannot be replaced"
    before = sorted(p.name for p in tmp_path.rglob("*"))
    code, _, err = run(capsys, "make", model, "--pieces", "3", "--voxels", "6", *FAST, "--out", dest, "--force")
    assert code == 4
    assert one_line(err).startswith(f"interlock: error: {message}")
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_out_below_a_file(capsys, tmp_path):
    (tmp_path / "file").write_text("x")
    code, _, err = run(capsys, "make", box_file(tmp_path), *FAST, "--out", tmp_path / "file" / "o")
    assert code == 4
    assert one_line(err) == (f"interlock: error: {tmp_path / 'file'}: is not a folder, so {tmp_path / 'file' / 'o'} "
                             f"cannot be created; choose another --out")


def test_disk_full_while_writing_cleans_up(capsys, tmp_path, monkeypatch):
    """A writer that fails with ENOSPC halfway: exit 4, the earlier output intact, no temporary folder."""
    import interlock.export.stl as export_stl

    def full_disk(meshes, out_dir):
        (Path(out_dir) / "pieces").mkdir()
        (Path(out_dir) / "pieces" / "piece-01.stl").write_bytes(b"half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(Path(out_dir) / "pieces" / "piece-02.stl"))

    monkeypatch.setattr(export_stl, "write_piece_stls", full_disk)
    dest = tmp_path / "out"
    before = earlier_output(dest)
    code, _, err = run(capsys, "make", box_file(tmp_path), "--pieces", "3", "--voxels", "6", *FAST,
                       "--out", dest, "--force")
    assert code == 4
    assert one_line(err) == (f"interlock: error: {dest}: cannot write the output: No space left on device; free "
                             f"some disk space or choose another --out")
    assert (dest / "puzzle.json").read_bytes() == before and sorted(os.listdir(dest)) == ["pieces", "puzzle.json"]
    assert leftovers(tmp_path) == []


def _mount_tmpfs(where: Path, size: str) -> None:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    where.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")


@pytest.fixture
def tiny_disk(tmp_path):
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, "1m")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], check=False)


def test_really_full_disk(capsys, tmp_path, tiny_disk):
    dest = tiny_disk / "out"
    before = earlier_output(dest)
    filler = tiny_disk / "filler"
    handle = os.open(filler, os.O_WRONLY | os.O_CREAT)  # fill the 1 MB disk, then free 16 kB: not enough
    try:
        while True:
            os.write(handle, b"\0" * 4096)
    except OSError as exc:
        assert exc.errno == errno.ENOSPC
    finally:
        os.close(handle)
    os.truncate(filler, filler.stat().st_size - 16384)
    code, _, err = run(capsys, "make", box_file(tmp_path), "--pieces", "6", "--voxels", "10", *FAST,
                       "--out", dest, "--force")
    assert code == 4
    line = one_line(err)
    assert "No space left on device" in line and line.endswith("free some disk space or choose another --out")
    assert str(dest) in line and ".partial-" not in line
    assert (dest / "puzzle.json").read_bytes() == before and sorted(os.listdir(dest)) == ["pieces", "puzzle.json"]
    assert sorted(os.listdir(tiny_disk)) == ["filler", "out"]


def test_read_only_destination(capsys, tmp_path):
    disk = tmp_path / "disk"
    dest = disk / "out"
    if os.geteuid() == 0:
        _mount_tmpfs(disk, "1m")
        before = earlier_output(dest)
        subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True)
        why = "read-only file system"
    else:
        disk.mkdir()
        before = earlier_output(dest)
        disk.chmod(0o555)
        why = "permission denied"
    try:
        code, _, err = run(capsys, "make", box_file(tmp_path), "--pieces", "3", "--voxels", "6", *FAST,
                           "--out", dest, "--force")
        assert code == 4
        assert one_line(err) == (f"interlock: error: {disk}: cannot create {dest} here ({why}); choose "
                                 f"another --out")
        assert (dest / "puzzle.json").read_bytes() == before
        assert sorted(os.listdir(disk)) == ["out"]
    finally:
        if os.geteuid() == 0:
            subprocess.run(["umount", "-l", str(disk)], check=False)
        else:
            disk.chmod(0o755)


# ------------------------------------------------------------------------------------------------ signals


def _wait_for(predicate, process: subprocess.Popen, what: str, timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if process.poll() is not None:
            pytest.fail(f"interlock ended (status {process.returncode}) before {what}: {process.stderr.read()}")
        if time.monotonic() > end:
            process.kill()
            pytest.fail(f"gave up waiting for {what}")
        time.sleep(0.02)


def test_ctrl_c_while_writing_leaves_nothing_behind(tmp_path):
    dest = tmp_path / "out"
    before = earlier_output(dest)
    # 12 pieces in STEP and the other CAD formats take seconds to write: the signal lands mid-write
    process = cli("make", "--pieces", "12", "--voxels", "16", "--no-render", "--quiet", "--out", dest, "--force",
                  cwd=tmp_path)
    _wait_for(lambda: any(".out.partial-" in p for p in os.listdir(tmp_path)), process, "the temporary folder")
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 130
    assert one_line(err) == "interlock: interrupted; no partial output was left behind"
    assert sorted(os.listdir(tmp_path)) == ["out"]
    assert (dest / "puzzle.json").read_bytes() == before


def _handles_sigterm(pid: int) -> bool:
    """Whether the process has installed its SIGTERM handler (SigCgt bit), i.e. reached cli.main."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = int(next(ln.split()[1] for ln in status.splitlines() if ln.startswith("SigCgt:")), 16)
    return bool(mask >> (signal.SIGTERM - 1) & 1)


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc to see the signal handler")
@pytest.mark.parametrize("delay", [0.0, 1.0, 2.5])
def test_sigterm_is_an_interrupt(tmp_path, delay):
    """At any moment (while importing, voxelizing or searching) SIGTERM ends the run like Ctrl-C.

    With 0 s it lands during the imports, where trimesh's ``except BaseException`` used to swallow it.
    """
    process = cli("make", "--pieces", "300", "--voxels", "30", "--time-limit", "600", *FAST,
                  "--out", tmp_path / "out", cwd=tmp_path)
    _wait_for(lambda: _handles_sigterm(process.pid), process, "the SIGTERM handler")
    time.sleep(delay)
    process.send_signal(signal.SIGTERM)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 130
    assert one_line(err) == "interlock: interrupted; no partial output was left behind"
    assert os.listdir(tmp_path) == []


# --------------------------------------------------------------------------------------- resource limits


def test_time_limit_between_pieces(capsys, tmp_path):
    code, _, err = run(capsys, "make", "--pieces", "200", "--voxels", "20", "--time-limit", "1", *FAST,
                       "--out", tmp_path / "o")
    assert code == 3
    line = one_line(err)
    assert line.startswith("interlock: error: could not cut 200 pieces within --time-limit 1 s (best: ")
    assert line.endswith("use more --voxels, fewer --pieces or a longer --time-limit")
    assert os.listdir(tmp_path) == []


def test_time_limit_inside_one_huge_piece(capsys, tmp_path):
    """400k voxels: the first piece alone takes minutes; the pipeline's alarm stops it at 1.1 x limit + 1 s."""
    code, _, err = run(capsys, "make", "--pieces", "3", "--voxels", "100", "--time-limit", "1", *FAST,
                       "--out", tmp_path / "o")
    assert code == 3
    line = one_line(err)  # the partitioner's own message, or the alarm's when the first piece overruns
    assert line.startswith("interlock: error: could not cut 3 pieces within --time-limit 1 s (") and "404700" in line
    assert os.listdir(tmp_path) == []


def test_time_limit_context_manager():
    with pytest.raises(UnreachableError, match="too slow"):
        with time_limit(0.05, lambda: UnreachableError("too slow")):
            while True:
                pass
    with time_limit(60, lambda: UnreachableError("never")):
        pass
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)  # nothing left armed


def test_max_memory_turns_allocation_failure_into_exit_3(tmp_path):
    """6.3 million voxels need far more than 300 MB: numpy's allocation fails under RLIMIT_AS."""
    process = cli("make", "--voxels", "250", "--size", "300", "--pieces", "3", "--max-memory", "300",
                  "--time-limit", "60", *FAST, "--out", tmp_path / "o", cwd=tmp_path)
    out, err = process.communicate(timeout=300)
    assert process.returncode == 3
    assert one_line(err) == ("interlock: error: out of memory: the run needed more than --max-memory 300 MB; use "
                             "fewer --voxels (or a larger --pitch) or a larger --max-memory")
    assert os.listdir(tmp_path) == []


def test_max_memory_leaves_a_normal_run_alone(tmp_path):
    process = cli("make", "--pieces", "4", "--voxels", "8", "--max-memory", "500", *FAST, "--out", tmp_path / "o",
                  cwd=tmp_path)
    out, err = process.communicate(timeout=300)
    assert process.returncode == 0, err
    assert read_puzzle_json(tmp_path / "o" / "puzzle.json").puzzle.piece_count == 4


def test_memory_error_while_reading_is_not_called_bad_input(capsys, tmp_path, monkeypatch):
    """The loader turns parse failures into BadInputError (exit 2); running out of memory must stay exit 3."""
    def no_memory(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(trimesh, "load", no_memory)
    with pytest.raises(MemoryError):
        load_mesh(box_file(tmp_path))
    code, _, err = run(capsys, "make", tmp_path / "box.stl", *FAST, "--out", tmp_path / "o")
    assert code == 3
    assert one_line(err) == ("interlock: error: out of memory; use fewer --voxels (or a larger --pitch), or free "
                             "some memory")
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_huge_mesh_makes_a_puzzle_within_memory(tmp_path):
    sphere = trimesh.creation.uv_sphere(radius=30.0, count=[708, 708])
    assert len(sphere.faces) == 1_999_392
    sphere.export(tmp_path / "huge.stl")
    del sphere
    process = cli("make", tmp_path / "huge.stl", "--pieces", "4", "--voxels", "12", "--max-memory", "3000",
                  "--formats", "stl", "--no-render", "--json", "--out", tmp_path / "o", cwd=tmp_path)
    out, err = process.communicate(timeout=900)
    assert process.returncode == 0, err
    summary = json.loads(out)
    assert summary["input"]["triangles"] == 1_999_392 and summary["input"]["repairs"] == []
    pitch = summary["grid"]["pitch"]
    assert pitch == pytest.approx(5.0, rel=1e-4)
    assert summary["grid"]["voxels"] == pytest.approx(summary["input"]["volume"] / pitch**3, rel=0.02)


# -------------------------------------------------------------------------------------------- path names


def test_spaces_and_non_ascii_names(capsys, tmp_path):
    folder = tmp_path / "mes modèles 3D"
    folder.mkdir()
    model = box_file(folder, "tête de lapin ü.stl")
    dest = tmp_path / "sortie finale" / "puzzle ✓ ñ"
    code, _, err = run(capsys, "make", model, "--pieces", "3", "--voxels", "6", *FAST, "--out", dest)
    assert code == 0, err
    record = read_puzzle_json(dest / "puzzle.json")
    assert record.source["file"] == "tête de lapin ü.stl"
    assert run(capsys, "verify", dest)[0] == 0


@pytest.mark.skipif(sys.platform != "linux", reason="needs a file system that takes any bytes as names")
def test_file_name_that_is_not_utf8(capsys, tmp_path, monkeypatch):
    raw = os.path.join(os.fsencode(tmp_path), b"lapin\xff.stl")
    with open(raw, "wb") as handle:
        handle.write(trimesh.exchange.stl.export_stl(trimesh.creation.box(extents=(40.0, 30.0, 20.0))))
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, "make", os.fsdecode(raw), "--pieces", "3", "--voxels", "6", *FAST)
    assert code == 0, err
    made = tmp_path / "outputs" / "lapin\ufffd"  # the undecodable byte becomes U+FFFD in the default name
    assert read_puzzle_json(made / "puzzle.json").source["file"] == "lapin\ufffd.stl"


# ---------------------------------------------------------------------------------------------- fuzzing

#: CI smoke size; a long run by hand: INTERLOCK_FUZZ_EXAMPLES=5000 pytest tests/test_hardening.py -k fuzz
FUZZ = settings(max_examples=int(os.environ.get("INTERLOCK_FUZZ_EXAMPLES", "60")), deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
_SPHERE = trimesh.creation.icosphere(subdivisions=1, radius=5.0)
SEEDS: dict[str, tuple[str, bytes]] = {
    "stl": ("stl", trimesh.exchange.stl.export_stl(_SPHERE)),
    "stl_ascii": ("stl", trimesh.exchange.stl.export_stl_ascii(_SPHERE).encode()),
    "obj": ("obj", _SPHERE.export(file_type="obj").encode()),
    "ply": ("ply", _SPHERE.export(file_type="ply", encoding="ascii")),
    "ply_binary": ("ply", _SPHERE.export(file_type="ply", encoding="binary")),
    "off": ("off", _SPHERE.export(file_type="off").encode()),
}
TOKENS = [b"nan", b"inf", b"-1", b"0", b"4294967296", b"1e308", b"\x00", b"\n", b" ", b"facet normal", b"vertex",
          b"f ", b"v ", b"element vertex 1000000000", b"element face 99999999", b"endsolid", b"solid", b"OFF",
          b"ply", b"end_header", b"format binary_big_endian 1.0", b"property list uchar int vertex_indices"]

edits = st.lists(st.tuples(st.integers(0, 1 << 20), st.sampled_from(["byte", "cut", "insert", "truncate", "copy",
                                                                     "token"]),
                           st.integers(0, 255), st.sampled_from(TOKENS)), min_size=1, max_size=6)


def mutate(data: bytes, changes) -> bytes:
    b = bytearray(data)
    for where, op, value, token in changes:
        if not b:
            b = bytearray(b"x")
        i = where % len(b)
        if op == "byte":
            b[i] = value
        elif op == "cut":
            del b[i:i + 1 + value % 64]
        elif op == "insert":
            b[i:i] = token
        elif op == "truncate":
            del b[i:]
        elif op == "copy":
            j = (where * 7 + value) % len(b)
            b[i:i] = b[j:j + 1 + value]
        else:
            b[i:i + 1 + value % 12] = token
    return bytes(b)


def load_or_refuse(path: Path) -> None:
    """load_mesh either gives a closed volume or refuses with one BadInputError line naming the file."""
    try:
        loaded = load_mesh(path)
    except BadInputError as err:
        text = str(err)
        assert "\n" not in text and text.startswith(f"{path.name}: "), text
        event("refused: " + text[len(path.name) + 2:][:28])
    else:
        assert loaded.mesh.is_volume and loaded.mesh.volume > 0
        event("loaded")


@FUZZ
@given(kind=st.sampled_from(sorted(SEEDS)), changes=edits)
def test_fuzz_mutated_mesh_files(tmp_path, kind, changes):
    ext, data = SEEDS[kind]
    path = tmp_path / f"fuzz.{ext}"
    path.write_bytes(mutate(data, changes))
    load_or_refuse(path)


@FUZZ
@given(ext=st.sampled_from(["stl", "obj", "ply", "off"]), data=st.binary(max_size=3000))
def test_fuzz_random_bytes_as_mesh_files(tmp_path, ext, data):
    path = tmp_path / f"noise.{ext}"
    path.write_bytes(data)
    load_or_refuse(path)


def test_fuzz_seeds_are_valid_meshes(tmp_path):
    """The unmutated seeds load as the sphere: mutations start from files that work."""
    for kind, (ext, data) in SEEDS.items():
        (tmp_path / f"{kind}.{ext}").write_bytes(data)
        loaded = load_mesh(tmp_path / f"{kind}.{ext}")
        assert loaded.mesh.volume == pytest.approx(_SPHERE.volume, rel=1e-6), kind


# puzzle.json: tests/test_puzzle_file.py fuzzes random JSON values, edited documents and edited text through
# read_puzzle_json. Added here: raw bytes, and edits that keep a real puzzle's file readable (moved voxels,
# reordered or redirected steps) through the whole ``interlock verify``, mesh checks included.


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fuzzed")
    box_file(root)
    assert main(["make", str(root / "box.stl"), "--pieces", "5", "--voxels", "8", *FAST,
                 "--out", str(root / "puzzle")]) == 0
    return root / "puzzle"


def verify_text(capsys, folder: Path, data: bytes) -> int:
    (folder / "puzzle.json").write_bytes(data)
    code, out, err = run(capsys, "verify", folder)
    assert code in (0, 1, 2), (code, err)
    if code:
        one_line(err)
    else:
        assert err == "" and "FAIL" not in out
    return code


@pytest.fixture(scope="module")
def scratch(made, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("scratch") / "puzzle"
    shutil.copytree(made, folder)
    return folder


@FUZZ
@given(data=st.binary(max_size=400))
def test_fuzz_verify_on_raw_bytes(capsys, scratch, data):
    assert verify_text(capsys, scratch, data) == 2


_DIRECTIONS = ["+x", "-x", "+y", "-y", "+z", "-z"]
doc_edits = st.lists(st.one_of(
    st.tuples(st.just("move"), st.integers(0, 4), st.integers(0, 4), st.integers(0, 10**6)),
    st.tuples(st.just("swap"), st.integers(0, 3), st.integers(0, 3), st.just(0)),
    st.tuples(st.just("turn"), st.integers(0, 3), st.integers(0, 5), st.just(0)),
    st.tuples(st.just("shift"), st.integers(0, 4), st.integers(0, 2), st.integers(-1, 1)),
), min_size=1, max_size=4)


def apply_edits(doc: dict, changes) -> None:
    """Edits a person might make by hand; directions stay consistent between pieces and steps."""
    pieces, steps = doc["pieces"], doc["disassembly"]
    for op, a, b, c in changes:
        if op == "move" and a != b and len(pieces[a]["voxels"]) > 1:
            pieces[b]["voxels"].append(pieces[a]["voxels"].pop(c % len(pieces[a]["voxels"])))
        elif op == "swap":
            steps[a], steps[b] = steps[b], steps[a]
        elif op == "turn":
            steps[a]["direction"] = _DIRECTIONS[b]
        elif op == "shift":
            voxel = pieces[a]["voxels"][0]
            voxel[b] = max(0, voxel[b] + c)
    doc["key"] = steps[0]["piece"]
    direction = {s["piece"]: s["direction"] for s in steps}
    for piece in pieces:
        piece["direction"] = direction.get(piece["id"])


@FUZZ
@given(changes=doc_edits)
def test_fuzz_verify_on_hand_edited_puzzles(capsys, made, scratch, changes):
    doc = json.loads((made / "puzzle.json").read_text())
    apply_edits(doc, changes)
    original = json.loads((made / "puzzle.json").read_text())
    code = verify_text(capsys, scratch, json.dumps(doc).encode())
    event(f"exit {code}")
    if doc == original:
        assert code == 0
    elif [len(p["voxels"]) for p in doc["pieces"]] != [len(p["voxels"]) for p in original["pieces"]]:
        # a voxel moved between pieces shrinks one piece's eroded solid, so its volume no longer matches
        assert code in (1, 2)
