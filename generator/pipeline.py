"""`interlock make` end to end: load -> voxelize -> partition -> verify -> solids -> export -> render.

Each stage is a call into its own module with plain data; this module only sequences them and times them.
:func:`compute` does the work in memory (nothing is written); :func:`write` writes an output folder
atomically (a temporary folder beside the destination, renamed at the end), so a failed or interrupted run
leaves nothing behind. The Python API (:mod:`interlock.api`) and the command line both call these two.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import __version__
from .errors import BadInputError, OutputError, UnreachableError, param
from .export.formats import FORMATS
from .options import MakeOptions, WriteOptions, check_clearance, check_make_options, check_write_options, default_of
from .puzzle import Puzzle, VoxelGrid

if TYPE_CHECKING:
    from .show.report import Summary

def default_out_dir(name: str) -> Path:
    """``outputs/<model name>/`` in the current folder."""
    return Path("outputs") / name


def check_destination(destination: Path, force: bool, model: Path | None = None) -> None:
    """Refuse an output folder that cannot or must not be written, before any heavy work.

    Without ``force`` an existing path is refused. With it, only an earlier interlock output may be
    replaced (see :func:`replaceable_output`), never a link, the current folder, one holding it, or one
    holding the input model. The nearest existing ancestor must be a writable folder. This is an early,
    friendly check only: :func:`atomic_output` claims the destination for real when it swaps the new
    folder in, so a folder created meanwhile is never replaced.
    """
    destination = Path(destination)
    try:
        if os.path.isdir(os.path.dirname(os.path.abspath(destination))):
            clear_stale_partials(Path(os.path.abspath(destination)).parent, Path(os.path.abspath(destination)).name)
    except (OSError, ValueError):
        pass  # the checks below report an unusable path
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
        if destination.is_symlink():
            raise OutputError(f"{destination}: is a symbolic link, so {param('force')} will not replace it; give the "
                              f"folder it points to or another {param('out')}")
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
        problem = replaceable_output(destination)
        if problem is not None:
            raise OutputError(f"{destination}: is not an interlock output folder ({problem}), so {param('force')} "
                              f"will not replace it; choose another {param('out')}")
    ancestor = where.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"{ancestor}: is not a folder, so {destination} cannot be created; choose another {param('out')}")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        why = "read-only file system" if _read_only(ancestor) else "permission denied"
        raise OutputError(f"{ancestor}: cannot create {destination} here ({why}); choose another {param('out')}")


#: Names interlock writes at the top of an output folder, and inside its ``pieces/`` folder. A folder holding
#: anything else (a user's notes, another subfolder, a link) is not an earlier output and is never replaced.
# [tidy] the extensions of the formats' files come from the registry (Format.suffix); png/gif are the pictures.
_OUTPUT_NAME = re.compile(r"(puzzle\.json|puzzle\.params\.json|report\.md|viewer\.html|[A-Za-z0-9_-]+\.(png|gif|"
                          + "|".join(sorted({re.escape(f.suffix) for f in FORMATS.values()})) + "))")
_PIECE_NAME = re.compile(r"piece-[0-9]+\.(stl|step)")


def replaceable_output(folder: Path) -> str | None:
    """Why ``folder`` is not an earlier interlock output that ``force`` may replace, or None if it is one.

    An earlier output is a real folder (not a link) with a valid interlock ``puzzle.json`` (read with
    :func:`interlock.puzzle_file.read_puzzle_json`) and nothing but regular files of the names interlock
    writes, plus its ``pieces/`` folder of piece files. An empty folder may be replaced too.
    """
    from .puzzle_file import read_puzzle_json

    folder = Path(folder)
    if folder.is_symlink() or not folder.is_dir():
        return "not a folder"
    try:
        entries = sorted(os.scandir(folder), key=lambda e: e.name)
    except OSError as exc:
        return f"cannot list it: {exc.strerror or exc}"
    if not entries:
        return None
    names = {entry.name for entry in entries}
    if "puzzle.json" not in names:
        return "no puzzle.json"
    for entry in entries:
        if entry.name == "pieces" and entry.is_dir(follow_symlinks=False):
            try:
                inner = list(os.scandir(entry.path))
            except OSError as exc:
                return f"cannot list pieces/: {exc.strerror or exc}"
            for item in inner:
                if not (item.is_file(follow_symlinks=False) and _PIECE_NAME.fullmatch(item.name)):
                    return f"pieces/{_shown(item.name)} is not a file interlock writes"
            continue
        if not (entry.is_file(follow_symlinks=False) and _OUTPUT_NAME.fullmatch(entry.name)):
            return f"{_shown(entry.name)} is not a file interlock writes"
    try:
        read_puzzle_json(folder / "puzzle.json")
    except BadInputError:
        return "its puzzle.json is not a valid interlock puzzle file"
    return None


def _shown(name: str) -> str:
    """A file name for a message, with control characters escaped."""
    return name.encode("unicode_escape", "backslashreplace").decode("ascii") if not name.isprintable() else name


def _read_only(folder: Path) -> bool:
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        return False


#: Signals that end a run like Ctrl-C (the command line turns each into KeyboardInterrupt).
INTERRUPT_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")

_interrupts: list[int] = []


def note_interrupt(signum: int) -> None:
    """Record that an interrupting signal arrived (the command line's handler calls this first).

    A KeyboardInterrupt raised inside a library can be swallowed (trimesh catches BaseException around
    its optional imports) or turned into another error (a C extension interrupted while it initialises
    raises ImportError); the record survives both, so the run still ends as interrupted.
    """
    _interrupts.append(signum)


def interrupted() -> bool:
    """Whether an interrupting signal arrived since :func:`clear_interrupts`."""
    return bool(_interrupts)


def clear_interrupts() -> None:
    """Forget earlier interrupts (at the start of a command)."""
    _interrupts.clear()


def raise_if_interrupted() -> None:
    """Raise KeyboardInterrupt if an interrupt arrived and was swallowed somewhere."""
    if _interrupts:
        raise KeyboardInterrupt


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT), SIGTERM and SIGHUP while the output folder is swapped in or cleaned up.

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
    for number in (getattr(signal, name, None) for name in INTERRUPT_SIGNALS):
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


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # someone else's process: alive
    return True


def clear_stale_partials(parent: Path, name: str) -> list[Path]:
    """Remove what killed runs left beside ``parent/name``; returns what was removed or restored.

    A run writes into ``.NAME.partial-PID-*`` and moves an earlier output it replaces to ``.NAME.old-PID``.
    SIGKILL (or a power cut) leaves them. Here a partial folder of a process that no longer exists is
    removed; an ``.old`` folder of a dead run is moved back to ``NAME`` when nothing is there (the run died
    between its two renames, so it is the user's only copy), else removed. Only real folders owned by
    this user are touched; folders of live processes are left alone.
    """
    pattern = re.compile(rf"\.{re.escape(name)}\.(partial|old)-([0-9]+)(-.*)?")
    touched: list[Path] = []
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return touched
    for entry in entries:
        match = pattern.fullmatch(entry.name)
        if match is None or int(match.group(2)) == os.getpid() or _pid_alive(int(match.group(2))):
            continue
        try:
            if not entry.is_dir(follow_symlinks=False) or entry.stat(follow_symlinks=False).st_uid != os.getuid():
                continue
            path = Path(entry.path)
            if match.group(1) == "old" and not os.path.lexists(parent / name):
                from .safe_paths import rename_noreplace

                rename_noreplace(path, parent / name)
            else:
                with signals_deferred():
                    shutil.rmtree(path)
            touched.append(path)
        except OSError:
            continue  # someone else is cleaning it, or it is not ours to remove
    return touched


@contextmanager
def atomic_output(destination: Path, force: bool) -> Iterator[Path]:
    """Yield a fresh temporary folder beside ``destination``; on success it replaces ``destination``.

    On any error (or Ctrl-C) the temporary folder is removed and ``destination`` is left as it was.
    Error messages name ``destination``, not the temporary folder.

    The swap never replaces what it did not check: the new folder is renamed in with
    :func:`interlock.safe_paths.rename_noreplace`, which fails if anything exists at ``destination`` by
    then (another run's result, a folder a user made meanwhile): that is an :class:`OutputError` (exit 4)
    and the other thing stays. With ``force`` an earlier output is first renamed aside, checked again
    with :func:`replaceable_output` once it can no longer change under us, and only then removed.
    """
    from .safe_paths import rename_noreplace

    destination = Path(destination)
    if os.path.lexists(destination) and not force:
        raise OutputError(f"{destination}: already exists; use {param('force')} to replace it or choose another {param('out')}")
    if os.path.lexists(destination) and (destination.is_symlink() or not destination.is_dir()):
        raise OutputError(f"{destination}: exists and is not a folder; choose another {param('out')}")
    target = Path(os.path.abspath(destination))
    parent = target.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        clear_stale_partials(parent, target.name)
        work = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-{os.getpid()}-", dir=parent))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(work, 0o777 & ~umask)  # mkdtemp makes it private; the output folder should not be
    except OSError as exc:
        raise OutputError(f"{parent}: cannot create the output folder {destination}: {exc.strerror or exc}; "
                          f"{_output_hint(exc)}") from exc

    def cleanup() -> None:
        with signals_deferred():
            shutil.rmtree(work, ignore_errors=True)

    taken = f"{destination}: was created by someone else while this run was working (another run?); it was " \
            f"left as it is and nothing was written; choose another {param('out')}"
    try:
        yield work
        with signals_deferred():
            raise_if_interrupted()  # a Ctrl-C swallowed inside a library still ends the run, before the swap
            old = None
            if force and os.path.lexists(target):
                old = parent / f".{target.name}.old-{os.getpid()}"
                rename_noreplace(target, old)
                problem = replaceable_output(old)
                if problem is not None:
                    try:
                        rename_noreplace(old, target)
                    except OSError:
                        kept = parent / f".{target.name}.kept-{os.getpid()}"
                        os.rename(old, kept)
                        raise OutputError(f"{destination}: was replaced by another folder while this run was "
                                          f"working ({problem}); that folder is kept as {kept}; choose another "
                                          f"{param('out')}") from None
                    raise OutputError(f"{destination}: is no longer an interlock output folder ({problem}), so "
                                      f"{param('force')} did not replace it; choose another {param('out')}")
            try:
                rename_noreplace(work, target)
            except FileExistsError:
                if old is not None:
                    kept = parent / f".{target.name}.kept-{os.getpid()}"  # not a name clear_stale_partials takes
                    os.rename(old, kept)
                    raise OutputError(f"{destination}: was created by someone else while this run was working "
                                      f"(another run?); it was left as it is, and the earlier output is kept as "
                                      f"{kept}; choose another {param('out')}") from None
                raise OutputError(taken) from None
            except OSError:
                if old is not None:
                    rename_noreplace(old, target)
                raise
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
    except OutputError as exc:
        cleanup()
        text = exc.message.replace(str(work), str(destination))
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
    smooth : SmoothComputed or None
        Smooth surface only: the printed pieces and what was lost (:mod:`interlock.pipeline_smooth`).
    warnings : list of str
        Printability warnings (:mod:`interlock.advice`), with parameter markers (render them with
        :func:`interlock.errors.render`).
    """

    options: MakeOptions
    loaded: Any
    grid: VoxelGrid
    puzzle: Puzzle
    checks: list
    volumes: dict[int, float]
    timings: dict[str, float]
    smooth: Any = None
    warnings: list[str] = field(default_factory=list)


class PartitionProgress:
    """The partition stage's progress bar, and how many pieces were cut so far (for the overrun message)."""

    def __init__(self, bar_factory: Callable[..., object] | None, pieces: int) -> None:
        self.bar = _bar(bar_factory, pieces, "partition")
        self.done = 0

    def __call__(self, done: int, total: int) -> None:
        self.bar.update(done - self.done)
        self.done = done

    def close(self) -> None:
        self.bar.close()


def _loaded_model(options: MakeOptions):
    """The input mesh as a LoadedMesh: a file, an in-memory ``trimesh.Trimesh``, or the demo model."""
    from .core.default_model import default_model
    from .core.load import load_mesh, prepare_mesh

    model = options.model
    how = {"size": options.size, "up": options.up, "repair": options.repair}
    if model is None:
        return prepare_mesh(default_model(), name="demo", **how)
    if isinstance(model, (str, os.PathLike)):
        return load_mesh(Path(model), **how)
    import trimesh

    if isinstance(model, trimesh.Trimesh):
        name = str(model.metadata.get("name") or "model") if isinstance(model.metadata, dict) else "model"
        return prepare_mesh(model, name=name, **how)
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
    from .solids.erosion import contact_fills, eroded_volume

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
    if options.surface == "smooth":  # smooth surface (issue 15): its own stages
        from .pipeline_smooth import compute_smooth
        return compute_smooth(options, loaded, watch, bar_factory)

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

    progress = PartitionProgress(bar_factory, options.pieces)

    def overrun() -> UnreachableError:
        done = progress.done
        return UnreachableError(
            f"could not cut {options.pieces} pieces within {param('time_limit', format(options.time_limit, 'g'))} "
            f"s (stopped while cutting piece {done + 1} of {options.pieces} from {grid.count} voxels); use fewer "
            f"{param('voxels')}, fewer {param('pieces')} or a longer {param('time_limit')}",
            best_pieces=done + 1 if done else 0)

    try:
        with watch.stage("partition"), time_limit(options.time_limit * 1.1 + 1.0, overrun):
            puzzle = partition(grid, PartitionOptions(
                pieces=options.pieces, seed=options.seed, beta=options.beta,
                key_direction=options.key_direction, time_limit=options.time_limit, jobs=options.jobs),
                progress=progress)
    finally:
        progress.close()

    with watch.stage("verify"):
        checks = verify_puzzle(puzzle.labels, puzzle.disassembly, filled=grid.filled)
    failed = [c for c in checks if not c.ok]
    if failed:
        raise UnreachableError(f"the generated puzzle failed verification ({failed[0].name}: {failed[0].detail}); "
                               f"try another {param('seed')}", best_pieces=0)
    with watch.stage("solids"):
        fills = contact_fills(puzzle.labels)  # issue 18: self-contact slits closed
        volumes = {p: eroded_volume(puzzle.piece_voxels(p), puzzle.pitch, options.clearance, fills.get(p))
                   for p in range(1, puzzle.piece_count + 1)}
    from .advice import make_warnings

    counts = np.bincount(np.asarray(puzzle.labels).ravel(), minlength=puzzle.piece_count + 1)
    warnings = make_warnings(float(extents.max()), float(puzzle.pitch),
                             {p: int(counts[p]) for p in range(1, puzzle.piece_count + 1)},
                             scaled=options.size is not None)
    return Computed(options=options, loaded=loaded, grid=grid, puzzle=puzzle, checks=checks, volumes=volumes,
                    timings=dict(watch.seconds), warnings=warnings)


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
    from .export.formats import ExportJob, piece_surfaces, write_formats
    from .puzzle_file import puzzle_document, write_puzzle_json

    check_write_options(options)
    from .options import check_labels

    check_labels(computed.options.surface, options.labels)  # issue 20: --labels is voxel-only
    model = computed.options.model
    check_destination(destination, options.force, Path(model) if isinstance(model, (str, os.PathLike)) else None)
    if computed.smooth is not None:  # smooth surface (issue 15)
        from .pipeline_smooth import write_smooth
        return write_smooth(computed, destination, options, bar_factory)
    watch = Stopwatch()
    watch.seconds.update(computed.timings)
    puzzle, loaded, grid = computed.puzzle, computed.loaded, computed.grid
    clearance = computed.options.clearance
    with atomic_output(destination, options.force) as work:
        with watch.stage("solids"):
            meshes, polygons = piece_surfaces(puzzle, clearance, bar_factory, options.jobs)  # issue 19: shared
        labelled = None
        if options.labels:  # issue 20: engraved piece numbers, the same boxes in every format
            from .solids.labels import engrave_all, engrave_mesh, plan_labels

            with watch.stage("solids"):
                labelled = plan_labels(puzzle.labels, puzzle.pitch, clearance, computed.options.min_wall)
                meshes = engrave_all(engrave_mesh, meshes, labelled[0], puzzle, clearance, options.jobs)
        job = ExportJob(puzzle=puzzle, clearance=clearance, folder=work, meshes=meshes, plate=options.plate,
                        plate_margin=options.plate_margin, stage=watch.stage, bar_factory=bar_factory,
                        jobs=options.jobs, engravings=labelled[0] if labelled else None, polygons=polygons)
        for _ in write_formats(job, options.formats):
            pass
        source = {"file": loaded.source_file, "sha256": loaded.sha256}
        if loaded.source_file is None:
            source["builtin"] = loaded.name
        opts = computed.options
        made_by = {"name": "interlock", "version": __version__, "beta": opts.beta,
                   "voxels": opts.voxels if opts.pitch is None else None, "size": opts.size}
        if opts.up != default_of(MakeOptions, "up"):  # only what differs, so a default run's bytes stay as they were
            made_by["up"] = opts.up
        if opts.repair:
            made_by["repair"] = True
        if labelled is not None:  # issue 20: what verify needs to re-derive the engraved meshes
            from .solids.labels import labels_record

            made_by["labels"] = labels_record(*labelled, min_wall=opts.min_wall)
        extra = {"generator": made_by, "mesh_volume": float(grid.mesh_volume)}
        document = puzzle_document(puzzle, clearance, source, job.piece_files, computed.volumes, extra=extra)
        write_puzzle_json(work / "puzzle.json", document)
        summary = build_summary(computed, watch, destination)
        if labelled is not None:  # issue 20
            from .solids.labels import labels_summary

            summary["labels"], skipped_warnings = labels_summary(*labelled, pitch=puzzle.pitch, clearance=clearance)
            summary["warnings"] = list(summary["warnings"]) + skipped_warnings
        if job.plates is not None:
            summary["plates"] = job.plates
        with watch.stage("solids"):
            summary["first_print"] = first_print(computed, meshes, options, job.layout)
        _write_pictures_and_report(summary, work, options, computed, meshes, watch, bar_factory, job.colors)
    return summary


def memory_capped() -> bool:
    """Whether this process runs under an address-space limit (``--max-memory``, or ``ulimit -v``)."""
    try:
        import resource

        return resource.getrlimit(resource.RLIMIT_AS)[0] != resource.RLIM_INFINITY
    except (ImportError, AttributeError, OSError, ValueError):
        return False


def _isolated_when_capped(draw: Callable[[], list[str]]) -> list[str]:
    """Run ``draw`` (the pictures) in a forked child when memory is capped; returns its list of names.

    VTK and its OpenGL driver do not report a failed allocation: under a cap they crash the process
    (SIGSEGV, abort) or fail to load. In a child, such a crash only ends the child, and the run ends with
    :class:`UnreachableError` (exit 3) while the atomic output removes the partial folder. The child keeps
    the same cap. Without a cap (or without ``fork``) ``draw`` runs here.
    """
    import signal
    import sys

    if not memory_capped() or not hasattr(os, "fork"):
        return draw()
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    reader, writer = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: draw, report the names, never return into the caller's code
        status = 1
        try:
            os.close(reader)
            quiet = os.open(os.devnull, os.O_WRONLY)  # VTK and EGL print pages of warnings as they fail
            os.dup2(quiet, 1)
            os.dup2(quiet, 2)
            import faulthandler

            faulthandler.disable()  # a crash here is reported by the parent, in one line
            names = draw()
            os.write(writer, "\n".join(names).encode("utf-8", "surrogateescape"))
            status = 0
        except MemoryError:
            status = 3
        except BaseException:  # noqa: BLE001 - the parent reports it
            status = 1
        finally:
            os._exit(status)
    os.close(writer)
    try:
        chunks = []
        while True:
            chunk = os.read(reader, 65536)
            if not chunk:
                break
            chunks.append(chunk)
        _, status = os.waitpid(pid, 0)
    except BaseException:
        try:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        except OSError:
            pass
        raise
    finally:
        os.close(reader)
    if os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0:
        text = b"".join(chunks).decode("utf-8", "surrogateescape")
        return text.split("\n") if text else []
    raise_if_interrupted()
    how = (f"crashed ({signal.Signals(os.WTERMSIG(status)).name})" if os.WIFSIGNALED(status)
           else "failed")
    raise UnreachableError(f"out of memory: drawing the pictures {how} under the memory limit "
                           f"({param('max_memory_mb')}); use {param('render')} or a larger {param('max_memory_mb')}")


def build_summary(computed: Computed, watch: Stopwatch, out_dir: Path | None) -> Summary:
    """The run summary behind the summary table, report.md and ``--json``."""
    from .errors import render
    from .show.report import grid_summary, pieces_summary

    loaded, grid, puzzle, options = computed.loaded, computed.grid, computed.puzzle, computed.options
    mesh = loaded.mesh
    summary: Summary = {
        "title": loaded.name,
        "input": {"file": loaded.source_file or f"(built-in {loaded.name} model)", "sha256": loaded.sha256,
                  "triangles": int(len(mesh.faces)), "volume": float(mesh.volume),
                  "extents_mm": [round(float(e), 4) for e in mesh.extents],
                  "scale": loaded.scale, "up": getattr(loaded, "up", "+z"), "repairs": list(loaded.repairs),
                  "repair": loaded.repair.as_dict() if getattr(loaded, "repair", None) is not None else None},
        "warnings": [render(w) for w in computed.warnings],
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
    if computed.smooth is not None:  # smooth surface (issue 15)
        summary["smooth"] = dict(computed.smooth.info)
    return summary


def first_print(computed: Computed, meshes: dict, options: WriteOptions, layout: Any) -> dict:
    """The facts behind the report's "First print" guide: the file to slice, the overhangs of each piece as
    the plates lay it out (:func:`interlock.advice.overhangs`), the plate and the cell size."""
    from .advice import overhangs

    formats = set(options.formats)
    rows = [{"piece": o.piece, "area_mm2": round(o.area, 1), "over_piece_mm2": round(o.over_piece, 1),
             "height_mm": round(o.height, 2)} for o in overhangs(meshes, layout)]
    from .export.threemf import plate_paths

    plates = [path.name for path in plate_paths("plate.3mf", layout.plate_count)] if "3mf" in formats else []
    return {"plate_file": plates[0] if plates else None, "plate_files": plates,
            "edit_file": "puzzle.scad" if "scad" in formats else ("assembly.step" if "step" in formats else None),
            "plate": list(options.plate), "pitch": float(computed.puzzle.pitch),
            "cells_along": int(max(computed.grid.shape)), "overhangs": rows}


def _write_pictures_and_report(summary: Summary, work: Path, options: WriteOptions, computed: Computed, meshes: dict,
                               watch: Stopwatch, bar_factory=None, colors: tuple | None = None) -> None:
    """Pictures, viewer and report (the report lists every file written, so it comes last); ``colors``: the
    export job's piece colours (issue 20: one colouring for every output)."""
    puzzle = computed.puzzle
    if options.render:
        try:
            from .show.render import render_all
            from .show.viewer import write_viewer
        except ImportError as exc:  # pragma: no cover - rendering is part of the package
            raise BadInputError(f"rendering is unavailable ({exc}); use {param('render')}") from exc
        with watch.stage("render"):
            def draw() -> list[str]:
                bar = _bar(bar_factory, 6, "render", unit="picture")
                drawn = render_all(meshes, puzzle, work, source_mesh=computed.loaded.mesh, grid=computed.grid,
                                   progress=lambda name, done, total: bar.update(), jobs=options.jobs,
                                   colors=colors)
                bar.close()
                write_viewer(meshes, puzzle, work / "viewer.html", colors=colors)
                return [Path(p).name for p in drawn]

            images = _isolated_when_capped(draw)
        summary["images"] = list(images)
    summary["timings"] = dict(watch.seconds)
    summary["files"] = sorted(p.relative_to(work).as_posix() for p in work.rglob("*") if p.is_file())
    from .show.report import write_report

    write_report(summary, work)
    summary["files"] = sorted(set(summary["files"]) | {"report.md"})
