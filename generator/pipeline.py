"""`interlock make` end to end: load -> voxelize -> partition -> verify -> solids -> export -> render.

Each stage is a call into its own module with plain data; this module only sequences them, times them,
checks options before any heavy work, and writes the output folder atomically (a temporary folder beside
the destination, renamed at the end), so a failed or interrupted run leaves nothing behind.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from . import __version__
from .errors import BadInputError, OutputError, UnreachableError
from .puzzle import DIRECTION_NAMES, Puzzle, VoxelGrid
from .solids.plate import DEFAULT_MARGIN  # print-cad

#: Every output format, and the ones written by default.
ALL_FORMATS = ("stl", "step", "scad", "3mf", "freecad", "fcstd", "xmpuzzle", "puzzlecad")
DEFAULT_FORMATS = ("stl", "step", "scad", "3mf", "freecad")
MAX_VOXELS_ALONG_SIDE = 400
MAX_PIECES = 2000


@dataclass
class MakeOptions:
    """What the user asked for; validated by :func:`check_options` before any heavy work."""

    model: Path | None = None          # None: the built-in demo model
    out: Path | None = None            # default outputs/<model name>/
    pieces: int = 6
    voxels: int | None = 10
    pitch: float | None = None
    clearance: float = 0.1
    size: float | None = None
    seed: int = 0
    beta: float = 3.0
    key_direction: str = "+z"
    time_limit: float = 120.0
    formats: tuple[str, ...] = DEFAULT_FORMATS
    plate: tuple[float, float] = (220.0, 220.0)
    plate_margin: float = DEFAULT_MARGIN  # print-cad: free border kept on every side of the bed (mm)
    render: bool = True
    force: bool = False
    max_memory_mb: float | None = None


@dataclass
class WrittenPieces:
    """What the export stage hands on: per-piece file map (relative paths), analytic volumes and meshes."""

    files: dict[int, dict[str, str]]
    volumes: dict[int, float]
    meshes: dict[int, object]
    plates: dict | None = None  # print-cad: interlock.solids.plate.layout_summary of the plate layout


@dataclass
class MakeResult:
    """What a run produced: the puzzle, where it was written, and the summary shown to the user."""

    puzzle: Puzzle
    out_dir: Path
    summary: dict = field(default_factory=dict)


def parse_formats(text: str) -> tuple[str, ...]:
    """``"stl,step"`` -> ("stl", "step"); ``"all"`` -> every format. Unknown names are a clear error."""
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    if not names:
        raise BadInputError("--formats is empty; give a comma list such as stl,step,scad,3mf or 'all'")
    if "all" in names:
        return ALL_FORMATS
    unknown = [n for n in names if n not in ALL_FORMATS]
    if unknown:
        raise BadInputError(f"--formats: unknown format {unknown[0]!r}; use a comma list of {', '.join(ALL_FORMATS)} "
                            f"or 'all'")
    if "fcstd" in names and "freecad" not in names:
        names.append("freecad")
    return tuple(n for n in ALL_FORMATS if n in names)


def check_options(options: MakeOptions) -> None:
    """Refuse absurd options before loading anything, naming the limit."""
    if options.pieces < 3:
        raise BadInputError(f"--pieces {options.pieces}: an interlocking puzzle needs at least 3 pieces")
    if options.pieces > MAX_PIECES:
        raise BadInputError(f"--pieces {options.pieces} is above the limit of {MAX_PIECES}")
    if options.pitch is not None:
        if not np.isfinite(options.pitch) or options.pitch <= 0:
            raise BadInputError(f"--pitch {options.pitch:g} must be a positive number of millimetres")
    elif options.voxels is None or options.voxels < 1:
        raise BadInputError(f"--voxels {options.voxels} must be at least 1 (cells along the longest side)")
    elif options.voxels > MAX_VOXELS_ALONG_SIDE:
        raise BadInputError(f"--voxels {options.voxels} is above the limit of {MAX_VOXELS_ALONG_SIDE} cells "
                            f"along the longest side")
    if not np.isfinite(options.clearance) or options.clearance <= 0:
        raise BadInputError(f"--clearance {options.clearance:g} must be a positive number of millimetres "
                            f"(0.05 to 0.15 is usual for FDM)")
    if options.size is not None and (not np.isfinite(options.size) or options.size <= 0):
        raise BadInputError(f"--size {options.size:g} must be a positive number of millimetres")
    if options.beta <= 0 or not np.isfinite(options.beta):
        raise BadInputError(f"--beta {options.beta:g} must be positive (1 to 6 is sensible)")
    if options.key_direction not in DIRECTION_NAMES:
        raise BadInputError(f"--key-direction {options.key_direction!r}: use one of {' '.join(DIRECTION_NAMES)}")
    if not np.isfinite(options.time_limit) or options.time_limit <= 0:
        raise BadInputError(f"--time-limit {options.time_limit:g} must be a positive number of seconds")
    if not (np.isfinite(options.plate).all() and min(options.plate) > 0):
        raise BadInputError(f"--plate {options.plate[0]:g}x{options.plate[1]:g} must be positive millimetres, "
                            f"e.g. 220x220")
    if not (np.isfinite(options.plate_margin) and 0 <= options.plate_margin < min(options.plate) / 2):  # print-cad
        raise BadInputError(f"--plate-margin {options.plate_margin:g} must be 0 or more and less than half the plate "
                            f"(default {DEFAULT_MARGIN:g} mm)")
    if options.seed < 0:
        raise BadInputError(f"--seed {options.seed} must be 0 or more")
    if options.max_memory_mb is not None and not (np.isfinite(options.max_memory_mb) and options.max_memory_mb > 0):
        raise BadInputError(f"--max-memory {options.max_memory_mb:g} must be a positive number of megabytes")
    if options.pitch is not None and options.clearance >= options.pitch / 4:
        raise BadInputError(f"--clearance {options.clearance:g} mm is not below a quarter of --pitch "
                            f"{options.pitch:g} mm; use a --pitch above {4 * options.clearance:g} or a "
                            f"--clearance below {options.pitch / 4:g}")


def check_clearance(clearance: float, pitch: float, extents: np.ndarray, label: str | None = None) -> None:
    """The clearance must stay below a quarter of the voxel pitch, or the pieces lose their shape.

    ``label`` (the model's file name) starts the message when given.
    """
    if clearance >= pitch / 4:
        longest = float(np.max(extents))
        suggestion = longest * (4 * clearance / pitch) * 1.25
        raise BadInputError(
            f"{label + ': ' if label else ''}--clearance {clearance:g} mm is not below a quarter of the voxel pitch {pitch:.4g} mm: the model is "
            f"only {longest:.4g} mm long (units may not be mm); scale it with e.g. --size {suggestion:.0f} "
            f"or use a smaller --clearance")


def default_out_dir(name: str) -> Path:
    """``outputs/<model name>/`` in the current folder."""
    return Path("outputs") / name


def check_destination(destination: Path, force: bool, model: Path | None = None) -> None:
    """Refuse an output folder that cannot or must not be written, before any heavy work.

    Without ``force`` an existing path is refused. With it, only a folder that is empty or holds a
    ``puzzle.json`` (an earlier output) may be replaced, never the current folder, one holding it, or one
    holding the input model. The nearest existing ancestor must be a writable folder.
    """
    destination = Path(destination)
    try:
        os.lstat(destination)
        exists = True
    except (FileNotFoundError, NotADirectoryError):
        exists = False
    except (OSError, ValueError) as exc:  # e.g. a NUL byte, a name too long, no permission to look
        raise OutputError(f"{destination}: cannot use this path as --out ({exc}); choose another --out") from exc
    where = Path(os.path.abspath(destination))
    if exists:
        if not force:
            raise OutputError(f"{destination}: already exists; use --force to replace it or choose another --out")
        if not destination.is_dir():
            raise OutputError(f"{destination}: exists and is not a folder; choose another --out")
        real = destination.resolve()
        cwd = Path.cwd().resolve()
        if real == cwd or real in cwd.parents:
            raise OutputError(f"{destination}: is the current folder or holds it, so it cannot be replaced; "
                              f"choose another --out")
        if model is not None and real in Path(model).resolve().parents:
            raise OutputError(f"{destination}: holds the input model {Path(model).name}, so it cannot be "
                              f"replaced; choose another --out")
        if not (destination / "puzzle.json").is_file() and any(destination.iterdir()):
            raise OutputError(f"{destination}: is not an interlock output folder (no puzzle.json), so --force "
                              f"will not replace it; choose another --out")
    ancestor = where.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"{ancestor}: is not a folder, so {destination} cannot be created; choose another --out")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        why = "read-only file system" if _read_only(ancestor) else "permission denied"
        raise OutputError(f"{ancestor}: cannot create {destination} here ({why}); choose another --out")


def _read_only(folder: Path) -> bool:
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        return False


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) and SIGTERM while the output folder is swapped in or cleaned up.

    A signal that arrives meanwhile is only noted, and raised again once the block ends, so a rename
    pair is never split and a temporary folder is never left half-removed. The CLI also imports trimesh
    inside it: trimesh catches BaseException around its optional imports, which would swallow a Ctrl-C.
    (The Python-level handlers are swapped rather than the thread's signal mask, because any thread may
    receive the signal while the handler always runs in the main thread.)
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    previous = {}
    for number in (signal.SIGINT, getattr(signal, "SIGTERM", None)):
        if number is None:
            continue
        handler = signal.getsignal(number)
        if handler in (signal.SIG_IGN, None):
            continue  # ignored stays ignored; None: installed outside Python, leave it alone
        previous[number] = handler
        signal.signal(number, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
        if held:
            signal.raise_signal(held[0])  # now handled as usual (Ctrl-C raises KeyboardInterrupt)


def _output_hint(exc: OSError) -> str:
    import errno

    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "free some disk space or choose another --out"
    return "choose another --out"


@contextmanager
def atomic_output(destination: Path, force: bool) -> Iterator[Path]:
    """Yield a fresh temporary folder beside ``destination``; on success it replaces ``destination``.

    On any error (or Ctrl-C) the temporary folder is removed and ``destination`` is left as it was.
    Error messages name ``destination``, not the temporary folder.
    """
    destination = Path(destination)
    if destination.exists() and not force:
        raise OutputError(f"{destination}: already exists; use --force to replace it or choose another --out")
    if destination.exists() and not destination.is_dir():
        raise OutputError(f"{destination}: exists and is not a folder; choose another --out")
    target = Path(os.path.abspath(destination))
    parent = target.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=parent))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(work, 0o777 & ~umask)  # mkdtemp makes it private; the output folder should not be
    except OSError as exc:
        raise OutputError(f"{parent}: cannot create the output folder {destination}: {exc.strerror or exc}; "
                          f"{_output_hint(exc)}") from exc

    def cleanup() -> None:
        with signals_deferred():
            shutil.rmtree(work, ignore_errors=True)

    try:
        yield work
        with signals_deferred():
            old = None
            if target.exists():
                old = parent / f".{target.name}.old-{os.getpid()}"
                os.replace(target, old)
            try:
                os.replace(work, target)
            except OSError:
                if old is not None:
                    os.replace(old, target)
                raise
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
    except OutputError as exc:
        cleanup()
        text = str(exc).replace(str(work), str(destination))
        cause = exc.__cause__ or exc.__context__
        if isinstance(cause, OSError) and "--out" not in text:
            text += f"; {_output_hint(cause)}"
        raise OutputError(text) from exc
    except OSError as exc:
        cleanup()
        raise OutputError(f"{destination}: cannot write the output: {exc.strerror or exc}; "
                          f"{_output_hint(exc)}") from exc
    except BaseException:
        cleanup()
        raise


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def _bar(factory, total: int, desc: str, unit: str = "piece"):
    """A progress bar from ``factory`` (tqdm-like), or one that does nothing."""
    return factory(total=total, desc=desc, unit=unit) if factory is not None else _NoBar()


@contextmanager
def time_limit(seconds: float, expired: Callable[[], BaseException]) -> Iterator[None]:
    """Raise ``expired()`` inside the block if it runs longer than ``seconds`` (SIGALRM).

    A backstop for ``--time-limit``: the partitioner watches its own deadline between pieces, but a
    single piece of a huge grid can take far longer. Only active in the main thread where SIGALRM exists.
    """
    import signal
    import threading

    if (not hasattr(signal, "setitimer") or threading.current_thread() is not threading.main_thread()
            or not np.isfinite(seconds)):
        yield
        return

    def fire(signum, frame) -> None:  # noqa: ARG001 - signal handler signature
        raise expired()

    previous = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, max(seconds, 1e-3))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _per_piece(build: Callable, cells: dict, puzzle: Puzzle, clearance: float, bar_factory, desc: str) -> dict:
    """``build(cells, pitch, clearance, origin)`` for every piece, with a progress bar."""
    bar = _bar(bar_factory, len(cells), desc)
    built = {}
    for piece, piece_cells in cells.items():
        built[piece] = build(piece_cells, puzzle.pitch, clearance, puzzle.origin)
        bar.update()
    bar.close()
    return built


class Stopwatch:
    """Times named stages for the summary."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        started = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - started


def make_puzzle(options: MakeOptions, bar_factory: Callable[..., object] | None = None) -> MakeResult:
    """Run every stage and write the output folder. Raises InterlockError subclasses on failure.

    ``bar_factory(total=..., desc=...)`` makes a progress bar with ``update(n)`` / ``close()`` (e.g. tqdm);
    None disables bars.
    """
    from .core.default_model import default_model
    from .core.load import load_mesh, prepare_mesh
    from .core.partition import PartitionOptions, partition
    from .core.verify import verify_puzzle
    from .core.voxelize import voxelize

    check_options(options)
    watch = Stopwatch()
    with watch.stage("load"):
        if options.model is None:
            loaded = prepare_mesh(default_model(), name="demo", size=options.size)
        else:
            loaded = load_mesh(options.model, size=options.size)
    mesh = loaded.mesh
    extents = np.asarray(mesh.extents, dtype=float)
    pitch = options.pitch if options.pitch is not None else float(extents.max()) / options.voxels
    check_clearance(options.clearance, pitch, extents, label=loaded.source_file or loaded.name)
    out_dir = Path(options.out) if options.out is not None else default_out_dir(loaded.name)
    check_destination(out_dir, options.force, options.model)

    with watch.stage("voxelize"):
        try:
            grid = voxelize(mesh, voxels=None if options.pitch is not None else options.voxels,
                            pitch=options.pitch)
        except BadInputError as err:  # the voxelizer does not know the file name
            label = loaded.source_file or loaded.name
            raise BadInputError(f"{label}: {err}") from err
    if grid.count < 2 * options.pieces:
        raise BadInputError(
            f"{loaded.source_file or loaded.name}: {grid.count} voxels are too few for {options.pieces} pieces "
            f"(at least {2 * options.pieces}); use more --voxels or fewer --pieces")

    bar = _bar(bar_factory, options.pieces, "partition")
    state = {"n": 0}

    def on_progress(done: int, total: int) -> None:
        bar.update(done - state["n"])
        state["n"] = done

    def overrun() -> UnreachableError:
        done = state["n"]
        return UnreachableError(
            f"could not cut {options.pieces} pieces within --time-limit {options.time_limit:g} s (stopped while "
            f"cutting piece {done + 1} of {options.pieces} from {grid.count} voxels); use fewer --voxels, "
            f"fewer --pieces or a longer --time-limit", best_pieces=done + 1 if done else 0)

    try:
        with watch.stage("partition"), time_limit(options.time_limit * 1.1 + 1.0, overrun):
            puzzle = partition(grid, PartitionOptions(
                pieces=options.pieces, seed=options.seed, beta=options.beta,
                key_direction=options.key_direction, time_limit=options.time_limit), progress=on_progress)
    finally:
        bar.close()

    with watch.stage("verify"):
        checks = verify_puzzle(puzzle.labels, puzzle.disassembly, filled=grid.filled)
    failed = [c for c in checks if not c.ok]
    if failed:
        raise UnreachableError(f"the generated puzzle failed verification ({failed[0].name}: {failed[0].detail}); "
                               f"try another --seed", best_pieces=0)

    with atomic_output(out_dir, options.force) as work:
        written = write_outputs(puzzle, grid, loaded, options, work, watch, bar_factory)
        summary = build_summary(puzzle, grid, loaded, options, checks, watch, written.volumes, out_dir)
        write_summary_files(summary, work, options, puzzle, loaded, grid, watch, written, bar_factory)
    return MakeResult(puzzle=puzzle, out_dir=out_dir, summary=summary)


def write_outputs(puzzle: Puzzle, grid: VoxelGrid, loaded, options: MakeOptions, work: Path,
                  watch: Stopwatch, bar_factory=None) -> WrittenPieces:
    """Write pieces, CAD files and puzzle.json into ``work``."""
    from .solids.erosion import eroded_volume, piece_mesh
    from .export.stl import write_piece_stls
    from .puzzle_file import puzzle_document, write_puzzle_json

    count = puzzle.piece_count
    formats = set(options.formats)
    piece_files: dict[int, dict[str, str]] = {p: {} for p in range(1, count + 1)}
    cells = {p: puzzle.piece_voxels(p) for p in range(1, count + 1)}
    with watch.stage("solids"):
        volumes = {p: eroded_volume(cells[p], puzzle.pitch, options.clearance) for p in cells}
        meshes = _per_piece(piece_mesh, cells, puzzle, options.clearance, bar_factory, "meshes")
    if "stl" in formats:
        with watch.stage("export stl"):
            for piece, path in write_piece_stls(meshes, work).items():
                piece_files[piece]["stl"] = path.relative_to(work).as_posix()
    if "step" in formats:
        from .export.step import write_assembly_step, write_piece_steps
        from .solids.brep import piece_solid
        with watch.stage("solids"):
            solids = _per_piece(piece_solid, cells, puzzle, options.clearance, bar_factory, "solids")
        with watch.stage("export step"):
            for piece, path in write_piece_steps(solids, work, puzzle.key).items():
                piece_files[piece]["step"] = path.relative_to(work).as_posix()
            write_assembly_step(solids, work / "assembly.step", puzzle.key)
    layout = None
    if "3mf" in formats or "scad" in formats or "puzzlecad" in formats:  # print-cad: puzzlecad too
        from .solids.plate import layout_plates
        with watch.stage("export 3mf"):
            layout = layout_plates(meshes, plate=options.plate, margin=options.plate_margin)  # print-cad
    plates = None
    if "3mf" in formats:
        from .export.threemf import write_plate_3mf
        from .solids.plate import layout_summary
        with watch.stage("export 3mf"):
            paths = write_plate_3mf(meshes, layout, work / "plate.3mf")
            plates = layout_summary(layout, [p.relative_to(work).as_posix() for p in paths])  # print-cad
    if "scad" in formats:
        from .export.scad import write_scad
        with watch.stage("export scad"):
            write_scad(puzzle, options.clearance, work, layout=layout)
    if "freecad" in formats:
        from .export.freecad import write_freecad_macro
        with watch.stage("export freecad"):
            macro = write_freecad_macro(puzzle, options.clearance, work)
        if "fcstd" in formats:
            from .export.freecad import build_fcstd
            with watch.stage("export fcstd"):
                build_fcstd(macro)
    if "xmpuzzle" in formats or "puzzlecad" in formats:
        from .export.burr import write_puzzlecad_scad, write_xmpuzzle
        with watch.stage("export burr"):
            if "xmpuzzle" in formats:
                write_xmpuzzle(puzzle, work / "puzzle.xmpuzzle")
            if "puzzlecad" in formats:
                write_puzzlecad_scad(puzzle, work / "puzzlecad.scad", clearance=options.clearance,
                                     layout=layout)  # print-cad
    source = {"file": loaded.source_file, "sha256": loaded.sha256}
    if loaded.source_file is None:
        source["builtin"] = loaded.name
    extra = {
        "generator": {"name": "interlock", "version": __version__, "beta": options.beta,
                      "voxels": options.voxels if options.pitch is None else None,
                      "size": options.size},
        "mesh_volume": float(grid.mesh_volume),
    }
    document = puzzle_document(puzzle, options.clearance, source, piece_files, volumes, extra=extra)
    write_puzzle_json(work / "puzzle.json", document)
    return WrittenPieces(files=piece_files, volumes=volumes, meshes=meshes, plates=plates)


def build_summary(puzzle: Puzzle, grid: VoxelGrid, loaded, options: MakeOptions, checks, watch: Stopwatch,
                  volumes: dict[int, float], out_dir: Path) -> dict:
    """The plain dict behind the summary table, report.md and ``--json`` (keys: see interlock.show.report)."""
    from .show.report import grid_summary, pieces_summary

    mesh = loaded.mesh
    return {
        "title": loaded.name,
        "input": {"file": loaded.source_file or f"(built-in {loaded.name} model)", "sha256": loaded.sha256,
                  "triangles": int(len(mesh.faces)), "volume": float(mesh.volume),
                  "extents_mm": [round(float(e), 4) for e in mesh.extents],
                  "scale": loaded.scale, "repairs": list(loaded.repairs)},
        "grid": grid_summary(grid),
        "puzzle": {"pieces": puzzle.piece_count, "seed": options.seed, "clearance": options.clearance,
                   "key": puzzle.key},
        "pieces": pieces_summary(puzzle, volumes),
        "verification": [{"name": c.name, "ok": c.ok, "detail": c.detail} for c in checks],
        "partition": {k: (round(v, 3) if isinstance(v, float) else v) for k, v in puzzle.stats.items()},
        "timings": dict(watch.seconds),
        "out_dir": str(out_dir),
        "files": [],
        "images": [],
    }


def write_summary_files(summary: dict, work: Path, options: MakeOptions, puzzle: Puzzle, loaded, grid: VoxelGrid,
                        watch: Stopwatch, written: WrittenPieces, bar_factory=None) -> None:
    """Pictures, viewer and report (the report lists every file written, so it comes last)."""
    meshes = written.meshes
    if options.render:
        try:
            from .show.render import render_all
            from .show.viewer import write_viewer
        except ImportError as exc:  # pragma: no cover - rendering is part of the package
            raise BadInputError(f"rendering is unavailable ({exc}); use --no-render") from exc
        with watch.stage("render"):
            bar = _bar(bar_factory, 6, "render", unit="picture")
            images = render_all(meshes, puzzle, work, source_mesh=loaded.mesh, grid=grid,
                                progress=lambda name, done, total: bar.update())
            bar.close()
            write_viewer(meshes, puzzle, work / "viewer.html")
        summary["images"] = [Path(p).name for p in images]
    if written.plates is not None:  # print-cad
        summary["plates"] = written.plates
    summary["timings"] = dict(watch.seconds)
    summary["files"] = sorted(p.relative_to(work).as_posix() for p in work.rglob("*") if p.is_file())
    try:
        from .show.report import write_report
    except ImportError:
        write_report = None
    if write_report is not None:
        write_report(summary, work)
        summary["files"] = sorted(set(summary["files"]) | {"report.md"})
