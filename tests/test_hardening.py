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
from conftest import one_line, run_cli
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from interlock.cli import main
from interlock.core.load import load_mesh
from interlock.errors import BadInputError, UnreachableError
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
        import atexit
        import tempfile

        root = Path(tempfile.mkdtemp(prefix="interlock-earlier-"))
        atexit.register(shutil.rmtree, root, True)
        assert main(["make", str(box_file(root)), "--pieces", "3", "--voxels", "6", *FAST,
                     "--out", str(root / "earlier")]) == 0
        _EARLIER.append(root / "earlier")
    shutil.copytree(_EARLIER[0], folder)
    return (folder / "puzzle.json").read_bytes()


def _default_interrupts() -> None:
    """In the child: the interrupt signals at their defaults, whatever the suite inherited (a suite started
    in the background or under nohup has SIGINT or SIGHUP ignored, and interlock keeps an ignored signal
    ignored, as a program started under nohup should)."""
    for number in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(number, signal.SIG_DFL)


def cli(*argv, **kwargs) -> subprocess.Popen:
    if not INTERLOCK.exists():
        pytest.skip(f"{INTERLOCK} is not installed (pip install -e .)")
    return subprocess.Popen([str(INTERLOCK), *map(str, argv)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=_default_interrupts, **kwargs)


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

    dest = tmp_path / "out"
    before = earlier_output(dest)
    monkeypatch.setattr(export_stl, "write_piece_stls", full_disk)
    code, _, err = run(capsys, "make", box_file(tmp_path), "--pieces", "3", "--voxels", "6", *FAST,
                       "--out", dest, "--force")
    assert code == 4
    assert one_line(err) == (f"interlock: error: {dest}: cannot write the output: No space left on device; free "
                             f"some disk space or choose another --out")
    assert (dest / "puzzle.json").read_bytes() == before and sorted(os.listdir(dest)) == sorted(os.listdir(_EARLIER[0]))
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
    assert (dest / "puzzle.json").read_bytes() == before and sorted(os.listdir(dest)) == sorted(os.listdir(_EARLIER[0]))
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


# ============================================================================ issue 17: round 2 of hardening

SMALL = ["--pieces", "3", "--voxels", "6"]


def _dead_pid() -> int:
    """The pid of a process that has ended (waited for, so it no longer exists)."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def _just_before_the_swap(monkeypatch, action) -> None:
    """Run ``action()`` right before the output folder is swapped in (report.md is the last file written)."""
    import interlock.show.report as report

    original = report.write_report

    def hooked(summary, out_dir):
        path = original(summary, out_dir)
        action()
        return path

    monkeypatch.setattr(report, "write_report", hooked)


# --- 1: races at the destination


def test_a_folder_created_during_the_run_is_never_replaced(capsys, tmp_path, monkeypatch):
    dest = tmp_path / "race"

    def user_makes_it():
        dest.mkdir()
        (dest / "notes.txt").write_text("precious")

    _just_before_the_swap(monkeypatch, user_makes_it)
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, "--out", dest)
    assert code == 4
    assert one_line(err).startswith(f"interlock: error: {dest}: was created by someone else while this run was working")
    assert (dest / "notes.txt").read_text() == "precious" and os.listdir(dest) == ["notes.txt"]
    assert leftovers(tmp_path) == []


def test_an_empty_folder_created_during_the_run_is_not_taken_either(capsys, tmp_path, monkeypatch):
    """os.rename would silently replace an empty folder; the swap must not."""
    dest = tmp_path / "race"
    _just_before_the_swap(monkeypatch, dest.mkdir)
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, "--out", dest)
    assert code == 4 and os.listdir(dest) == [] and leftovers(tmp_path) == []


def test_two_runs_at_one_destination_the_loser_exits_4(capsys, tmp_path, monkeypatch):
    """The other run finishes first (its result is swapped in while this one writes): this one loses."""
    dest = tmp_path / "race"
    other = tmp_path / "other"
    earlier_output(other)
    _just_before_the_swap(monkeypatch, lambda: os.rename(other, dest))
    theirs = (other / "puzzle.json").read_bytes()
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, "--seed", "2", "--out", dest)
    assert code == 4 and "was created by someone else" in one_line(err)
    assert (dest / "puzzle.json").read_bytes() == theirs
    assert read_puzzle_json(dest / "puzzle.json").puzzle.seed == 0  # the other run's result, intact
    assert leftovers(tmp_path) == []


def test_force_never_replaces_a_folder_swapped_in_during_the_run(capsys, tmp_path, monkeypatch):
    dest = tmp_path / "out"
    earlier_output(dest)

    def swap():
        shutil.rmtree(dest)
        dest.mkdir()
        (dest / "notes.txt").write_text("precious")

    _just_before_the_swap(monkeypatch, swap)
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, "--out", dest, "--force")
    assert code == 4 and "--force did not replace it" in one_line(err)
    assert os.listdir(dest) == ["notes.txt"] and leftovers(tmp_path) == []


def test_rename_noreplace_without_renameat2(tmp_path, monkeypatch):
    """The fallback (an empty folder claimed with mkdir) refuses an existing target as well."""
    import interlock.safe_paths as safe_paths

    monkeypatch.setattr(safe_paths, "_renameat2", lambda: None)
    source = tmp_path / "new"
    source.mkdir()
    (source / "a").write_text("new")
    taken = tmp_path / "taken"
    taken.mkdir()
    with pytest.raises(FileExistsError):
        safe_paths.rename_noreplace(source, taken)
    assert os.listdir(taken) == [] and (source / "a").exists()
    safe_paths.rename_noreplace(source, tmp_path / "free")
    assert (tmp_path / "free" / "a").read_text() == "new" and not source.exists()


def test_two_real_runs_at_once_keep_one_result(tmp_path):
    """Two processes racing for one --out: exactly one wins, the other exits 4, nothing else is left."""
    model = box_file(tmp_path)
    runs = [cli("make", model, *SMALL, *FAST, "--seed", str(seed), "--out", tmp_path / "race", cwd=tmp_path)
            for seed in (1, 2)]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in runs]
    codes = sorted(code for code, _ in results)
    assert codes in ([0, 4], [4, 0]), results
    loser = next(err for code, err in results if code == 4)
    assert "already exists" in loser or "was created by someone else" in loser
    assert read_puzzle_json(tmp_path / "race" / "puzzle.json").puzzle.seed in (1, 2)
    assert leftovers(tmp_path) == []


# --- 5: --force replaces only an earlier interlock output


@pytest.mark.parametrize("content", ["{}", "not json at all", "valid puzzle and a user's file"])
def test_force_refuses_a_foreign_folder_with_a_puzzle_json(capsys, tmp_path, content):
    dest = tmp_path / "foreign"
    if content == "valid puzzle and a user's file":
        earlier_output(dest)
        (dest / "notes.txt").write_text("precious")
    else:
        dest.mkdir()
        (dest / "puzzle.json").write_text(content)
        (dest / "holiday.jpg").write_bytes(b"precious")
    before = {p.relative_to(dest): p.read_bytes() for p in dest.rglob("*") if p.is_file()}
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, "--out", dest, "--force")
    assert code == 4
    assert one_line(err).startswith(f"interlock: error: {dest}: is not an interlock output folder (")
    assert {p.relative_to(dest): p.read_bytes() for p in dest.rglob("*") if p.is_file()} == before


def test_force_replaces_an_earlier_output(capsys, tmp_path):
    dest = tmp_path / "out"
    earlier_output(dest)
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, "--seed", "3", "--out", dest, "--force")
    assert code == 0, err
    assert read_puzzle_json(dest / "puzzle.json").puzzle.seed == 3 and leftovers(tmp_path) == []


# --- 3: nothing read or written through a link that leaves the folder


@pytest.fixture(scope="module")
def small_output(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("small")
    assert main(["make", str(box_file(root)), *SMALL, *FAST, "--out", str(root / "puzzle")]) == 0
    return root / "puzzle"


def _copy(small_output: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "puzzle"
    shutil.copytree(small_output, folder)
    return folder


def test_render_replaces_a_picture_link_instead_of_writing_through_it(capsys, tmp_path, small_output):
    folder = _copy(small_output, tmp_path)
    outside = tmp_path / "precious.png"
    outside.write_bytes(b"precious")
    (folder / "assembled.png").symlink_to(outside)
    code, out, err = run(capsys, "render", folder)
    assert code == 0, err
    assert outside.read_bytes() == b"precious"
    assert not (folder / "assembled.png").is_symlink() and (folder / "assembled.png").stat().st_size > 1000
    assert [p.name for p in folder.iterdir() if p.name.startswith(".")] == []


@pytest.mark.parametrize("where", ["absolute", "dotdot", "link"])
def test_render_never_draws_a_source_outside_the_folder(capsys, tmp_path, small_output, where):
    folder = _copy(small_output, tmp_path)
    outside = box_file(tmp_path, "outside.stl")
    doc = json.loads((folder / "puzzle.json").read_text())
    if where == "absolute":
        doc["source"]["file"] = str(outside)
    elif where == "dotdot":
        doc["source"]["file"] = "../outside.stl"
    else:
        (folder / "model.stl").symlink_to(outside)
        doc["source"]["file"] = "model.stl"
    (folder / "puzzle.json").write_text(json.dumps(doc))
    code, _, err = run(capsys, "render", folder)
    assert code == 2 and "the source model (source.file)" in one_line(err)
    assert not (folder / "assembled.png").exists()


def test_view_never_creates_a_file_through_a_dangling_link(capsys, tmp_path, small_output, monkeypatch):
    import interlock.show.viewer as viewer

    monkeypatch.setattr(viewer, "_gui_browser", lambda: None)
    folder = _copy(small_output, tmp_path)
    target = tmp_path / "elsewhere.html"
    (folder / "viewer.html").symlink_to(target)
    code, out, err = run(capsys, "view", folder)
    assert code == 0, err
    assert not target.exists() and (folder / "viewer.html").is_file() and not (folder / "viewer.html").is_symlink()


@pytest.mark.parametrize("what", ["piece", "pieces folder"])
def test_verify_does_not_follow_links_out_of_the_folder(capsys, tmp_path, small_output, what):
    folder = _copy(small_output, tmp_path)
    if what == "piece":
        shutil.copy(folder / "pieces" / "piece-01.stl", tmp_path / "elsewhere.stl")
        (folder / "pieces" / "piece-01.stl").unlink()
        (folder / "pieces" / "piece-01.stl").symlink_to(tmp_path / "elsewhere.stl")
    else:
        shutil.move(folder / "pieces", tmp_path / "elsewhere")
        (folder / "pieces").symlink_to(tmp_path / "elsewhere")
    code, out, err = run(capsys, "verify", folder)
    assert code == 1
    assert "FAIL meshes: piece 1 (pieces/piece-01.stl): the path leaves the puzzle folder" in out


def test_verify_refuses_a_puzzle_json_link_out_of_the_folder(capsys, tmp_path, small_output):
    folder = _copy(small_output, tmp_path)
    shutil.move(folder / "puzzle.json", tmp_path / "elsewhere.json")
    (folder / "puzzle.json").symlink_to(tmp_path / "elsewhere.json")
    code, _, err = run(capsys, "verify", folder)
    assert code == 2 and "link to a file outside the folder" in one_line(err)


# --- 4: verify compares each piece mesh with the solid its voxels define


@pytest.fixture(scope="module")
def chiral_output(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("chiral")
    assert main(["make", *["--pieces", "6", "--voxels", "10"], *FAST, "--out", str(root / "puzzle")]) == 0
    return root / "puzzle"


@pytest.mark.parametrize("tamper", ["mirrored", "turned 180", "box of equal volume"])
def test_verify_catches_a_substituted_piece(capsys, tmp_path, chiral_output, tamper):
    folder = tmp_path / "puzzle"
    shutil.copytree(chiral_output, folder)
    doc = json.loads((folder / "puzzle.json").read_text())
    # the piece that changes most under the tampering (a symmetric piece would be its own mirror image)
    path = folder / "pieces" / "piece-03.stl"
    mesh = trimesh.load(path)
    centre = mesh.bounds.mean(axis=0)
    if tamper == "mirrored":
        mesh.apply_transform(trimesh.transformations.reflection_matrix(centre, [1, 0, 0]))
    elif tamper == "turned 180":
        mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi, [0, 0, 1], centre))
    else:
        volume = float(doc["pieces"][2]["volume"])
        extents = mesh.extents * (volume / float(np.prod(mesh.extents))) ** (1 / 3)
        mesh = trimesh.creation.box(extents=extents)
        mesh.apply_translation(centre)
    mesh.export(path)
    code, out, _ = run(capsys, "verify", folder)
    assert code == 1
    line = next(ln for ln in out.splitlines() if "piece 3 " in ln and ln.startswith("FAIL meshes"))
    assert "its shape differs from the piece its" in line or "volume" in line


def test_verify_passes_an_untouched_output_with_gaps(capsys, chiral_output):
    code, out, _ = run(capsys, "verify", chiral_output)
    assert code == 0, out
    assert "ok   gaps: all " in out and out.count("the shape its voxels define") == 6


# --- 6: zip bombs


def _with_declared_size(data: bytes, size: int) -> bytes:
    """A zip whose central directory declares ``size`` unpacked bytes for every member."""
    out = bytearray(data)
    start = 0
    while (start := out.find(b"PK\x01\x02", start)) != -1:
        out[start + 24:start + 28] = size.to_bytes(4, "little")
        start += 4
    return bytes(out)


def test_3mf_declaring_gigabytes_is_refused_at_once(capsys, tmp_path):
    path = tmp_path / "bomb.3mf"
    trimesh.creation.box(extents=(40.0, 30.0, 20.0)).export(path)
    path.write_bytes(_with_declared_size(path.read_bytes(), 3 << 30))
    code, _, err = run(capsys, "make", path, *SMALL, *FAST, "--out", tmp_path / "o")
    assert code == 2 and "a zip bomb?" in one_line(err) and not (tmp_path / "o").exists()


def test_a_real_3mf_still_loads(tmp_path):
    path = tmp_path / "box.3mf"
    trimesh.creation.box(extents=(40.0, 30.0, 20.0)).export(path)
    assert abs(load_mesh(path).mesh.volume - 24000.0) < 1e-6


def test_glb_declaring_gigabytes_is_refused(tmp_path):
    import struct

    doc = json.dumps({"asset": {"version": "2.0"}, "buffers": [{"byteLength": 12}],
                      "accessors": [{"count": 1 << 30, "type": "VEC3", "componentType": 5126}]}).encode()
    doc += b" " * (-len(doc) % 4)
    data = b"glTF" + struct.pack("<II", 2, 20 + len(doc)) + struct.pack("<II", len(doc), 0x4E4F534A) + doc
    (tmp_path / "bomb.glb").write_bytes(data)
    with pytest.raises(BadInputError, match="declare 12.0 GiB"):
        load_mesh(tmp_path / "bomb.glb")


# --- 7: side files


def test_gltf_with_a_fifo_buffer_does_not_hang(tmp_path):
    trimesh.creation.box(extents=(40.0, 30.0, 20.0)).export(tmp_path / "box.gltf")
    doc = json.loads((tmp_path / "box.gltf").read_text())
    for buffer in doc["buffers"]:
        (tmp_path / buffer["uri"]).unlink()
        os.mkfifo(tmp_path / buffer["uri"])
    process = cli("make", tmp_path / "box.gltf", *SMALL, *FAST, "--out", tmp_path / "o", cwd=tmp_path)
    out, err = process.communicate(timeout=120)  # a deadline for a hang, not a synchronisation
    assert process.returncode == 2 and "not a regular file" in one_line(err)


def test_gltf_buffer_outside_the_models_folder_is_not_read(tmp_path):
    (tmp_path / "model").mkdir()
    trimesh.creation.box(extents=(40.0, 30.0, 20.0)).export(tmp_path / "model" / "box.gltf")
    doc = json.loads((tmp_path / "model" / "box.gltf").read_text())
    for buffer in doc["buffers"]:
        os.rename(tmp_path / "model" / buffer["uri"], tmp_path / buffer["uri"])
        buffer["uri"] = "../" + buffer["uri"]
    (tmp_path / "model" / "box.gltf").write_text(json.dumps(doc))
    with pytest.raises(BadInputError, match="leaves the folder"):
        load_mesh(tmp_path / "model" / "box.gltf")


def test_obj_with_a_fifo_material_library_does_not_hang(tmp_path):
    trimesh.creation.box(extents=(40.0, 30.0, 20.0)).export(tmp_path / "box.obj")
    text = (tmp_path / "box.obj").read_text()
    (tmp_path / "box.obj").write_text("mtllib box.mtl\nusemtl a\n" + text)
    os.mkfifo(tmp_path / "box.mtl")
    process = cli("make", tmp_path / "box.obj", *SMALL, *FAST, "--out", tmp_path / "o", cwd=tmp_path)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 0, err  # the material is skipped; the shape is all that matters
    assert (tmp_path / "o" / "puzzle.json").is_file()


# --- 2: --max-memory with pictures


def test_pictures_crashing_under_a_memory_cap_exit_3(capsys, tmp_path, monkeypatch):
    """VTK crashes (SIGSEGV, abort) when an allocation fails under RLIMIT_AS: the pictures are drawn in a
    child process, whose crash ends the run with exit 3 and nothing left behind."""
    import interlock.pipeline as pipeline
    import interlock.show.render as render

    monkeypatch.setattr(pipeline, "memory_capped", lambda: True)
    monkeypatch.setattr(render, "render_all", lambda *a, **k: os.abort())
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, "--formats", "stl", "--quiet",
                       "--out", tmp_path / "o")
    assert code == 3
    assert one_line(err) == ("interlock: error: out of memory: drawing the pictures crashed (SIGABRT) under the memory "
                             "limit (--max-memory); use --no-render or a larger --max-memory")
    assert sorted(os.listdir(tmp_path)) == ["box.stl"]


def test_pictures_in_the_child_are_written(capsys, tmp_path, monkeypatch):
    import interlock.pipeline as pipeline

    monkeypatch.setattr(pipeline, "memory_capped", lambda: True)
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, "--formats", "stl", "--quiet",
                       "--out", tmp_path / "o")
    assert code == 0, err
    assert {"assembled.png", "viewer.html"} <= set(os.listdir(tmp_path / "o"))
    assert "assembled.png" in (tmp_path / "o" / "report.md").read_text()


def test_max_memory_with_pictures_is_exit_0_or_3(tmp_path):
    process = cli("make", "--pieces", "4", "--voxels", "8", "--quiet", "--max-memory", "300", "--out",
                  tmp_path / "o", cwd=tmp_path)
    out, err = process.communicate(timeout=300)
    assert process.returncode in (0, 3), err
    if process.returncode == 3:
        assert one_line(err).startswith("interlock: error: out of memory") and os.listdir(tmp_path) == []


def test_max_memory_beyond_any_address_space(capsys, tmp_path):
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, "--max-memory", "1e15",
                       "--out", tmp_path / "o")
    assert code == 2 and "more memory than this system can address" in one_line(err)


# --- 8: interrupts that a library turns into another error, or swallows


def _interrupted_stl_writer(monkeypatch, then):
    import interlock.export.stl as export_stl

    def writer(meshes, out_dir):
        try:
            signal.raise_signal(signal.SIGTERM)  # handled by main(): KeyboardInterrupt right here
        except KeyboardInterrupt:
            then()
        return {}

    monkeypatch.setattr(export_stl, "write_piece_stls", writer)


def test_interrupt_turned_into_import_error_is_130(capsys, tmp_path, monkeypatch):
    def as_import_error():
        raise ImportError("initialization failed")

    _interrupted_stl_writer(monkeypatch, as_import_error)
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, "--out", tmp_path / "o")
    assert code == 130 and one_line(err) == "interlock: interrupted; no partial output was left behind"
    assert sorted(os.listdir(tmp_path)) == ["box.stl"]


def test_swallowed_interrupt_is_130_and_writes_nothing(capsys, tmp_path, monkeypatch):
    _interrupted_stl_writer(monkeypatch, lambda: None)
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, "--out", tmp_path / "o")
    assert code == 130 and sorted(os.listdir(tmp_path)) == ["box.stl"]


# --- 9: bad input is exit 2


def test_render_and_view_of_a_garbage_piece_are_bad_input(capsys, tmp_path, small_output, monkeypatch):
    import interlock.show.viewer as viewer

    monkeypatch.setattr(viewer, "_gui_browser", lambda: None)
    folder = _copy(small_output, tmp_path)
    (folder / "pieces" / "piece-02.stl").write_bytes(b"\x00garbage" * 40)
    code, _, err = run(capsys, "render", folder)
    assert code == 2 and "piece 2's mesh" in one_line(err)
    code, _, err = run(capsys, "view", folder)
    assert code == 2 and "piece 2's mesh" in one_line(err)


def test_render_with_a_step_source_is_bad_input(capsys, tmp_path, small_output):
    folder = _copy(small_output, tmp_path)
    (folder / "model.step").write_text("ISO-10303-21;\n")
    doc = json.loads((folder / "puzzle.json").read_text())
    doc["source"]["file"] = "model.step"
    (folder / "puzzle.json").write_text(json.dumps(doc))
    code, _, err = run(capsys, "render", folder)
    assert code == 2 and "is not a mesh type interlock reads" in one_line(err)


@pytest.mark.parametrize("flag", [["--size", "1e300"], ["--pitch", "1e-300"], ["--pitch", "1e-300", "--clearance",
                                                                                "1e-302"]])
def test_absurd_lengths_are_one_line(capsys, tmp_path, flag):
    code, _, err = run(capsys, "make", box_file(tmp_path), *flag, *FAST, "--out", tmp_path / "o")
    assert code == 2 and len(one_line(err)) < 300


# --- 10: leftovers of killed runs, SIGHUP


def test_stale_partials_of_dead_runs_are_cleared(capsys, tmp_path):
    dead = _dead_pid()
    stale = tmp_path / f".out.partial-{dead}-abcd"
    stale.mkdir()
    (stale / "puzzle.json").write_text("{}")
    alive = tmp_path / f".out.partial-{os.getppid()}-live"  # a running process: left alone
    alive.mkdir()
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, "--out", tmp_path / "out")
    assert code == 0, err
    assert not stale.exists() and alive.exists()


def test_old_folder_of_a_run_killed_between_its_renames_is_restored(capsys, tmp_path):
    old = tmp_path / f".out.old-{_dead_pid()}"
    earlier_output(old)
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, "--out", tmp_path / "other")
    assert code == 0, err
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, "--out", tmp_path / "out")
    assert code == 4 and "already exists" in one_line(err)  # restored first: the user's copy is back
    assert (tmp_path / "out" / "puzzle.json").is_file() and not old.exists()


def test_force_onto_a_symlinked_out_is_refused(capsys, tmp_path):
    real = tmp_path / "real"
    earlier_output(real)
    (tmp_path / "link").symlink_to(real)
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, "--out", tmp_path / "link", "--force")
    assert code == 4 and "is a symbolic link" in one_line(err)
    assert (tmp_path / "link").is_symlink() and leftovers(tmp_path) == []


def _handles(pid: int, number: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = int(next(ln.split()[1] for ln in status.splitlines() if ln.startswith("SigCgt:")), 16)
    return bool(mask >> (number - 1) & 1)


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc to see the signal handler")
def test_sighup_is_an_interrupt(tmp_path):
    process = cli("make", "--pieces", "300", "--voxels", "30", "--time-limit", "600", *FAST,
                  "--out", tmp_path / "out", cwd=tmp_path)
    _wait_for(lambda: _handles(process.pid, signal.SIGHUP), process, "the SIGHUP handler")
    process.send_signal(signal.SIGHUP)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 130
    assert one_line(err) == "interlock: interrupted; no partial output was left behind"
    assert os.listdir(tmp_path) == []


# --- 11: messages


def test_symlink_loop_is_called_a_loop(tmp_path):
    (tmp_path / "a.stl").symlink_to(tmp_path / "b.stl")
    (tmp_path / "b.stl").symlink_to(tmp_path / "a.stl")
    with pytest.raises(BadInputError, match="loop of symbolic links"):
        load_mesh(tmp_path / "a.stl")


def test_huge_sparse_file_is_refused_by_its_size(tmp_path):
    path = tmp_path / "huge.stl"
    with open(path, "wb") as handle:
        handle.truncate(40 * 10**9)
    with pytest.raises(BadInputError, match="above the 1.0 GiB limit for a model"):
        load_mesh(path)


@pytest.mark.parametrize("size", [1e12, 1e-9])
def test_extreme_model_sizes_keep_their_shape_and_size_fixes_them(capsys, tmp_path, size):
    path = tmp_path / "box.stl"
    trimesh.creation.box(extents=(size, 0.8 * size, 0.6 * size)).export(path)
    loaded = load_mesh(path)
    assert np.allclose(loaded.mesh.extents, (size, 0.8 * size, 0.6 * size), rtol=1e-6)
    code, _, err = run(capsys, "make", path, "--size", "60", *SMALL, *FAST, "--out", tmp_path / "o")
    assert code == 0, err


def test_already_exists_is_reported_before_loading(capsys, tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "broken.stl").write_bytes(b"not a mesh")
    code, _, err = run(capsys, "make", tmp_path / "broken.stl", *FAST, "--out", tmp_path / "out")
    assert code == 4 and "already exists" in one_line(err)


def test_empty_formats_is_refused(capsys, tmp_path):
    code, _, err = run(capsys, "make", box_file(tmp_path), "--formats", "", "--out", tmp_path / "o")
    assert code == 2 and "--formats is empty" in one_line(err)


def test_escape_codes_in_names_are_not_echoed(capsys, tmp_path):
    code, _, err = run(capsys, "make", tmp_path / "evil\x1b[2J\x1b]0;pwned\x07.stl", *FAST, "--out", tmp_path / "o")
    assert code == 2 and "\x1b" not in err and "\x07" not in err and "\\x1b[2J" in one_line(err)


def test_debug_keeps_the_exit_codes(capsys, tmp_path):
    code, _, err = run(capsys, "--debug", "make", tmp_path / "missing.stl", *FAST, "--out", tmp_path / "o")
    assert code == 2 and "Traceback" in err and err.rstrip().endswith("(check the path: " f"{tmp_path / 'missing.stl'})")


# --- 12: names are escaped in every text output


@pytest.mark.parametrize("name", ["<img src=x onerror=alert(1)>", "two\nlines", "back`tick` and # heading"])
def test_names_are_escaped_in_report_md(capsys, tmp_path, name):
    path = box_file(tmp_path, name + ".stl")
    code, out, err = run(capsys, "make", path, *SMALL, "--formats", "stl,scad,freecad", "--no-render", "--quiet",
                         "--out", tmp_path / "o")
    assert code == 0, err
    report = (tmp_path / "o" / "report.md").read_text()
    assert "<img" not in report and "\ntwo" not in report.replace("\ntwo\\", "") and "`tick`" not in report
    heading = report.splitlines()[0]
    assert heading.startswith("# Interlock puzzle: ") and report.count("\n# ") == 0
    for text_file in ("puzzle.scad", "puzzle_freecad.py"):
        assert name not in (tmp_path / "o" / text_file).read_text() or "\n" not in name


# --- 13: a repair that drops part of the model says so on stderr


def test_dropping_bodies_warns_with_the_share(capsys, tmp_path):
    bodies = [trimesh.creation.box(extents=(10.0 + i, 10.0, 10.0)).apply_translation((30.0 * i, 0, 0))
              for i in range(9)]
    trimesh.util.concatenate(bodies).export(tmp_path / "nine.stl")
    code, _, err = run(capsys, "make", tmp_path / "nine.stl", *SMALL, *FAST, "--out", tmp_path / "o")
    assert code == 0
    kept = 18.0 * 100
    share = 1 - kept / sum((10.0 + i) * 100 for i in range(9))
    assert err == (f"interlock: warning: nine.stl: 9 separate bodies: kept the largest ({kept:.4g} mm^3), dropped 8 "
                   f"with {100 * share:.3g}% of the volume (use the file as intended by uniting or joining its bodies "
                   f"in a mesh editor)\n")


# --- 14: negative-looking values


@pytest.mark.parametrize("argv", [["--key-direction", "-x"], ["--key-dir", "-y"], ["--key-direction=-z"]])
def test_key_direction_with_a_minus(capsys, tmp_path, argv):
    code, _, err = run(capsys, "make", box_file(tmp_path), *SMALL, *FAST, *argv, "--out", tmp_path / "o")
    assert code == 0, err
    assert read_puzzle_json(tmp_path / "o" / "puzzle.json").puzzle.disassembly[0].direction == argv[-1][-2:]


def test_an_interrupt_python_cannot_propagate_prints_no_traceback():
    """A KeyboardInterrupt raised by our handler inside an at-fork callback (logging's lock release) reaches
    sys.unraisablehook: the CLI's hook drops it (the interrupt is recorded and ends the run with 130 and one
    line) and hands every other unraisable exception to the previous hook."""
    from types import SimpleNamespace

    from interlock.cli import _quiet_interrupts

    seen = []
    hook = _quiet_interrupts(seen.append)
    hook(SimpleNamespace(exc_value=KeyboardInterrupt(), exc_type=KeyboardInterrupt))
    other = SimpleNamespace(exc_value=ValueError("x"), exc_type=ValueError)
    hook(other)
    assert seen == [other]
