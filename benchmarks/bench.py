"""The benchmark suite behind ``interlock bench``: how fast, how far and how big, against Song et al. 2012.

Six kinds of case, each run in a fresh child process (a fork server that has imported the stages once), so
that peak memory (``ru_maxrss`` of the child) and failures are per case, and a per-case timeout holds:

``song``
    Song, Fu, Cohen-Or 2012, Table 1: solid cube 25^3 and the closed bunny near 30x29x23 and 20x19x15, at
    the published piece counts, with the published minutes beside ours and the ratio.
``records``
    Most pieces reached on 4^3, 5^3 and 6^3 cubes (Song: 8, 13, 20): K goes up from 3 until an attempt
    fails or the budget of the cube is spent.
``corpus``
    Every ``wt_*`` model of ../shared/models at 12 and 20 voxels (120 mm), K = 6 and 12, three seeds.
``scaling``
    Partition time against voxel count (K fixed) and against K (grid fixed), with the least-squares
    growth exponent on log-log axes.
``cad``
    Our B-rep solids (:func:`interlock.solids.brep.piece_solid`) against two naive baselines that fuse one
    inset box per voxel (one boolean at a time, and one multi-argument fuse). The baselines live here only.
``verification``
    Verification cost against partition cost, from every case that produced a puzzle.
``whole_run``
    The whole ``interlock make`` as a user runs it, started as a child process twice per case: with the
    default formats and pictures, and with ``--formats stl --no-render`` (the yardstick: the partition and
    the meshes alone). Wall time, CPU seconds of the child (its ``rusage``, its worker processes
    included), the summary's stage timings and the two ratios (issue 19: at most 3x). ``interlock bench
    --only whole-run`` runs this section alone.

Every puzzle case records the fields of :data:`CASE_FIELDS`; times are in seconds, medians of
:data:`REPEATS` runs when the first run is under :data:`SHORT_SECONDS`. ``run_bench`` writes
``<out>/results.json`` (every raw figure), ``<out>/BENCHMARKS.md`` and ``<out>/benchmarks.png``; the full
suite also writes ``BENCHMARKS.md`` and ``docs/benchmarks.png`` at the repository root (``--quick`` never
touches them).
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from interlock import __version__
from interlock.errors import BadInputError, InterlockError, OutputError, UnreachableError

__all__ = ["CASE_FIELDS", "Case", "SONG_TABLE1", "SONG_RECORDS", "run_bench", "run_case", "fit_exponent",
           "inset_boxes", "markdown", "summarize", "write_results", "rebuild_report"]

#: Song, Fu, Cohen-Or 2012, Table 1: (model, grid, pieces, minutes).
SONG_TABLE1: tuple[tuple[str, tuple[int, int, int], int, float], ...] = (
    ("cube", (25, 25, 25), 10, 8.26),
    ("cube", (25, 25, 25), 100, 16.17),
    ("cube", (25, 25, 25), 500, 110.70),
    ("bunny", (30, 29, 23), 10, 6.31),
    ("bunny", (30, 29, 23), 75, 78.71),
    ("bunny", (30, 29, 23), 150, 534.43),
    ("bunny", (20, 19, 15), 75, 319.85),
)
#: Song 2012: most pieces of a recursive interlocking puzzle on small cubes (edge -> pieces).
SONG_RECORDS: dict[int, int] = {4: 8, 5: 13, 6: 20}

#: The fields every puzzle case (song, corpus, scaling) carries in results.json.
CASE_FIELDS: tuple[str, ...] = (
    "kind", "label", "model", "grid_shape", "voxels", "pieces_asked", "pieces_reached", "seed", "success",
    "status", "error", "verification", "times", "runs", "peak_rss_mb", "start_rss_mb", "piece_cv",
    "fill_ratio", "time_limit", "wall_seconds",
)
#: Every stage a puzzle case may time (None when the stage does not apply or was not run).
STAGES: tuple[str, ...] = (
    "load", "voxelize", "partition", "verify", "meshes", "solids", "export_stl", "export_step",
    "export_3mf", "export_scad", "export_freecad", "export_burr", "render",
)
#: Runs shorter than this are repeated, and the median of REPEATS runs is kept.
SHORT_SECONDS = 2.0
REPEATS = 3
#: Print clearance used for solids and exports (mm); cubes use a 1 mm pitch.
CLEARANCE = 0.1
#: Size of the mesh models (longest side, mm).
MODEL_SIZE = 120.0
BUNNY = "wt_organic_bunny_closed.off"

_REPO_ROOT = Path(__file__).resolve().parent.parent
#: The line in the root BENCHMARKS.md after which it holds hand-measured sections; a full run rewrites
#: what comes before it and keeps the line and everything after it as they are.
HAND_MARKER = "<!-- interlock bench keeps this line and everything below it as they are (hand-measured sections) -->"
_SHARED_MODELS = _REPO_ROOT.parent / "shared" / "models"
#: The suite's sections, in the order they run (``interlock bench --only NAME`` runs one of them).
SECTIONS: tuple[str, ...] = ("song", "records", "corpus", "scaling", "cad", "whole-run")
#: The whole-run yardstick: the same make with only the meshes written and no pictures.
WHOLE_RUN_YARDSTICK: tuple[str, ...] = ("--formats", "stl", "--no-render")
#: The issue-19 goal for the whole run: a default make costs at most this many times the yardstick.
WHOLE_RUN_GOAL = 3.0
COW = "wt_organic_spot_cow.obj"
_PRELOAD = ["numpy", "scipy.ndimage", "trimesh", "interlock.core.load", "interlock.core.voxelize", "interlock.core.partition",
            "interlock.core.verify", "interlock.solids.erosion", "interlock.solids.brep"]


# ----------------------------------------------------------------------------------------------------------
# case descriptions


@dataclass
class Case:
    """One benchmark case, as handed to the child process.

    ``model`` is ``"cube"`` (a solid ``cube``^3 block, 1 mm pitch) or the path of a mesh file, voxelized with
    ``voxels`` cells along its longest side, or with the ``voxels`` whose grid is nearest ``target_shape``.
    """

    kind: str
    label: str
    model: str
    pieces: int = 6
    seed: int = 0
    cube: int | None = None
    voxels: int | None = None
    target_shape: tuple[int, int, int] | None = None
    size: float = MODEL_SIZE
    time_limit: float = 60.0
    timeout: float = 300.0
    exports: bool = True
    render: bool = False
    repeat: bool = True
    extra: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------------------
# helpers run inside the child


def _rss_mb() -> float | None:
    """Resident set size of this process now (Linux /proc), in MB."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def _peak_rss_mb() -> float:
    """Peak resident set size of this process so far (``ru_maxrss``), in MB."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def _timed(fn: Callable[[], object], repeat: bool = True) -> tuple[object, float, int]:
    """Run ``fn``; when it took under SHORT_SECONDS, run it REPEATS-1 more times. Returns (first result,
    median seconds, runs)."""
    started = time.perf_counter()
    result = fn()
    times = [time.perf_counter() - started]
    if repeat and times[0] < SHORT_SECONDS:
        for _ in range(REPEATS - 1):
            started = time.perf_counter()
            fn()
            times.append(time.perf_counter() - started)
    return result, float(np.median(times)), len(times)


def _cube_grid(n: int):
    from interlock.puzzle import VoxelGrid

    return VoxelGrid(filled=np.ones((n, n, n), bool), pitch=1.0, origin=np.zeros(3), mesh_volume=float(n**3))


def _nearest_voxels(mesh, target: tuple[int, int, int]) -> int:
    """The ``voxels`` (cells along the longest side) whose grid shape is nearest ``target``."""
    from interlock.core.voxelize import voxelize

    best = None
    for v in range(max(1, max(target) - 2), max(target) + 3):
        shape = voxelize(mesh, voxels=v).shape
        score = (sum(abs(a - b) for a, b in zip(sorted(shape), sorted(target))), abs(v - max(target)))
        if best is None or score < best[0]:
            best = (score, v)
    return best[1]


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"


def _base_record(case: Case) -> dict:
    rec = {name: None for name in CASE_FIELDS}
    rec.update(kind=case.kind, label=case.label, model=Path(case.model).stem if case.model != "cube" else "cube",
               pieces_asked=case.pieces, seed=case.seed, success=False, status="error",
               times={s: None for s in STAGES}, runs={}, time_limit=case.time_limit)
    rec.update(case.extra)
    return rec


def _load_grid(case: Case, rec: dict):
    """Load and voxelize (or build the cube); fills the grid fields of ``rec``. Returns (grid, mesh or None)."""
    from interlock.core.load import load_mesh
    from interlock.core.voxelize import voxelize

    mesh = None
    if case.model == "cube":
        grid = _cube_grid(int(case.cube))
    else:
        loaded, rec["times"]["load"], rec["runs"]["load"] = _timed(
            lambda: load_mesh(case.model, size=case.size), case.repeat)
        mesh = loaded.mesh
        voxels = case.voxels if case.voxels is not None else _nearest_voxels(mesh, case.target_shape)
        rec["voxels_arg"] = voxels
        grid, rec["times"]["voxelize"], rec["runs"]["voxelize"] = _timed(lambda: voxelize(mesh, voxels=voxels),
                                                                         case.repeat)
    rec["grid_shape"] = list(grid.shape)
    rec["voxels"] = grid.count
    rec["fill_ratio"] = float(grid.volume / grid.mesh_volume) if grid.mesh_volume else None
    return grid, mesh


def _partition(grid, pieces: int, seed: int, time_limit: float):
    from interlock.core.partition import PartitionOptions, partition

    return partition(grid, PartitionOptions(pieces=pieces, seed=seed, time_limit=time_limit))


def _verification(checks) -> dict:
    failed = [c for c in checks if not c.ok]
    return {"ok": not failed, "checks": {c.name: c.ok for c in checks},
            "failed": [f"{c.name}: {c.detail}" for c in failed]}


def _piece_cv(labels: np.ndarray) -> float:
    counts = np.bincount(labels.ravel())[1:]
    return float(counts.std() / counts.mean()) if counts.size and counts.mean() > 0 else 0.0


def _exports(puzzle, meshes: dict, solids: dict, rec: dict, repeat: bool) -> None:
    """Time every exporter into a scratch folder (deleted afterwards)."""
    from interlock.export.burr import write_puzzlecad_scad, write_xmpuzzle
    from interlock.export.freecad import write_freecad_macro
    from interlock.export.scad import write_scad
    from interlock.export.step import write_assembly_step, write_piece_steps
    from interlock.export.stl import write_piece_stls
    from interlock.export.threemf import write_plate_3mf
    from interlock.solids.plate import layout_plates

    errors = {}
    with tempfile.TemporaryDirectory(prefix="interlock-bench-") as tmp:
        work = Path(tmp)
        state: dict = {}

        def step():
            write_piece_steps(solids, work, puzzle.key)
            write_assembly_step(solids, work / "assembly.step", puzzle.key)

        def plate():
            state["layout"] = layout_plates(meshes)
            write_plate_3mf(meshes, state["layout"], work / "plate.3mf")

        def burr():
            write_xmpuzzle(puzzle, work / "puzzle.xmpuzzle")
            write_puzzlecad_scad(puzzle, work / "puzzlecad.scad", clearance=CLEARANCE)

        jobs = [("export_stl", lambda: write_piece_stls(meshes, work)), ("export_step", step),
                ("export_3mf", plate),
                ("export_scad", lambda: write_scad(puzzle, CLEARANCE, work, layout=state.get("layout"))),
                ("export_freecad", lambda: write_freecad_macro(puzzle, CLEARANCE, work)),
                ("export_burr", burr)]
        for name, job in jobs:
            try:
                _, rec["times"][name], rec["runs"][name] = _timed(job, repeat)
            except Exception as exc:  # an exporter failing is a result to report, not a crash of the suite
                errors[name] = _one_line(exc)
    if errors:
        rec["export_errors"] = errors


def _puzzle_job(case: Case) -> dict:
    """A puzzle case: every stage of ``interlock make`` timed on its own."""
    from interlock.core.verify import verify_puzzle

    rec = _base_record(case)
    try:
        grid, mesh = _load_grid(case, rec)
    except BadInputError as exc:
        rec.update(status="bad_input", error=_one_line(exc))
        return rec
    started = time.perf_counter()
    try:
        puzzle = _partition(grid, case.pieces, case.seed, case.time_limit)
    except UnreachableError as exc:
        rec["times"]["partition"] = time.perf_counter() - started
        rec["runs"]["partition"] = 1
        rec.update(status="unreachable", error=str(exc), pieces_reached=exc.best_pieces)
        return rec
    except BadInputError as exc:
        rec.update(status="bad_input", error=_one_line(exc))
        return rec
    first = time.perf_counter() - started
    times = [first]
    if case.repeat and first < SHORT_SECONDS:
        for _ in range(REPEATS - 1):
            started = time.perf_counter()
            _partition(grid, case.pieces, case.seed, case.time_limit)
            times.append(time.perf_counter() - started)
    rec["times"]["partition"], rec["runs"]["partition"] = float(np.median(times)), len(times)
    rec["partition_stats"] = {k: v for k, v in puzzle.stats.items() if k != "seconds"}
    rec["pieces_reached"] = puzzle.piece_count
    rec["piece_cv"] = _piece_cv(puzzle.labels)
    checks, rec["times"]["verify"], rec["runs"]["verify"] = _timed(
        lambda: verify_puzzle(puzzle.labels, puzzle.disassembly, filled=grid.filled), case.repeat)
    rec["verification"] = _verification(checks)
    rec["success"] = rec["verification"]["ok"] and puzzle.piece_count == case.pieces
    rec["status"] = "ok" if rec["verification"]["ok"] else "verify_failed"

    try:
        _after_partition(case, rec, grid, mesh, puzzle)
    except Exception as exc:  # keep the figures measured so far; the failing stage is a result too
        rec.setdefault("export_errors", {})["after_partition"] = _one_line(exc)
    return rec


def _after_partition(case: Case, rec: dict, grid, mesh, puzzle) -> None:
    """Meshes, solids, exports and (optionally) render of a made puzzle, timed into ``rec``."""
    from interlock.solids.brep import piece_solid
    from interlock.solids.erosion import eroded_volume, piece_mesh

    cells = {p: puzzle.piece_voxels(p) for p in range(1, puzzle.piece_count + 1)}
    meshes, rec["times"]["meshes"], rec["runs"]["meshes"] = _timed(
        lambda: {p: (piece_mesh(c, puzzle.pitch, CLEARANCE, puzzle.origin), eroded_volume(c, puzzle.pitch, CLEARANCE))
                 for p, c in cells.items()}, case.repeat)
    meshes = {p: m for p, (m, _) in meshes.items()}
    if case.exports:
        try:
            solids, rec["times"]["solids"], rec["runs"]["solids"] = _timed(
                lambda: {p: piece_solid(c, puzzle.pitch, CLEARANCE, puzzle.origin) for p, c in cells.items()},
                case.repeat)
        except ValueError as exc:
            rec["export_errors"] = {"solids": _one_line(exc)}
        else:
            _exports(puzzle, meshes, solids, rec, case.repeat)
    if case.render:
        from interlock.show.render import render_all

        with tempfile.TemporaryDirectory(prefix="interlock-bench-render-") as tmp:
            try:
                _, rec["times"]["render"], rec["runs"]["render"] = _timed(
                    lambda: render_all(meshes, puzzle, Path(tmp), source_mesh=mesh, grid=grid), False)
            except Exception as exc:
                rec.setdefault("export_errors", {})["render"] = _one_line(exc)


def _records_job(case: Case) -> dict:
    """Most pieces on a ``cube``^3 block: K from ``extra['k_start']`` up until an attempt fails, the budget
    (``time_limit`` seconds for the whole search) is spent, or ``extra['k_max']`` is reached."""
    from interlock.core.verify import verify_puzzle

    rec = _base_record(case)
    grid = _cube_grid(int(case.cube))
    rec.update(grid_shape=list(grid.shape), voxels=grid.count, fill_ratio=1.0)
    attempt_limit = float(case.extra.get("attempt_limit", case.time_limit))
    k_max = case.extra.get("k_max")
    began = time.perf_counter()
    attempts, record, stop = [], None, "k_max reached"
    k = int(case.extra.get("k_start", 3))
    while k_max is None or k <= k_max:
        remaining = case.time_limit - (time.perf_counter() - began)
        if remaining < 1.0:
            stop = "budget spent"
            break
        if 2 * k > grid.count:
            stop = "too few voxels"
            break
        limit = min(attempt_limit, remaining)
        started = time.perf_counter()
        try:
            puzzle = _partition(grid, k, case.seed, limit)
        except UnreachableError as exc:
            attempts.append({"pieces": k, "success": False, "seconds": time.perf_counter() - started,
                             "time_limit": limit, "best_pieces": exc.best_pieces, "error": str(exc)})
            stop = f"K={k} not reached in {limit:.0f} s (best {exc.best_pieces})"
            break
        seconds = time.perf_counter() - started
        ok = all(c.ok for c in verify_puzzle(puzzle.labels, puzzle.disassembly, filled=grid.filled))
        attempts.append({"pieces": k, "success": ok, "seconds": seconds, "time_limit": limit,
                         "best_pieces": puzzle.piece_count, "verified": ok, "piece_cv": _piece_cv(puzzle.labels)})
        if not ok:
            stop = f"K={k} failed verification"
            break
        record = k
        k += 1
    rec.update(attempts=attempts, record=record, stop_reason=stop, pieces_reached=record or 0,
               pieces_asked=attempts[-1]["pieces"] if attempts else None,
               success=record is not None, status="ok", matches_song=bool(record and record >= rec["song_record"]),
               wall_seconds=time.perf_counter() - began)
    rec["times"]["partition"] = sum(a["seconds"] for a in attempts)
    return rec


def inset_boxes(cells: np.ndarray, pitch: float, clearance: float, origin=(0.0, 0.0, 0.0)) -> list:
    """The naive baseline's input: one build123d box per voxel, each face on the piece's boundary moved in by
    ``clearance`` (faces shared with a neighbour of the same piece stay, so the boxes touch). Benchmark only."""
    from build123d import Plane, Solid

    occupied = {tuple(c) for c in np.asarray(cells).tolist()}
    origin = np.asarray(origin, dtype=float)
    boxes = []
    for cell in sorted(occupied):
        lo, hi = [], []
        for axis in range(3):
            below, above = list(cell), list(cell)
            below[axis] -= 1
            above[axis] += 1
            lo.append(origin[axis] + pitch * cell[axis] + (0.0 if tuple(below) in occupied else clearance))
            hi.append(origin[axis] + pitch * (cell[axis] + 1) - (0.0 if tuple(above) in occupied else clearance))
        boxes.append(Solid.make_box(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], Plane(origin=tuple(lo))))
    return boxes


def _cad_puzzle(case: Case):
    grid = _cube_grid(int(case.cube))
    return grid, _partition(grid, case.pieces, case.seed, case.time_limit)


def _cad_ours_job(case: Case) -> dict:
    """Our solids for every piece of the CAD puzzle, timed together and per piece."""
    from interlock.solids.brep import piece_solid, shape_is_valid
    from interlock.solids.erosion import eroded_volume

    rec = _base_record(case)
    grid, puzzle = _cad_puzzle(case)
    rec.update(grid_shape=list(grid.shape), voxels=grid.count, pieces_reached=puzzle.piece_count, status="ok",
               piece_cv=_piece_cv(puzzle.labels), fill_ratio=1.0)
    cells = {p: puzzle.piece_voxels(p) for p in range(1, puzzle.piece_count + 1)}
    per_piece = {}
    for p, c in cells.items():
        solid, seconds, runs = _timed(lambda c=c: piece_solid(c, puzzle.pitch, CLEARANCE, puzzle.origin), case.repeat)
        per_piece[p] = {"voxels": len(c), "seconds": seconds, "runs": runs, "valid": shape_is_valid(solid),
                        "faces": len(solid.faces()), "volume": float(solid.volume),
                        "exact_volume": eroded_volume(c, puzzle.pitch, CLEARANCE)}
    rec["per_piece"] = per_piece
    rec["ours_seconds"] = sum(v["seconds"] for v in per_piece.values())
    rec["times"]["solids"] = rec["ours_seconds"]
    rec["success"] = all(v["valid"] for v in per_piece.values())
    return rec


def _fuse_one_at_a_time(boxes: list):
    shape = boxes[0]
    for box in boxes[1:]:
        shape = shape.fuse(box)
    return shape.clean()


def _fuse_all_at_once(boxes: list):
    return boxes[0].fuse(*boxes[1:]).clean() if len(boxes) > 1 else boxes[0]


_BASELINES = {"sequential": _fuse_one_at_a_time, "multi": _fuse_all_at_once}


def _cad_baseline_job(case: Case) -> dict:
    """The naive baselines (slow by design) on a few pieces, with our solids of the same pieces beside them.

    ``extra['baseline_sets']`` lists ``[method, cube edge, pieces K, [piece ids]]``: the puzzle is cut with
    the case's seed (the cut is deterministic, so the CAD puzzle itself is the same as in ``cad_ours``).
    """
    from interlock.solids.brep import piece_solid, shape_is_valid
    from interlock.solids.erosion import eroded_volume

    rec = _base_record(case)
    puzzles: dict[tuple[int, int], object] = {}
    entries = []
    for method, n, k, ids in case.extra["baseline_sets"]:
        if (n, k) not in puzzles:
            puzzles[(n, k)] = _partition(_cube_grid(n), k, case.seed, case.time_limit)
        puzzle = puzzles[(n, k)]
        for p in ids:
            c = puzzle.piece_voxels(p)
            _, ours, _ = _timed(lambda c=c: piece_solid(c, puzzle.pitch, CLEARANCE, puzzle.origin), case.repeat)
            started = time.perf_counter()
            boxes = inset_boxes(c, puzzle.pitch, CLEARANCE, puzzle.origin)
            boxes_seconds = time.perf_counter() - started
            shape = _BASELINES[method](boxes)
            seconds = time.perf_counter() - started
            entries.append({"method": method, "cube": n, "pieces": k, "piece": int(p), "voxels": len(c),
                            "seconds": seconds, "boxes_seconds": boxes_seconds, "ours_seconds": ours,
                            "valid": shape_is_valid(shape), "faces": len(shape.faces()), "volume": float(shape.volume),
                            "exact_volume": eroded_volume(c, puzzle.pitch, CLEARANCE)})
            print(f"      baseline {method} on piece {p} of cube {n}^3 K={k} ({len(c)} voxels): {seconds:.2f} s "
                  f"(ours {ours:.3f} s)", flush=True)
    rec.update(entries=entries, success=True, status="ok")
    return rec


def _children_cpu() -> float:
    """User + system CPU seconds of this process's finished (waited-for) children, their children included."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _make_once(model: str, args: list[str], out: Path, timeout: float) -> dict:
    """One ``interlock make`` in a child process: wall and CPU seconds, exit code, stage timings, files."""
    import signal
    import subprocess

    command = [sys.executable, "-m", "interlock", "make", model, *args, "--out", str(out), "--force", "--json"]
    cpu, started = _children_cpu(), time.perf_counter()
    # its own process group, so a timeout stops its worker processes too
    child = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    try:
        stdout, stderr = child.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, signal.SIGKILL)
        child.communicate()
        raise
    run = {"wall_seconds": time.perf_counter() - started, "cpu_seconds": _children_cpu() - cpu,
           "exit_code": child.returncode, "args": args}
    if child.returncode != 0:
        run["error"] = (stderr.strip().splitlines() or ["(no message)"])[-1][:300]
        return run
    summary = json.loads(stdout)
    run["timings"] = {k: round(float(v), 3) for k, v in summary.get("timings", {}).items()}
    run["files"] = len(summary.get("files", []))
    run["images"] = len(summary.get("images", []))
    run["verified"] = all(c.get("ok") for c in summary.get("verification", []))
    return run


