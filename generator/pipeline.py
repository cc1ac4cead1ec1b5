"""`interlock make` end to end: load -> voxelize -> partition -> verify -> solids -> export -> render.

Each stage is a call into its own module with plain data; this module only sequences them and times them.
:func:`compute` does the work in memory (nothing is written); :func:`write` writes an output folder
atomically (a temporary folder beside the destination, renamed at the end), so a failed or interrupted run
leaves nothing behind. The Python API (:mod:`interlock.api`) and the command line both call these two.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator

import numpy as np

from . import __version__
from .errors import BadInputError, OutputError, UnreachableError, param
from .options import MakeOptions, WriteOptions, check_clearance, check_make_options, check_write_options
from .puzzle import Puzzle, VoxelGrid

if TYPE_CHECKING:
    from .show.report import Summary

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
        raise OutputError(f"{destination}: cannot use this path as {param('out')} ({exc}); choose another {param('out')}") from exc
    where = Path(os.path.abspath(destination))
    if exists:
        if not force:
            raise OutputError(f"{destination}: already exists; use {param('force')} to replace it or choose another {param('out')}")
        if not destination.is_dir():
            raise OutputError(f"{destination}: exists and is not a folder; choose another {param('out')}")
        real = destination.resolve()
        cwd = Path.cwd().resolve()
        if real == cwd or real in cwd.parents:
            raise OutputError(f"{destination}: is the current folder or holds it, so it cannot be replaced; "
                              f"choose another {param('out')}")
        if model is not None and real in Path(model).resolve().parents:
            raise OutputError(f"{destination}: holds the input model {Path(model).name}, so it cannot be "
                              f"replaced; choose another {param('out')}")
        if not (destination / "puzzle.json").is_file() and any(destination.iterdir()):
            raise OutputError(f"{destination}: is not an interlock output folder (no puzzle.json), so {param('force')} "
                              f"will not replace it; choose another {param('out')}")
    ancestor = where.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"{ancestor}: is not a folder, so {destination} cannot be created; choose another {param('out')}")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        why = "read-only file system" if _read_only(ancestor) else "permission denied"
        raise OutputError(f"{ancestor}: cannot create {destination} here ({why}); choose another {param('out')}")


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
        return f"free some disk space or choose another {param('out')}"
    return f"choose another {param('out')}"


@contextmanager
def atomic_output(destination: Path, force: bool) -> Iterator[Path]:
    """Yield a fresh temporary folder beside ``destination``; on success it replaces ``destination``.

    On any error (or Ctrl-C) the temporary folder is removed and ``destination`` is left as it was.
    Error messages name ``destination``, not the temporary folder.
    """
    destination = Path(destination)
    if destination.exists() and not force:
        raise OutputError(f"{destination}: already exists; use {param('force')} to replace it or choose another {param('out')}")
    if destination.exists() and not destination.is_dir():
        raise OutputError(f"{destination}: exists and is not a folder; choose another {param('out')}")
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
        if isinstance(cause, OSError) and param("out") not in exc.message:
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




@dataclass
class Computed:
    """A puzzle computed in memory: everything :func:`write` needs, and nothing written yet.

    Attributes
    ----------
    options : MakeOptions
        What was asked for.
    loaded : LoadedMesh
        The checked, repaired and scaled input mesh (``interlock.core.load``).
    grid : VoxelGrid
        The voxelized model.
    puzzle : Puzzle
        The verified puzzle.
    checks : list of Check
        The independent verification of the puzzle (all passed).
    volumes : dict
        Piece id -> exact volume in mm^3 after the clearance erosion.
    timings : dict
        Stage name -> seconds.
    """

    options: MakeOptions
    loaded: Any
    grid: VoxelGrid
    puzzle: Puzzle
    checks: list
    volumes: dict[int, float]
    timings: dict[str, float]


def _loaded_model(options: MakeOptions):
    """The input mesh as a LoadedMesh: a file, an in-memory ``trimesh.Trimesh``, or the demo model."""
    from .core.default_model import default_model
    from .core.load import load_mesh, prepare_mesh

    model = options.model
    if model is None:
        return prepare_mesh(default_model(), name="demo", size=options.size)
    if isinstance(model, (str, os.PathLike)):
        return load_mesh(Path(model), size=options.size)
    import trimesh

    if isinstance(model, trimesh.Trimesh):
        name = str(model.metadata.get("name") or "model") if isinstance(model.metadata, dict) else "model"
        return prepare_mesh(model, name=name, size=options.size)
    raise BadInputError(f"{param('model')} must be a file path or a trimesh.Trimesh, not {type(model).__name__}")


def compute(options: MakeOptions, bar_factory: Callable[..., object] | None = None,
            on_loaded: Callable[[Any], None] | None = None) -> Computed:
    """Load, voxelize, partition and verify in memory. Writes nothing.

    Parameters
    ----------
    options : MakeOptions
        What to compute.
    bar_factory : callable, optional
        ``bar_factory(total=..., desc=..., unit=...)`` makes a progress bar with ``update(n)``/``close()``.
    on_loaded : callable, optional
        Called with the LoadedMesh once it is loaded and checked, before any heavy work (the command line
        checks its output folder there).

    Returns
    -------
    Computed

    Raises
    ------
    BadInputError, UnreachableError
        With one line naming the parameter or the reason.
    """
    from .core.partition import PartitionOptions, partition
    from .core.verify import verify_puzzle
    from .core.voxelize import voxelize
    from .solids.erosion import eroded_volume

    check_make_options(options)
    watch = Stopwatch()
    with watch.stage("load"):
        loaded = _loaded_model(options)
    mesh = loaded.mesh
    extents = np.asarray(mesh.extents, dtype=float)
    pitch = options.pitch if options.pitch is not None else float(extents.max()) / options.voxels
    label = loaded.source_file or loaded.name
    check_clearance(options.clearance, pitch, extents, label=label)
    if on_loaded is not None:
        on_loaded(loaded)

    with watch.stage("voxelize"):
        try:
            grid = voxelize(mesh, voxels=None if options.pitch is not None else options.voxels,
                            pitch=options.pitch)
        except BadInputError as err:  # the voxelizer does not know the file name
            raise BadInputError(f"{label}: {err.message}") from err
    if grid.count < 2 * options.pieces:
        raise BadInputError(
            f"{label}: {grid.count} voxels are too few for {options.pieces} pieces (at least "
            f"{2 * options.pieces}); use more {param('voxels')} or fewer {param('pieces')}")

    bar = _bar(bar_factory, options.pieces, "partition")
    state = {"n": 0}

    def on_progress(done: int, total: int) -> None:
        bar.update(done - state["n"])
        state["n"] = done

    def overrun() -> UnreachableError:
        done = state["n"]
        return UnreachableError(
            f"could not cut {options.pieces} pieces within {param('time_limit', format(options.time_limit, 'g'))} "
            f"s (stopped while cutting piece {done + 1} of {options.pieces} from {grid.count} voxels); use fewer "
            f"{param('voxels')}, fewer {param('pieces')} or a longer {param('time_limit')}",
            best_pieces=done + 1 if done else 0)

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
                               f"try another {param('seed')}", best_pieces=0)
    with watch.stage("solids"):
        volumes = {p: eroded_volume(puzzle.piece_voxels(p), puzzle.pitch, options.clearance)
                   for p in range(1, puzzle.piece_count + 1)}
    return Computed(options=options, loaded=loaded, grid=grid, puzzle=puzzle, checks=checks, volumes=volumes,
                    timings=dict(watch.seconds))


def write(computed: Computed, destination: Path, options: WriteOptions,
          bar_factory: Callable[..., object] | None = None) -> Summary:
    """Write the output folder ``destination`` atomically; returns the run summary.

    Parameters
    ----------
    computed : Computed
        From :func:`compute`.
    destination : Path
        The output folder; it must not exist unless ``options.force`` (and then only an earlier output).
    options : WriteOptions
        Formats, plate, pictures, force.
    bar_factory : callable, optional
        Makes progress bars (see :func:`compute`).

    Returns
    -------
    Summary
        The run summary (:class:`interlock.show.report.Summary`), with the files written.

    Raises
    ------
    BadInputError, OutputError
        For bad write options, or a folder that cannot or must not be written.
    """
    from .export.formats import ExportJob, write_formats
    from .puzzle_file import puzzle_document, write_puzzle_json
    from .solids.erosion import piece_mesh

    check_write_options(options)
    model = computed.options.model
    check_destination(destination, options.force, Path(model) if isinstance(model, (str, os.PathLike)) else None)
    watch = Stopwatch()
    watch.seconds.update(computed.timings)
    puzzle, loaded, grid = computed.puzzle, computed.loaded, computed.grid
    clearance = computed.options.clearance
    with atomic_output(destination, options.force) as work:
        with watch.stage("solids"):
            bar = _bar(bar_factory, puzzle.piece_count, "meshes")
            meshes = {}
            for piece in range(1, puzzle.piece_count + 1):
                meshes[piece] = piece_mesh(puzzle.piece_voxels(piece), puzzle.pitch, clearance, puzzle.origin)
                bar.update()
            bar.close()
        job = ExportJob(puzzle=puzzle, clearance=clearance, folder=work, meshes=meshes, plate=options.plate,
                        plate_margin=options.plate_margin, stage=watch.stage, bar_factory=bar_factory)
        for _ in write_formats(job, options.formats):
            pass
        source = {"file": loaded.source_file, "sha256": loaded.sha256}
        if loaded.source_file is None:
            source["builtin"] = loaded.name
        opts = computed.options
        extra = {
            "generator": {"name": "interlock", "version": __version__, "beta": opts.beta,
                          "voxels": opts.voxels if opts.pitch is None else None, "size": opts.size},
            "mesh_volume": float(grid.mesh_volume),
        }
        document = puzzle_document(puzzle, clearance, source, job.piece_files, computed.volumes, extra=extra)
        write_puzzle_json(work / "puzzle.json", document)
        summary = build_summary(computed, watch, destination)
        if job.plates is not None:
            summary["plates"] = job.plates
        _write_pictures_and_report(summary, work, options, computed, meshes, watch, bar_factory)
    return summary


def build_summary(computed: Computed, watch: Stopwatch, out_dir: Path | None) -> Summary:
    """The run summary behind the summary table, report.md and ``--json``."""
    from .show.report import grid_summary, pieces_summary

    loaded, grid, puzzle, options = computed.loaded, computed.grid, computed.puzzle, computed.options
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
        "pieces": pieces_summary(puzzle, computed.volumes),
        "verification": [{"name": c.name, "ok": c.ok, "detail": c.detail} for c in computed.checks],
        "partition": {k: (round(v, 3) if isinstance(v, float) else v) for k, v in puzzle.stats.items()},
        "timings": dict(watch.seconds),
        "out_dir": None if out_dir is None else str(out_dir),
        "files": [],
        "images": [],
    }


def _write_pictures_and_report(summary: Summary, work: Path, options: WriteOptions, computed: Computed, meshes: dict,
                               watch: Stopwatch, bar_factory=None) -> None:
    """Pictures, viewer and report (the report lists every file written, so it comes last)."""
    puzzle = computed.puzzle
    if options.render:
        try:
            from .show.render import render_all
            from .show.viewer import write_viewer
        except ImportError as exc:  # pragma: no cover - rendering is part of the package
            raise BadInputError(f"rendering is unavailable ({exc}); use {param('render')}") from exc
        with watch.stage("render"):
            bar = _bar(bar_factory, 6, "render", unit="picture")
            images = render_all(meshes, puzzle, work, source_mesh=computed.loaded.mesh, grid=computed.grid,
                                progress=lambda name, done, total: bar.update())
            bar.close()
            write_viewer(meshes, puzzle, work / "viewer.html")
        summary["images"] = [Path(p).name for p in images]
    summary["timings"] = dict(watch.seconds)
    summary["files"] = sorted(p.relative_to(work).as_posix() for p in work.rglob("*") if p.is_file())
    from .show.report import write_report

    write_report(summary, work)
    summary["files"] = sorted(set(summary["files"]) | {"report.md"})
