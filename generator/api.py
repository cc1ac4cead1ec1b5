"""The Python API: :func:`make` computes a puzzle in memory, :meth:`Result.write` writes it, :func:`verify`
re-checks a written folder and :func:`load` reads one back.

>>> import interlock
>>> result = interlock.make("bunny.stl", pieces=10, voxels=12, size=120)   # doctest: +SKIP
>>> result.write("outputs/bunny")                                          # doctest: +SKIP
>>> interlock.verify("outputs/bunny").ok                                   # doctest: +SKIP
True

Errors are :class:`~interlock.errors.InterlockError`; bad input is also a ``ValueError`` and an output
problem also an ``OSError``. The command line is a thin shell over these functions.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import trimesh

from .errors import BadInputError
from .options import MakeOptions, WriteOptions, default_of
from .puzzle import Puzzle

if TYPE_CHECKING:
    from .show.report import Summary

__all__ = ["Report", "Result", "load", "make", "verify"]


def _default(name: str) -> Any:
    return default_of(MakeOptions, name)


@dataclass
class Result:
    """A puzzle computed by :func:`make`, not yet written.

    Attributes
    ----------
    puzzle : Puzzle
        Labels per cell, pitch, origin and the disassembly order.
    checks : list of Check
        The independent verification (every check passed, or :func:`make` would have raised).
    summary : Summary
        The run summary (:class:`interlock.show.report.Summary`: input, grid, pieces, verification, timings);
        :meth:`write` adds the folder and the files written.
    """

    puzzle: Puzzle
    checks: list
    summary: "Summary"
    _computed: Any = field(repr=False)

    def write(self, folder: str | Path, formats: Sequence[str] | str = default_of(WriteOptions, "formats"),
              render: bool = True, force: bool = False, plate: tuple[float, float] = default_of(WriteOptions, "plate"),
              plate_margin: float = default_of(WriteOptions, "plate_margin"),
              progress: Callable[..., Any] | None = None,
              labels: bool = default_of(WriteOptions, "labels"),
              jobs: int | None = default_of(WriteOptions, "jobs")) -> Path:
        """Write the output folder atomically, as ``interlock make`` does.

        Parameters
        ----------
        folder : str or Path
            The output folder. It must not exist, unless ``force`` and it is an earlier interlock output.
        formats : sequence of str or str
            Output formats, e.g. ``("stl", "step")``, ``"stl,3mf"`` or ``"all"``.
        render : bool
            Draw the pictures and write the 3D viewer.
        force : bool
            Replace an earlier output folder.
        plate : (float, float)
            Print plate width and depth in mm.
        plate_margin : float
            Free border in mm kept on every side of the plate.
        progress : callable, optional
            Makes progress bars, e.g. ``tqdm.tqdm``.
        labels : bool
            Engrave each piece's number, 0.4 mm deep, on a face hidden when assembled, in every format
            (:mod:`interlock.solids.labels`; voxel surface only). A piece with no room is skipped with a
            warning in ``summary["warnings"]`` and report.md.
        jobs : int or None
            Processes for the per-piece work (meshes, solids, STEP files, pictures); None: every core. The
            files are the same bytes for any value.

        Returns
        -------
        Path
            The folder written.

        Raises
        ------
        OutputError
            When the folder cannot or must not be written; nothing is left behind.
        BadInputError
            For an unknown format or a bad plate, or ``labels`` on a smooth puzzle.
        """
        from .export.formats import parse_formats, with_needed
        from .pipeline import write

        chosen = parse_formats(formats) if isinstance(formats, str) else with_needed(tuple(formats))
        folder = Path(folder)
        self.summary = write(self._computed, folder,
                             WriteOptions(formats=chosen, plate=tuple(plate), plate_margin=float(plate_margin),
                                          render=render, force=force, labels=bool(labels), jobs=jobs),
                             bar_factory=progress)
        return folder


def make(model: str | Path | trimesh.Trimesh | None = None, *, pieces: int = _default("pieces"),
         voxels: int | None = _default("voxels"), pitch: float | None = _default("pitch"),
         clearance: float = _default("clearance"), size: float | None = _default("size"),
         seed: int = _default("seed"), beta: float = _default("beta"),
         key_direction: str = _default("key_direction"), time_limit: float = _default("time_limit"),
         surface: str = _default("surface"), min_wall: float = _default("min_wall"),
         up: str = _default("up"), repair: bool = _default("repair"), jobs: int | None = _default("jobs"),
         progress: Callable[..., Any] | None = None) -> Result:
    """Compute a verified recursive interlocking puzzle in memory; nothing is written.

    Parameters
    ----------
    model : str, Path, trimesh.Trimesh or None
        A mesh file (STL, OBJ, PLY, OFF, GLB/glTF, 3MF), an in-memory mesh, or None for the demo model.
    pieces : int
        Number of pieces (3 to 2000).
    voxels : int or None
        Cells along the model's longest side (ignored when ``pitch`` is given).
    pitch : float or None
        Cell edge in mm, instead of ``voxels``.
    clearance : float
        Gap per face in mm (below a quarter of the pitch).
    size : float or None
        Scale the model so its longest side is ``size`` mm.
    seed : int
        Random seed: the same input and seed give the same puzzle.
    beta : float
        Growth sharpness (1 to 6 is sensible).
    key_direction : str
        Direction the key slides out: ``+x -x +y -y +z -z``.
    time_limit : float
        Seconds the partition search may take.
    surface : str
        ``"voxel"`` (pieces are unions of cubes) or ``"smooth"`` (pieces keep the model's surface outside).
    min_wall : float
        Smooth surface: the thinnest wall in mm behind a cut.
    up : str
        The model axis that points up: ``+x -x +y -y +z -z`` (many scans and game models are ``+y``). The
        model is turned by a proper rotation so this axis becomes +z before scaling and voxelizing.
    repair : bool
        Rebuild a surface that is open or not manifold (a typical scan) with MeshFix: holes closed,
        non-manifold edges and self-intersections removed; what changed is in ``summary["input"]["repair"]``.
        A surface that cannot be made one closed solid is still refused.
    jobs : int or None
        Processes for the partition search; None: every core. The puzzle is the same for any value.
    progress : callable, optional
        Makes progress bars, e.g. ``tqdm.tqdm``.

    Returns
    -------
    Result
        ``summary["warnings"]`` lists printability warnings (cells too small to print well, a single-voxel
        piece, a piece holding most of the model, a model size that suggests wrong units), one line each.

    Raises
    ------
    BadInputError
        (a ``ValueError``) for a mesh or an option that cannot be used, naming it (``pieces=1``).
    UnreachableError
        When the requested puzzle cannot be made (with the reason, or the best reached).
    """
    from .pipeline import compute

    if voxels is None and pitch is None:
        raise BadInputError("give voxels or pitch (cells along the longest side, or the cell edge in mm)")
    options = MakeOptions(model=model, pieces=pieces, voxels=voxels if pitch is None else None, pitch=pitch,
                          clearance=clearance, size=size, seed=seed, beta=beta, key_direction=key_direction,
                          time_limit=time_limit, up=up, repair=repair, surface=surface,
                          min_wall=min_wall, jobs=jobs)
    computed = compute(options, bar_factory=progress)
    import warnings

    for warning in getattr(computed.loaded, "warnings", ()):  # a repair that lost part of the model
        warnings.warn(warning, UserWarning, stacklevel=2)
    return result_of(computed)


def result_of(computed: Any) -> Result:
    """Wrap a :class:`interlock.pipeline.Computed` as a :class:`Result`."""
    from .pipeline import Stopwatch, build_summary

    watch = Stopwatch()
    watch.seconds.update(computed.timings)
    return Result(puzzle=computed.puzzle, checks=list(computed.checks),
                  summary=build_summary(computed, watch, None), _computed=computed)


@dataclass
class Report:
    """The result of :func:`verify`.

    Attributes
    ----------
    folder : Path
        The folder checked.
    checks : list of Check
        Every check with its name, outcome and detail.
    """

    folder: Path
    checks: list

    @property
    def ok(self) -> bool:
        """True when there is at least one check and every check passed."""
        return bool(self.checks) and all(check.ok for check in self.checks)

    @property
    def failed(self) -> list:
        """The checks that failed."""
        return [check for check in self.checks if not check.ok]


def puzzle_file(folder: Path) -> Path:
    """``folder/puzzle.json`` (or ``folder`` itself when it is a file); a clear error when there is none.

    Raises
    ------
    BadInputError
        When there is no readable, non-empty puzzle.json.
    """
    folder = Path(folder)
    if not folder.exists():
        raise BadInputError(f"{folder}: no such folder (give a folder written by 'interlock make')")
    file = folder / "puzzle.json" if folder.is_dir() else folder
    if folder.is_dir():
        from .safe_paths import LeavesFolderError, inside

        try:
            inside(folder, "puzzle.json")
        except LeavesFolderError:
            raise BadInputError(f"{folder}: its puzzle.json is a link to a file outside the folder; give a folder "
                                f"written by 'interlock make'") from None
    if not file.is_file():
        raise BadInputError(f"{folder}: no puzzle.json here (give a folder written by 'interlock make')")
    if file.stat().st_size == 0:
        raise BadInputError(f"{file}: file is empty (0 bytes); make the puzzle again")
    return file


def verify(folder: str | Path) -> Report:
    """Re-check a folder written by :meth:`Result.write` or ``interlock make``, independently of how it
    was made: puzzle.json, the voxel partition, the disassembly, interlocking at every stage, the piece
    meshes and the recorded volumes.

    Parameters
    ----------
    folder : str or Path
        The output folder (or its puzzle.json).

    Returns
    -------
    Report
        ``.ok`` is True when every check passed.

    Raises
    ------
    BadInputError
        When there is no readable puzzle.json (a folder that is not a puzzle is bad input, not a failed check).
    """
    from .core.verify import verify_directory, volumes_check
    from .puzzle_file import read_puzzle_json

    folder = Path(folder)
    record = read_puzzle_json(puzzle_file(folder))
    checks = verify_directory(folder)
    if record.raw.get("surface") != "smooth":  # smooth pieces are cut by the model: verify_directory checks them
        checks.append(volumes_check(record))
    return Report(folder=folder, checks=checks)


def load(folder: str | Path) -> Puzzle:
    """Read the puzzle of a written folder (its puzzle.json) back as a :class:`Puzzle`.

    Raises
    ------
    BadInputError
        When puzzle.json is missing or not a valid puzzle file.
    """
    from .puzzle_file import read_puzzle_json

    return read_puzzle_json(puzzle_file(Path(folder))).puzzle