def _whole_run_job(case: Case) -> dict:
    """A whole-run case: ``interlock make`` as a child process, the yardstick first, then the default run."""
    rec = _base_record(case)
    rec["times"] = {}
    args = [str(a) for a in case.extra["make_args"]]
    with tempfile.TemporaryDirectory(prefix="interlock-whole-run-") as scratch:
        model = case.model
        if model == "cube":  # a solid block of cube mm (the grid's pitch is cube / --voxels)
            import trimesh

            model = str(Path(scratch) / "cube.stl")
            trimesh.creation.box(extents=(float(case.size),) * 3).export(model)
        budget = max(case.timeout / 2.0 - 5.0, 10.0)
        runs = {}
        for mode, extra in (("yardstick", list(WHOLE_RUN_YARDSTICK)), ("default", [])):
            try:
                runs[mode] = _make_once(model, args + extra, Path(scratch) / mode, budget)
            except Exception as exc:  # a timeout or unreadable output: recorded, the case goes on
                runs[mode] = {"error": _one_line(exc), "exit_code": None, "args": args + extra}
    rec["whole_run"] = runs
    ok = all(r.get("exit_code") == 0 for r in runs.values())
    rec["status"] = "ok" if ok else "error"
    rec["success"] = ok and all(r.get("verified") for r in runs.values())
    rec["error"] = None if ok else next(r.get("error") for r in runs.values() if r.get("exit_code") != 0)
    if ok:
        low, high = runs["yardstick"], runs["default"]
        rec["ratio_wall"] = high["wall_seconds"] / low["wall_seconds"] if low["wall_seconds"] > 0 else None
        rec["ratio_cpu"] = high["cpu_seconds"] / low["cpu_seconds"] if low["cpu_seconds"] > 0 else None
        rec["pieces_reached"] = case.pieces
    rec["wall_seconds"] = sum(r.get("wall_seconds") or 0.0 for r in runs.values())
    return rec


_JOBS: dict[str, Callable[[Case], dict]] = {"puzzle": _puzzle_job, "records": _records_job,
                                            "cad_ours": _cad_ours_job, "cad_baseline": _cad_baseline_job,
                                            "whole_run": _whole_run_job}


def run_case(job: str, case: Case) -> dict:
    """Run one case in this process and return its record (what each child process of the suite runs)."""
    start_rss = _rss_mb()
    began = time.perf_counter()
    try:
        rec = _JOBS[job](case)
    except InterlockError as exc:
        rec = _base_record(case)
        rec.update(status="error", error=_one_line(exc))
    rec["start_rss_mb"] = start_rss
    rec["peak_rss_mb"] = _peak_rss_mb()
    if rec.get("wall_seconds") is None:
        rec["wall_seconds"] = time.perf_counter() - began
    return rec


def _child(conn, job: str, case: Case) -> None:
    try:
        rec = run_case(job, case)
    except BaseException as exc:  # report any crash to the parent instead of dying silently
        rec = _base_record(case)
        rec.update(status="crashed", error=_one_line(exc), traceback=traceback.format_exc(limit=6),
                   peak_rss_mb=_peak_rss_mb())
    conn.send(rec)
    conn.close()


# ----------------------------------------------------------------------------------------------------------
# parent side


class _Runner:
    """Runs cases one after another, each in a fresh process forked from a server that imported the stages."""

    def __init__(self) -> None:
        self.ctx = multiprocessing.get_context("forkserver")
        self.ctx.set_forkserver_preload(_PRELOAD)

    def run(self, job: str, case: Case) -> dict:
        parent, child = self.ctx.Pipe(duplex=False)
        process = self.ctx.Process(target=_child, args=(child, job, case), daemon=True)
        started = time.perf_counter()
        process.start()
        child.close()
        rec = None
        try:
            if parent.poll(case.timeout):
                rec = parent.recv()
        except (EOFError, OSError):
            rec = None
        finally:
            if rec is None and process.is_alive():
                process.terminate()
            process.join(10)
            if process.is_alive():
                process.kill()
                process.join()
            parent.close()
        if rec is None:
            rec = _base_record(case)
            timed_out = time.perf_counter() - started >= case.timeout
            rec.update(status="timeout" if timed_out else "crashed",
                       error=(f"no result within the case timeout of {case.timeout:.0f} s" if timed_out else
                              f"the case process died (exit code {process.exitcode})"))
        rec["case_seconds"] = time.perf_counter() - started
        return rec


def _fmt(x, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return str(int(x))
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    return f"{x:.{digits}g}"


def _shape(rec: dict) -> str:
    return "x".join(str(s) for s in rec["grid_shape"]) if rec.get("grid_shape") else "–"


def _line(rec: dict) -> str:
    """One progress line for a finished case."""
    if rec["kind"] == "whole_run":
        return _whole_run_line(rec)
    t = rec.get("times") or {}
    head = f"{rec['label']} K={rec['pieces_asked']} seed {rec['seed']} [{_shape(rec)}, {_fmt(rec.get('voxels'))} vox]"
    if rec["kind"] == "records" and rec["status"] == "ok":
        return f"{rec['label']}: record {rec.get('record')} pieces (Song {rec.get('song_record')}), stopped: " \
               f"{rec.get('stop_reason')} | peak {_fmt(rec.get('peak_rss_mb'))} MB"
    if rec["status"] == "ok":
        ver = "verified" if (rec.get("verification") or {}).get("ok", True) else "NOT VERIFIED"
        body = f"ok {rec['pieces_reached']} pieces, partition {_fmt(t.get('partition'))} s, verify " \
               f"{_fmt(t.get('verify'))} s, {ver}"
    elif rec["status"] == "unreachable":
        body = f"FAILED: best {rec['pieces_reached']} of {rec['pieces_asked']} pieces in {_fmt(t.get('partition'))} s"
    else:
        body = f"{rec['status'].upper()}: {rec.get('error')}"
    return f"{head}: {body} | peak {_fmt(rec.get('peak_rss_mb'))} MB"


@dataclass
class _Plan:
    """What a suite runs; the quick plan is one small case of each kind."""

    song: list[Case]
    records: list[Case]
    corpus: list[Case]
    scaling: list[Case]
    cad: Case
    cad_subset_note: str
    notes: list[str]
    whole_run: list[Case] = field(default_factory=list)


def _shared(name: str) -> Path | None:
    path = _SHARED_MODELS / name
    return path if path.is_file() else None


def _plan(quick: bool) -> _Plan:
    notes: list[str] = []
    bunny = _shared(BUNNY)
    wt_models = sorted(p for p in _SHARED_MODELS.glob("wt_*") if p.is_file()) if _SHARED_MODELS.is_dir() else []
    if not wt_models:
        notes.append(f"corpus skipped: {_SHARED_MODELS} is absent (it exists only beside the development checkout)")
    if quick:
        song = [Case("song", "cube 8^3 (quick stand-in, not a Song case)", "cube", pieces=6, cube=8, time_limit=30,
                     timeout=90, extra={"song_minutes": None})]
        records = [Case("records", "cube 4^3", "cube", cube=4, time_limit=10, timeout=40, repeat=False,
                        extra={"song_record": SONG_RECORDS[4], "k_start": 3, "k_max": 6, "attempt_limit": 10})]
        corpus = []
        if wt_models:
            model = bunny or wt_models[0]
            corpus = [Case("corpus", model.stem, str(model), pieces=6, voxels=10, time_limit=15, timeout=60,
                           exports=False, extra={"voxels_asked": 10})]
        scaling = [Case("scaling", f"cube {n}^3", "cube", pieces=5, cube=n, time_limit=20, timeout=60,
                        exports=False, extra={"series": "grid"}) for n in (6, 8, 10)]
        scaling += [Case("scaling", "cube 8^3", "cube", pieces=k, cube=8, time_limit=20, timeout=60, exports=False,
                         extra={"series": "pieces"}) for k in (4, 6, 8)]
        cad = Case("cad", "cube 8^3", "cube", pieces=6, cube=8, time_limit=30, timeout=90,
                   extra={"baseline_sets": [["sequential", 8, 6, [1]], ["multi", 8, 6, [1]]], "baseline_timeout": 90})
        whole = [Case("whole_run", "cube 8^3 (quick)", "cube", pieces=6, size=16.0, timeout=900,
                      extra={"make_args": ["--voxels", 8, "--pieces", 6]})]
        for case in [*song, *records, *corpus, *scaling, cad]:
            case.repeat = False  # a smoke run: every stage once
        return _Plan(song, records, corpus, scaling, cad, "piece 1", notes, whole)

    song = []
    for model, target, k, minutes in SONG_TABLE1:
        # the largest rows get the 5 minutes of issue 16's done-when (the most pieces reached in that time otherwise)
        limit = 120.0 if k <= 10 else (180.0 if k <= 100 else 300.0)
        extra = {"song_minutes": minutes, "song_grid": list(target)}
        if model == "cube":
            song.append(Case("song", "cube 25^3", "cube", pieces=k, cube=target[0], time_limit=limit,
                             timeout=limit + 300, extra=extra))
        elif bunny is not None:
            song.append(Case("song", f"bunny ~{'x'.join(map(str, target))}", str(bunny), pieces=k,
                             target_shape=target, time_limit=limit, timeout=limit + 300,
                             render=(k == 10 and target[0] == 30), extra=extra))
        else:
            notes.append(f"Song case bunny {target} K={k} skipped: {BUNNY} is absent")
    # Each K gets the default --time-limit (the record counts come from the exact extension, which
    # starts after the growth search's first restarts: about a minute on 4^3 and 5^3).
    records = [Case("records", f"cube {n}^3", "cube", cube=n, time_limit=400, timeout=520, repeat=False,
                    extra={"song_record": r, "k_start": 3, "k_max": None, "attempt_limit": 120})
               for n, r in SONG_RECORDS.items()]
    corpus = [Case("corpus", m.stem, str(m), pieces=k, seed=s, voxels=v, time_limit=10, timeout=90, exports=False,
                   extra={"voxels_asked": v})
              for m in wt_models for v in (12, 20) for k in (6, 12) for s in (0, 1, 2)]
    if bunny is not None:
        scaling = [Case("scaling", f"bunny {v} voxels", str(bunny), pieces=10, voxels=v, time_limit=90,
                        timeout=400, exports=False, extra={"series": "grid"}) for v in (10, 20, 40, 60)]
        scaling += [Case("scaling", "bunny 30 voxels", str(bunny), pieces=k, voxels=30, time_limit=90, timeout=400,
                         exports=False, extra={"series": "pieces"}) for k in (5, 10, 20, 50, 100, 200)]
    else:
        scaling = [Case("scaling", f"cube {n}^3", "cube", pieces=10, cube=n, time_limit=120, timeout=400,
                        exports=False, extra={"series": "grid"}) for n in (10, 20, 40, 60)]
        scaling += [Case("scaling", "cube 20^3", "cube", pieces=k, cube=20, time_limit=120, timeout=400,
                         exports=False, extra={"series": "pieces"}) for k in (5, 10, 20, 50, 100, 200)]
    cad = Case("cad", "cube 22^3", "cube", pieces=10, cube=22, time_limit=120, timeout=600,
               extra={"baseline_sets": [["multi", 22, 10, [1, 2]], ["sequential", 9, 10, [1]],
                                        ["sequential", 12, 10, [1, 2]]], "baseline_timeout": 900})
    whole = [Case("whole_run", "cube 25^3 (50 mm)", "cube", pieces=100, size=50.0, timeout=2400,
                  extra={"make_args": ["--voxels", 25, "--pieces", 100]})]
    for name, label, size, voxels, pieces in ((BUNNY, "bunny 30 voxels", 150.0, 30, 75),
                                              (COW, "cow 12 voxels (held-out size)", 120.0, 12, 8)):
        path = _shared(name)
        if path is None:
            notes.append(f"whole-run case {label} K={pieces} skipped: {name} is absent from {_SHARED_MODELS}")
            continue
        whole.append(Case("whole_run", label, str(path), pieces=pieces, size=size, voxels=voxels, timeout=2400,
                          extra={"make_args": ["--size", size, "--voxels", voxels, "--pieces", pieces]}))
    return _Plan(song, records, corpus, scaling, cad, "(b) on pieces 1-2 of the CAD puzzle, (a) on pieces of "
                 "9^3 and 12^3 K=10 puzzles", notes, whole)


# ----------------------------------------------------------------------------------------------------------
# summaries


def fit_exponent(xs, ys) -> dict:
    """Least-squares slope of log(y) against log(x): the growth exponent, with R^2 and the points used."""
    pts = [(float(x), float(y)) for x, y in zip(xs, ys) if x and y and x > 0 and y > 0]
    if len(pts) < 2 or len({x for x, _ in pts}) < 2:
        return {"exponent": None, "r2": None, "points": len(pts)}
    lx, ly = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    slope, intercept = np.polyfit(lx, ly, 1)
    resid = ly - (slope * lx + intercept)
    total = float(((ly - ly.mean()) ** 2).sum())
    r2 = 1.0 - float((resid**2).sum()) / total if total > 0 else 1.0
    return {"exponent": float(slope), "intercept": float(intercept), "r2": r2, "points": len(pts)}


def _median(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def _total_time(rec: dict) -> float | None:
    t = [v for v in (rec.get("times") or {}).values() if v is not None]
    return float(sum(t)) if t else None


def _song_summary(cases: list[dict]) -> list[dict]:
    rows = []
    for rec in cases:
        part = rec["times"].get("partition")
        minutes = rec.get("song_minutes")
        ours = part / 60.0 if part is not None else None
        row = {"label": rec["label"], "pieces": rec["pieces_asked"], "reached": rec["pieces_reached"],
               "success": rec["success"], "our_minutes": ours, "song_minutes": minutes,
               "ratio": ours / minutes if rec["success"] and ours is not None and minutes else None}
        rec["our_minutes"], rec["ratio"] = row["our_minutes"], row["ratio"]
        rows.append(row)
    return rows


def _corpus_summary(cases: list[dict]) -> dict:
    models: dict[str, dict] = {}
    for rec in cases:
        m = models.setdefault(rec["model"], {"runs": 0, "successes": 0, "statuses": {}, "partition": [],
                                             "total": [], "grids": {}, "fill": [], "failure": None})
        if rec.get("fill_ratio") is not None:
            m["fill"].append(rec["fill_ratio"])
        if not rec["success"] and m["failure"] is None:
            m["failure"] = (f"{rec['voxels_asked']} voxels K={rec['pieces_asked']} seed {rec['seed']}: "
                            + _why(rec))[:140]
        m["runs"] += 1
        m["successes"] += int(bool(rec["success"]))
        m["statuses"][rec["status"]] = m["statuses"].get(rec["status"], 0) + 1
        if rec.get("grid_shape"):
            m["grids"][str(rec.get("voxels_asked"))] = _shape(rec)
        if rec["success"]:
            m["partition"].append(rec["times"]["partition"])
            m["total"].append(_total_time(rec))
    out = {}
    for name, m in models.items():
        out[name] = {"runs": m["runs"], "successes": m["successes"], "success_rate": m["successes"] / m["runs"],
                     "statuses": m["statuses"], "grids": m["grids"],
                     "median_partition_seconds": _median(m["partition"]),
                     "median_total_seconds": _median(m["total"]), "median_fill": _median(m["fill"]),
                     "first_failure": m["failure"]}
    groups = {}
    for rec in cases:
        key = f"{rec.get('voxels_asked')} voxels, K={rec['pieces_asked']}"
        g = groups.setdefault(key, {"runs": 0, "successes": 0, "partition": []})
        g["runs"] += 1
        g["successes"] += int(bool(rec["success"]))
        if rec["success"]:
            g["partition"].append(rec["times"]["partition"])
    groups = {k: {"runs": g["runs"], "successes": g["successes"], "success_rate": g["successes"] / g["runs"],
                  "median_partition_seconds": _median(g["partition"])} for k, g in groups.items()}
    runs = len(cases)
    ok = sum(bool(r["success"]) for r in cases)
    return {"models": out, "groups": groups, "runs": runs, "successes": ok,
            "success_rate": ok / runs if runs else None,
            "median_partition_seconds": _median([r["times"]["partition"] for r in cases if r["success"]]),
            "median_total_seconds": _median([_total_time(r) for r in cases if r["success"]])}


def _scaling_summary(cases: list[dict]) -> dict:
    out = {}
    for series, xkey in (("grid", "voxels"), ("pieces", "pieces_asked")):
        rows = [r for r in cases if r.get("series") == series]
        ok = [r for r in rows if r["success"]]
        out[series] = {"x": xkey, "fit": fit_exponent([r[xkey] for r in ok], [r["times"]["partition"] for r in ok]),
                       "points": [{"x": r[xkey], "seconds": r["times"]["partition"], "success": r["success"],
                                   "reached": r["pieces_reached"], "grid": _shape(r)} for r in rows]}
    return out


def _cad_summary(ours: dict, base: dict, subset_note: str) -> dict:
    """Ours on the whole puzzle; each baseline measured on its subset, then estimated for the whole puzzle
    (linearly per voxel, and with a power law fitted to the subset's piece sizes when they differ)."""
    out = {"subset_note": subset_note, "ours_status": ours["status"], "baseline_status": base["status"]}
    if ours["status"] != "ok":
        out["ours_error"] = ours.get("error")
        return out
    per = ours["per_piece"]
    sizes = [v["voxels"] for v in per.values()]
    total_vox = sum(sizes)
    out.update(voxels=total_vox, pieces=len(per), ours_seconds=ours["ours_seconds"],
               ours_per_voxel=ours["ours_seconds"] / total_vox, ours_valid=ours["success"],
               ours_faces=sum(v["faces"] for v in per.values()))
    if base["status"] != "ok":
        out["baseline_error"] = base.get("error")
        return out
    methods = {}
    for method in _BASELINES:
        rows = [e for e in base["entries"] if e["method"] == method]
        if not rows:
            continue
        vox = sum(e["voxels"] for e in rows)
        seconds = sum(e["seconds"] for e in rows)
        ours_sub = sum(e["ours_seconds"] for e in rows)
        fit = fit_exponent([e["voxels"] for e in rows], [e["seconds"] for e in rows])
        m = {"subset": [f"piece {e['piece']} of cube {e['cube']}^3 K={e['pieces']} ({e['voxels']} voxels)"
                        for e in rows],
             "subset_voxels": vox, "subset_seconds": seconds, "subset_ours_seconds": ours_sub,
             "vs_ours_subset": seconds / ours_sub if ours_sub else None,
             "linear_estimate_seconds": seconds / vox * total_vox, "fit": fit,
             "valid": all(e["valid"] for e in rows), "faces": sum(e["faces"] for e in rows),
             "volume": sum(e["volume"] for e in rows), "exact_volume": sum(e["exact_volume"] for e in rows)}
        m["vs_ours_linear_estimate"] = m["linear_estimate_seconds"] / ours["ours_seconds"]
        spread = max(e["voxels"] for e in rows) / max(1, min(e["voxels"] for e in rows))
        if fit["exponent"] is not None and spread >= 1.5:  # a power law needs pieces of clearly different sizes
            m["power_estimate_seconds"] = float(sum(np.exp(fit["intercept"]) * v ** fit["exponent"] for v in sizes))
            m["vs_ours_power_estimate"] = m["power_estimate_seconds"] / ours["ours_seconds"]
        methods[method] = m
    out["methods"] = methods
    return out


def _verification_summary(cases: list[dict]) -> dict:
    rows = []
    for rec in cases:
        t = rec.get("times") or {}
        if rec.get("verification") and t.get("verify") is not None and t.get("partition"):
            rows.append({"kind": rec["kind"], "label": rec["label"], "pieces": rec["pieces_reached"],
                         "voxels": rec["voxels"], "partition_seconds": t["partition"], "verify_seconds": t["verify"],
                         "ratio": t["verify"] / t["partition"], "ok": rec["verification"]["ok"]})
    ratios = [r["ratio"] for r in rows]
    return {"cases": len(rows), "median_ratio": _median(ratios), "max_ratio": max(ratios) if ratios else None,
            "all_verified": all(r["ok"] for r in rows), "rows": rows,
            "fit_verify_vs_voxels": fit_exponent([r["voxels"] for r in rows], [r["verify_seconds"] for r in rows])}


# ----------------------------------------------------------------------------------------------------------
# report


def _plot(results: dict, path: Path) -> str | None:
    """Partition time against voxel count and against pieces, log axes. Returns a note when not drawn."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import matplotlib.ticker
    except ImportError:
        return "plot not drawn: matplotlib is not installed"
    scaling = results["summaries"]["scaling"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, series, xlabel in ((axes[0], "grid", "voxels (filled cells)"), (axes[1], "pieces", "pieces K")):
        pts = scaling[series]["points"]
        ok = [p for p in pts if p["success"]]
        bad = [p for p in pts if not p["success"] and p["seconds"]]
        if ok:
            ax.plot([p["x"] for p in ok], [p["seconds"] for p in ok], "o-", color="tab:blue", label="ours (partition)")
        if bad:
            ax.plot([p["x"] for p in bad], [p["seconds"] for p in bad], "x", color="tab:red", markersize=9,
                    label="ours: not reached (time limit)")
        fit = scaling[series]["fit"]
        if fit.get("exponent") is not None and ok:
            xs = np.geomspace(min(p["x"] for p in ok), max(p["x"] for p in ok), 20)
            ax.plot(xs, np.exp(fit["intercept"]) * xs ** fit["exponent"], "--", color="gray",
                    label=f"fit: t ~ x^{fit['exponent']:.2f}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
            axis.set_minor_formatter(matplotlib.ticker.FuncFormatter(
                lambda v, _: f"{v:g}" if f"{v:.0e}"[0] in "25" else ""))
        ax.set_xlabel(xlabel)
        ax.set_ylabel("seconds")
        ax.grid(True, which="both", alpha=0.3)
        ax.set_title(results["scaling_titles"][series], fontsize=10)
    song_pts = [(r["pieces_asked"], r["song_minutes"] * 60) for r in results["cases"]
                if r["kind"] == "song" and r.get("song_minutes") and r.get("song_grid") == [30, 29, 23]]
    if song_pts and "bunny" in results["scaling_model"]:
        axes[1].plot(*zip(*song_pts), "s", color="tab:orange", label="Song 2012, bunny ~30x29x23 (published)")
        ours = [(r["pieces_asked"], r["times"]["partition"], r["success"]) for r in results["cases"]
                if r["kind"] == "song" and r.get("song_grid") == [30, 29, 23] and r["times"].get("partition")]
        reached = [(k, t) for k, t, ok in ours if ok]
        if reached:
            axes[1].plot(*zip(*reached), "o", mfc="none", color="tab:blue", markersize=9,
                         label="ours, same Song cases (reached)")
        missed = [(k, t) for k, t, ok in ours if not ok]
        if missed:
            axes[1].plot(*zip(*missed), "+", color="tab:red", markersize=11,
                         label="ours, same Song cases (not reached in limit)")
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return None


def _scaling_titles(cases: list[Case]) -> dict:
    grid = [c for c in cases if c.extra.get("series") == "grid"]
    pieces = [c for c in cases if c.extra.get("series") == "pieces"]
    return {"grid": f"partition time against grid size ({grid[0].label.split(' ')[0]}, K={grid[0].pieces})"
            if grid else "grid", "pieces": f"partition time against K ({pieces[0].label})" if pieces else "pieces"}


def _table(header: list[str], rows: list[list]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines + [""]


def _ver(rec: dict) -> str:
    v = rec.get("verification")
    if v is None:
        return "–"
    return "yes" if v["ok"] else "NO: " + "; ".join(v["failed"])[:80]


def _why(rec: dict) -> str:
    if rec["status"] == "ok":
        return ""
    if rec["status"] == "unreachable":
        return f"best {rec['pieces_reached']} pieces in {_fmt(rec['times'].get('partition'))} s"
    return f"{rec['status']}: {(rec.get('error') or '')[:90]}"


def markdown(results: dict, image: str | None) -> str:
    """BENCHMARKS.md from results.json's dict; ``image`` is the plot's relative path (None: no plot)."""
    S = results["summaries"]
    cases = results["cases"]
    env = results["environment"]
    out = ["# Benchmarks", "",
           f"Generated by `interlock bench{' --quick' if results['quick'] else ''}` (interlock {results['version']}); "
           f"raw figures in `{results['results_file']}`. Suite wall time {_fmt(results['wall_seconds'] / 60)} min.", "",
           f"Machine: {env['cpu']}, {env['cpus']} logical CPUs (shared with other work while this ran), "
           f"{_fmt(env['memory_gb'])} GB RAM; Python {env['python']}, numpy {env['numpy']}, build123d "
           f"{env['build123d']}, {env['platform']}; `generator/core/partition.py` sha256 {env.get('partition_sha256')}… "
           "(the stages are imported once when the suite starts).", "",
           "Method: every case runs in a fresh child process forked from a server that has imported the stages once "
           "(so a crash or a runaway case is isolated, with a per-case timeout). *Peak MB* is that child's "
           f"`ru_maxrss`, which includes the ~{_fmt(results.get('baseline_rss_mb'))} MB the imported libraries "
           f"occupy before any work. Times are seconds of wall clock; "
           + ("this quick smoke run times every stage once. " if results["quick"] else
              f"a stage that took under {SHORT_SECONDS:g} s is run {REPEATS} times and the median kept. ")
           + f"Cubes are solid blocks at 1 mm pitch; meshes are scaled to "
           f"{MODEL_SIZE:g} mm; clearance {CLEARANCE} mm. *Piece CV* is the coefficient of variation of the "
           "pieces' voxel counts; *fill* is voxel volume over mesh volume.", ""]
    for note in results["notes"]:
        out.append(f"- Note: {note}")
    if results["notes"]:
        out.append("")
    if results.get("only") == "whole-run":  # interlock bench --only whole-run: that table alone
        return "\n".join(out + _whole_run_markdown(cases)).rstrip() + "\n"
    if image:
        out += [f"![partition time against voxels and pieces]({image})", ""]

    out += ["## 1. Song et al. 2012, Table 1", "",
            "Ours is the partition stage (the recursive interlocking search); Song's minutes are the published "
            "figures from their own machine, so the ratio (ours / Song) compares implementations and hardware "
            "together. A failed case shows the most pieces reached within its time limit.", ""]
    rows = []
    for r in [c for c in cases if c["kind"] == "song"]:
        ours = r.get("our_minutes")
        rows.append([r["label"], _shape(r), _fmt(r["voxels"]), r["pieces_asked"], _fmt(r["pieces_reached"]),
                     r["seed"], _fmt(r["times"].get("partition")), _fmt(ours), _fmt(r.get("song_minutes")),
                     _fmt(r.get("ratio")) if r.get("ratio") is not None else ("–" if r["success"] else
                                                                             f"> {_fmt((ours or 0) / r['song_minutes'])}"
                                                                             if r.get("song_minutes") and ours else "–"),
                     _ver(r), _fmt(r.get("piece_cv")),
                     _fmt((r.get("partition_stats") or {}).get("piece_min_mean")),
                     _fmt((r.get("partition_stats") or {}).get("piece_last_mean")),
                     _fmt(r.get("fill_ratio")), _fmt(r.get("peak_rss_mb")), _why(r)])
    out += _table(["case", "grid", "voxels", "K", "reached", "seed", "partition s", "ours min", "Song min",
                   "ours/Song", "verified", "piece CV", "min/mean", "last/mean", "fill", "peak MB", "failure"], rows)

    out += ["## 2. Records: most pieces on small cubes", "",
            "K goes up from 3 with one seed until an attempt is not reached within its limit (or the cube's budget "
            "is spent); every reached puzzle is verified.", ""]
    rows = []
    for r in [c for c in cases if c["kind"] == "records"]:
        tried = ", ".join(f"{a['pieces']}:{_fmt(a['seconds'], 2)}s{'' if a['success'] else ' ✗'}"
                          for a in r.get("attempts") or [])
        rows.append([r["label"], r.get("song_record"), _fmt(r.get("record")), "yes" if r.get("matches_song") else "no",
                     r.get("stop_reason") or r.get("error"), _fmt(r.get("peak_rss_mb")), tried])
    out += _table(["cube", "Song", "ours", ">= Song", "stopped because", "peak MB", "K: partition time"], rows)

    out += ["## 3. Corpus", ""]
    C = S.get("corpus")
    if not C or not C.get("runs"):
        out += ["Not run: " + next((n for n in results["notes"] if n.startswith("corpus")), "no models") + ".", ""]
    else:
        out += [f"{C['runs']} runs, {C['successes']} verified puzzles (success rate {_fmt(100 * C['success_rate'])} %); "
                f"median partition {_fmt(C['median_partition_seconds'])} s, median of all stages "
                f"{_fmt(C['median_total_seconds'])} s (load, voxelize, partition, verify, meshes; exports are "
                "timed in the other sections). Grids are the voxels asked along the longest side and the grid "
                "made; fill is the median voxel volume over mesh volume.", ""]
        rows = []
        for name, m in C["models"].items():
            rows.append([name, ", ".join(f"{k}: {v}" for k, v in m["grids"].items()), f"{m['successes']}/{m['runs']}",
                         _fmt(m["median_fill"]), _fmt(m["median_partition_seconds"]), _fmt(m["median_total_seconds"]),
                         ", ".join(f"{k} {v}" for k, v in sorted(m["statuses"].items())), m["first_failure"] or ""])
        out += _table(["model", "grids", "verified", "fill", "median partition s", "median total s", "outcomes",
                       "first failure"], rows)
        rows = [[k, f"{g['successes']}/{g['runs']}", _fmt(g["median_partition_seconds"])] for k, g in C["groups"].items()]
        out += _table(["setting", "verified", "median partition s"], rows)

    out += ["## 4. Scaling", ""]
    for series, title in (("grid", "against grid size (K fixed)"), ("pieces", "against pieces (grid fixed)")):
        sc = S["scaling"][series]
        fit = sc["fit"]
        rows = [[p["grid"], _fmt(p["x"]), _fmt(p["seconds"]), "yes" if p["success"] else f"no (best {p['reached']})"]
                for p in sc["points"]]
        remark = (" The low R² says the time is not a power of the size over this range (see the table)."
                  if fit.get("r2") is not None and fit["r2"] < 0.5 else "")
        out += [f"Partition time {title}, {results['scaling_model']}: growth exponent "
                f"{_fmt(fit['exponent'])} (least squares on log-log over {fit['points']} reached points, "
                f"R² {_fmt(fit['r2'])}).{remark}", ""]
        out += _table(["grid", "voxels" if series == "grid" else "K", "partition s", "reached"], rows)

    out += ["## 5. CAD solids: ours against per-voxel boolean fusion", ""]
    cad = S["cad"]
    if cad.get("ours_seconds") is None:
        out += [f"Not measured: {cad.get('ours_status')}, {cad.get('ours_error', '')}", ""]
    else:
        out += [f"Puzzle: {results['cad_label']}, {cad['pieces']} pieces, {cad['voxels']} voxels. Ours "
                f"(`interlock.solids.brep.piece_solid`, every piece): {_fmt(cad['ours_seconds'])} s "
                f"({_fmt(cad['ours_per_voxel'] * 1000)} ms per voxel), all valid: {cad['ours_valid']}.", ""]
        if cad.get("methods"):
            out += ["The baselines build one box per voxel (faces on the piece boundary inset by the clearance) and "
                    "fuse them with build123d: (a) one boolean at a time, then `clean()`; (b) "
                    "`boxes[0].fuse(*boxes[1:]).clean()`. They are slow, so each ran on a subset only "
                    "(listed below; ours was timed on the same pieces in the same process). The whole-puzzle "
                    "baseline figures are **estimates, not measurements**: extrapolated linearly per voxel from the "
                    "subset (a lower bound when the cost grows faster than the piece) and, where the subset has "
                    "pieces of different sizes, from a power law t = a·v^b fitted to them and summed over the "
                    "puzzle's piece sizes. The inset-box union also keeps the clearance-sized slivers at concave "
                    "edges that the exact erosion removes, so its volume is slightly larger.", ""]
            rows = [["ours (`piece_solid`)", "same pieces", "–", "1", _fmt(cad["ours_seconds"]) + " (measured)", "1",
                     "–", "–", "yes" if cad["ours_valid"] else "NO"]]
            names = {"sequential": "(a) one boolean at a time", "multi": "(b) one multi-argument fuse"}
            for method, m in cad["methods"].items():
                est = _fmt(m["linear_estimate_seconds"])
                ratio = _fmt(m["vs_ours_linear_estimate"])
                if m.get("power_estimate_seconds") is not None:
                    est += f" linear / {_fmt(m['power_estimate_seconds'])} power (b={_fmt(m['fit']['exponent'])})"
                    ratio += f" / {_fmt(m['vs_ours_power_estimate'])}"
                rows.append([names[method], "; ".join(m["subset"]), _fmt(m["subset_seconds"]),
                             _fmt(m["vs_ours_subset"]), est, ratio,
                             f"{_fmt(m['volume'], 6)} vs {_fmt(m['exact_volume'], 6)}", str(m["faces"]),
                             "yes" if m["valid"] else "NO"])
            out += _table(["method", "subset", "subset s", "x ours (same pieces)", "whole puzzle s",
                           "x ours (whole, est.)", "subset volume mm³ vs exact", "subset faces", "valid"], rows)
        else:
            out += [f"Baselines not measured: {cad.get('baseline_status')}: {cad.get('baseline_error')}", ""]

    V = S["verification"]
    out += ["## 6. Verification cost against partition cost", "",
            f"Over {V['cases']} generated puzzles, verification took a median {_fmt(V['median_ratio'])} x the "
            f"partition time (max {_fmt(V['max_ratio'])} x); every puzzle verified: {V['all_verified']}. Verify time "
            f"grows like voxels^{_fmt(V['fit_verify_vs_voxels']['exponent'])} across these cases.", ""]
    rows = [[r["kind"], r["label"], _fmt(r["voxels"]), _fmt(r["pieces"]), _fmt(r["partition_seconds"]),
             _fmt(r["verify_seconds"]), _fmt(r["ratio"])] for r in V["rows"] if r["kind"] != "corpus"]
    out += _table(["kind", "case", "voxels", "pieces", "partition s", "verify s", "verify/partition"], rows)

    out += ["## Stage times of the full-pipeline cases", "",
            "Seconds per stage (meshes = eroded triangle meshes and volumes; solids = B-rep per piece; "
            "export_step writes one file per piece and the assembly; export_3mf includes the plate layout).", ""]
    stage_cols = [s for s in STAGES if any((c.get("times") or {}).get(s) is not None
                                           for c in cases if c["kind"] == "song")]
    rows = []
    for r in [c for c in cases if c["kind"] == "song" and c["status"] == "ok"]:
        rows.append([f"{r['label']} K={r['pieces_asked']}"] + [_fmt(r["times"].get(s)) for s in stage_cols]
                    + [_fmt(r.get("peak_rss_mb"))])
    out += _table(["case"] + stage_cols + ["peak MB"], rows)
    out += _whole_run_markdown(cases)
    return "\n".join(out).rstrip() + "\n"


#: The stage columns of the whole-run table (the summary's timing names), in pipeline order.
WHOLE_RUN_STAGES: tuple[str, ...] = ("partition", "verify", "solids", "export stl", "export step", "export 3mf",
                                     "export scad", "export freecad", "render")


def _whole_run_markdown(cases: list[dict]) -> list[str]:
    """The "Whole run" section: per case, both runs' wall and CPU seconds, stage times and the ratios."""
    whole = [c for c in cases if c["kind"] == "whole_run"]
    if not whole:
        return []
    out = ["## 7. Whole run: default `interlock make` against `" + " ".join(WHOLE_RUN_YARDSTICK) + "`", "",
           "Each case runs `interlock make` as a child process twice, the yardstick (`"
           + " ".join(WHOLE_RUN_YARDSTICK) + "`: the partition and the meshes) first, then the default run (every "
           "default format and picture). *CPU s* is the child's user + system time, its worker processes included "
           f"(`RUSAGE_CHILDREN`); *other* is wall time outside the timed stages (start-up, imports, report). Goal "
           f"(issue 19): default at most {WHOLE_RUN_GOAL:g}x the yardstick, in wall and in CPU time.", ""]
    rows = []
    for r in whole:
        if r["status"] != "ok":
            rows.append([r["label"], _fmt(r.get("pieces_asked")), "–", r["status"], "–", "–"]
                        + ["–"] * (len(WHOLE_RUN_STAGES) + 1) + [(r.get("error") or "")[:80]])
            continue
        for mode in ("yardstick", "default"):
            run = r["whole_run"][mode]
            timings = run.get("timings") or {}
            other = run["wall_seconds"] - sum(v for k, v in timings.items())
            ratio = (f"{_fmt(r['ratio_wall'])} / {_fmt(r['ratio_cpu'])}" if mode == "default" else "1")
            rows.append([r["label"], _fmt(r.get("pieces_asked")), mode, _fmt(run["wall_seconds"]),
                         _fmt(run["cpu_seconds"]), ratio]
                        + [_fmt(timings.get(s)) for s in WHOLE_RUN_STAGES] + [_fmt(other), ""])
    out += _table(["case", "K", "run", "wall s", "CPU s", "x yardstick (wall / CPU)"]
                  + [f"{s} s" for s in WHOLE_RUN_STAGES] + ["other s", "failure"], rows)
    return out


def _environment() -> dict:
    from importlib import metadata

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 1024**3
    except (ValueError, OSError, AttributeError):
        memory = None
    try:  # which partitioner was measured (it changes often)
        partition_sha = hashlib.sha256((_REPO_ROOT / "generator" / "core" / "partition.py").read_bytes()).hexdigest()[:12]
    except OSError:
        partition_sha = None
    return {"cpu": cpu, "cpus": os.cpu_count(), "memory_gb": memory, "python": platform.python_version(),
            "partition_sha256": partition_sha,
            "numpy": np.__version__, "build123d": _version_of(metadata, "build123d"),
            "platform": platform.platform(terse=True)}


def _version_of(metadata, name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "?"


# ----------------------------------------------------------------------------------------------------------
# entry point


def run_bench(quick: bool, out_dir: Path, only: str | None = None) -> int:
    """Run the suite (``quick``: one small case of each kind, under a minute) and write the results.

    Writes ``out_dir/results.json``, ``out_dir/BENCHMARKS.md`` and ``out_dir/benchmarks.png``; the full suite
    also writes ``BENCHMARKS.md`` and ``docs/benchmarks.png`` at the repository root. ``only`` (one of
    :data:`SECTIONS`, e.g. ``"whole-run"``) runs that section alone and writes only into ``out_dir`` (the root
    files hold a full run). Returns 0, or 1 when a generated puzzle failed verification or a whole run failed.
    Raises BadInputError for an unknown section.
    """
    if only is not None and only not in SECTIONS:
        raise BadInputError(f"--only {only!r}: not a section; use one of {', '.join(SECTIONS)}")
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out_dir}: cannot create the benchmark folder: {exc.strerror or exc}") from exc
    began = time.perf_counter()
    environment = _environment()
    plan = _plan(quick)
    runner = _Runner()
    cases: list[dict] = []
    wanted = set(SECTIONS) if only is None else {only}
    print(f"interlock bench{' --quick' if quick else ''}{f' --only {only}' if only else ''}: results go to {out_dir}",
          flush=True)
    for note in plan.notes:
        print(f"  note: {note}", flush=True)

    def section(title: str, items: list[Case], job: str = "puzzle") -> list[dict]:
        print(f"== {title} ({len(items)} case{'s' if len(items) != 1 else ''})", flush=True)
        done: list[dict] = []
        failed_grids: dict[tuple, dict] = {}
        for n, case in enumerate(items, 1):
            grid_key = (case.model, case.voxels, case.cube, case.size)
            if case.kind == "corpus" and grid_key in failed_grids:
                rec = _base_record(case)
                prior = failed_grids[grid_key]
                rec.update(status=prior["status"], error=prior["error"], not_run="same grid failed to load or "
                           "voxelize in an earlier case", voxels_asked=case.voxels)
            else:
                what = (f"K from {case.extra.get('k_start', 3)} up" if case.kind == "records"
                        else f"K={case.pieces} seed {case.seed}")
                print(f"  [{case.kind} {n}/{len(items)}] {case.label} {what} ...", flush=True)
                rec = runner.run(job, case)
                if rec["status"] == "bad_input" and rec.get("grid_shape") is None:
                    failed_grids[grid_key] = rec
            print(f"    {_line(rec)}", flush=True)
            done.append(rec)
        return done

    if "song" in wanted:
        cases += section("Song 2012 Table 1", plan.song)
    if "records" in wanted:
        cases += section("records on small cubes", plan.records, job="records")
    if "corpus" in wanted:
        cases += section("corpus", plan.corpus)
    if "scaling" in wanted:
        cases += section("scaling", plan.scaling)
    if "cad" in wanted:
        cases += _cad_section(runner, plan)
    if "whole-run" in wanted:
        cases += section(f"whole run: interlock make, default against {' '.join(WHOLE_RUN_YARDSTICK)}",
                         plan.whole_run, job="whole_run")

    starts = [c["start_rss_mb"] for c in cases if c.get("start_rss_mb")]
    results = {
        "quick": quick, "version": __version__, "environment": environment, "only": only,
        "results_file": str(out_dir / "results.json"),
        "wall_seconds": time.perf_counter() - began, "baseline_rss_mb": _median(starts),
        "settings": {"short_seconds": SHORT_SECONDS, "repeats": REPEATS, "clearance": CLEARANCE,
                     "model_size": MODEL_SIZE, "case_fields": list(CASE_FIELDS), "stages": list(STAGES)},
        "scaling_model": plan.scaling[0].label.split(" ")[0] if plan.scaling else "–",
        "cad_label": plan.cad.label, "cad_subset_note": plan.cad_subset_note,
        "scaling_titles": _scaling_titles(plan.scaling), "notes": plan.notes, "cases": cases,
    }
    write_results(results, out_dir, root=not quick and only is None)
    bad = [c for c in cases if c["kind"] in _PUZZLE_KINDS and c.get("verification") and not c["verification"]["ok"]]
    bad += [c for c in cases if c["kind"] == "whole_run" and not c["success"]]
    print(f"done in {_fmt(results['wall_seconds'])} s: {out_dir / 'results.json'}, {out_dir / 'BENCHMARKS.md'}"
          + ("" if quick or only else f", {_REPO_ROOT / 'BENCHMARKS.md'}"), flush=True)
    if bad:
        print(f"{len(bad)} case(s) failed verification or did not run: {', '.join(c['label'] for c in bad)}",
              flush=True)
        return 1
    return 0


def _whole_run_line(rec: dict) -> str:
    """One progress line for a finished whole-run case."""
    if rec["status"] != "ok":
        return f"{rec['status'].upper()}: {rec.get('error')}"
    low, high = rec["whole_run"]["yardstick"], rec["whole_run"]["default"]
    return (f"default {_fmt(high['wall_seconds'])} s wall, {_fmt(high['cpu_seconds'])} CPU-s; yardstick "
            f"{_fmt(low['wall_seconds'])} s, {_fmt(low['cpu_seconds'])} CPU-s; ratio {_fmt(rec['ratio_wall'])} x "
            f"wall, {_fmt(rec['ratio_cpu'])} x CPU")


def _cad_section(runner: _Runner, plan: _Plan) -> list[dict]:
    """The CAD cases: our solids, then the naive baselines (when ours were made)."""
    print("== CAD solids: ours against per-voxel boolean fusion", flush=True)
    cad_ours = runner.run("cad_ours", plan.cad)
    if cad_ours["status"] == "ok":
        print(f"    ours: {len(cad_ours['per_piece'])} solids of {cad_ours['voxels']} voxels in "
              f"{_fmt(cad_ours['ours_seconds'])} s, all valid: {cad_ours['success']}", flush=True)
        base_case = Case(**{**asdict(plan.cad), "timeout": plan.cad.extra["baseline_timeout"]})
        print(f"    baselines, slow by design: {plan.cad_subset_note} ...", flush=True)
        cad_base = runner.run("cad_baseline", base_case)
    else:
        print(f"    {_line(cad_ours)}", flush=True)
        cad_base = {**_base_record(plan.cad), "status": "not_run", "error": "the CAD puzzle was not made"}
    cad_ours["kind"], cad_base["kind"] = "cad", "cad_baseline"
    return [cad_ours, cad_base]


_PUZZLE_KINDS = ("song", "corpus", "scaling")


def summarize(results: dict) -> dict:
    """The per-kind summaries of results.json, computed from its raw ``cases`` alone."""
    cases = results["cases"]
    corpus = [c for c in cases if c["kind"] == "corpus"]
    skipped = next((n for n in results["notes"] if n.startswith("corpus")), "no corpus models")
    empty = {**_base_record(Case("cad", "", "cube")), "status": "not_run"}
    return {
        "song": _song_summary([c for c in cases if c["kind"] == "song"]),
        "records": [{"label": c["label"], "song": c.get("song_record"), "ours": c.get("record"),
                     "stop_reason": c.get("stop_reason")} for c in cases if c["kind"] == "records"],
        "corpus": _corpus_summary(corpus) if corpus else {"skipped": skipped},
        "scaling": _scaling_summary([c for c in cases if c["kind"] == "scaling"]),
        "cad": _cad_summary(next((c for c in cases if c["kind"] == "cad"), empty),
                            next((c for c in cases if c["kind"] == "cad_baseline"), empty),
                            results.get("cad_subset_note", "")),
        "verification": _verification_summary([c for c in cases if c["kind"] in _PUZZLE_KINDS]),
        "whole_run": [{"label": c["label"], "pieces": c.get("pieces_asked"), "status": c["status"],
                       "ratio_wall": c.get("ratio_wall"), "ratio_cpu": c.get("ratio_cpu"),
                       "goal": WHOLE_RUN_GOAL} for c in cases if c["kind"] == "whole_run"],
    }


def with_hand_sections(generated: str, existing: str | None) -> str:
    """``generated`` followed by the hand-measured part of ``existing`` (from :data:`HAND_MARKER` on), so a full
    run refreshes its own tables without dropping what was measured by hand; ``generated`` alone when
    ``existing`` is None or has no marker."""
    if not existing or HAND_MARKER not in existing:
        return generated
    return generated.rstrip("\n") + "\n\n" + existing[existing.index(HAND_MARKER):]


def write_results(results: dict, out_dir: Path, root: bool) -> None:
    """(Re)compute the summaries and write results.json, the plot and BENCHMARKS.md into ``out_dir``; with
    ``root``, also BENCHMARKS.md and docs/benchmarks.png at the repository root."""
    out_dir = Path(out_dir)
    results["summaries"] = summarize(results)
    try:
        (out_dir / "results.json").write_text(json.dumps(results, indent=1, default=_json_default) + "\n")
        plot = out_dir / "benchmarks.png"
        note = _plot(results, plot)
        notes = results["notes"] + ([note] if note else [])
        report = {**results, "notes": notes}
        (out_dir / "BENCHMARKS.md").write_text(markdown(report, None if note else "benchmarks.png"))
        if root and (_REPO_ROOT / "pyproject.toml").is_file():
            if not note:
                (_REPO_ROOT / "docs").mkdir(exist_ok=True)
                shutil.copyfile(plot, _REPO_ROOT / "docs" / "benchmarks.png")
            root_md = _REPO_ROOT / "BENCHMARKS.md"
            existing = root_md.read_text(encoding="utf-8") if root_md.is_file() else None
            root_md.write_text(with_hand_sections(markdown(report, None if note else "docs/benchmarks.png"), existing),
                               encoding="utf-8")
    except OSError as exc:
        raise OutputError(f"{out_dir}: cannot write the benchmark results: {exc.strerror or exc}") from exc


def rebuild_report(out_dir: Path = Path("outputs/bench")) -> None:
    """Rewrite the summaries, plot and BENCHMARKS.md from an existing ``out_dir/results.json`` without running
    anything (after a change to the report itself). The root copies are rewritten for a full run's results."""
    results = json.loads((Path(out_dir) / "results.json").read_text())
    results.setdefault("cad_subset_note", (results.get("summaries") or {}).get("cad", {}).get("subset_note", ""))
    write_results(results, Path(out_dir), root=not results["quick"])


def _json_default(value):
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (set, tuple)):
        return list(value)
    return str(value)
