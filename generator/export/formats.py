"""The registry of output formats: one entry per ``--formats`` name drives writing, preloading and help.

Each :class:`Format` names the modules it imports (the command line imports them before ``--max-memory``
caps the memory, so the cap budgets data, not code) and a writer that takes one :class:`ExportJob`. The job
holds what every writer shares and builds the costly shared inputs (B-rep solids, the plate layout) once,
on first use.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import BadInputError, param
from ..solids.bed import DEFAULT_MARGIN

if TYPE_CHECKING:
    from ..puzzle import Puzzle

__all__ = ["ALL_FORMATS", "DEFAULT_FORMATS", "ExportJob", "build_per_piece", "FORMATS", "Format", "formats_help", "map_pieces",
           "parse_formats", "piece_surfaces", "preload_modules", "write_formats"]


@dataclass
class ExportJob:
    """What the writers of one output folder share.

    Attributes
    ----------
    puzzle : Puzzle
        The verified puzzle.
    clearance : float
        Gap per face in mm.
    folder : Path
        The (temporary) output folder being written.
    meshes : dict
        Piece id -> eroded ``trimesh.Trimesh`` in assembled position.
    plate : (float, float)
        Print plate size in mm.
    plate_margin : float
        Free border (mm) kept on every side of the plate.
    plates : dict or None
        The plate layout digest (:func:`interlock.solids.plate.layout_summary`) once the 3MF files are written.
    piece_files : dict
        Piece id -> {format: path relative to ``folder``}; writers add the files they write per piece.
    stage : callable
        ``stage(name)`` returns a context manager that times a stage (for the summary).
    bar_factory : callable or None
        Makes progress bars (tqdm-like), or None.
    jobs : int or None
        Processes for per-piece work (None: every core; see :mod:`interlock.parallel`).
    smooth_source : str or None
        For a smooth puzzle, the model's file in ``folder`` (``"source.stl"``): ``puzzle.scad`` and the FreeCAD
        macro then cut each piece from it live (``meshes`` are the printed pieces). None for a voxel puzzle.
    colors : tuple of (r, g, b)
        ``colors[n - 1]`` is piece ``n``'s colour, the same in every format; computed once from the puzzle
        (:func:`interlock.show.palette.puzzle_colors`: face-neighbours far apart) when not given.
    polygons : dict or None
        Piece id -> ``(vertices, faces)`` of :func:`interlock.solids.erosion.piece_polygons`, the polygons
        ``meshes`` were made from (see :func:`piece_surfaces`); the B-rep solids are built from them instead
        of extracting them again. None: the solids extract their own.
    """

    puzzle: "Puzzle"
    clearance: float
    folder: Path
    meshes: dict[int, Any]
    plate: tuple[float, float] = (220.0, 220.0)
    plate_margin: float = DEFAULT_MARGIN
    plates: dict | None = None
    piece_files: dict[int, dict[str, str]] = field(default_factory=dict)
    stage: Callable[[str], AbstractContextManager] = lambda name: nullcontext()
    bar_factory: Callable[..., Any] | None = None
    jobs: int | None = None
    smooth_source: str | None = None
    smooth_obstacles: Any = None  # smooth runs: unowned cells the pieces are eroded against (bool mask)
    colors: tuple = ()
    engravings: dict[int, Any] | None = None  # issue 20, --labels
    polygons: dict[int, Any] | None = None  # issue 19: shared by the meshes and the B-rep solids

    def __post_init__(self) -> None:
        if not self.colors:
            from ..show.palette import puzzle_colors

            self.colors = puzzle_colors(self.puzzle.labels, self.puzzle.key)
        for piece in range(1, self.puzzle.piece_count + 1):
            self.piece_files.setdefault(piece, {})

    @property
    def color_map(self) -> dict[int, tuple[float, float, float]]:
        """Piece id -> RGB (``colors`` as a mapping)."""
        return {piece: rgb for piece, rgb in enumerate(self.colors, start=1)}

    def record(self, kind: str, paths: dict[int, Path]) -> None:
        """Note the per-piece files of one kind (``"stl"``, ``"step"``) for puzzle.json."""
        for piece, path in paths.items():
            self.piece_files[piece][kind] = Path(path).relative_to(self.folder).as_posix()

    @cached_property
    def solids(self) -> dict[int, Any]:
        """The B-rep solid of every piece (built once, on first use): OCP ``TopoDS_Solid`` shapes
        (:func:`interlock.solids.brep.shape_from_polygons`; build123d objects with ``--labels``)."""
        from ..solids.brep import piece_shape, shape_from_polygons

        with self.stage("solids"):
            puzzle, clearance, polygons = self.puzzle, self.clearance, self.polygons
            if polygons is None:  # extract them here (issue 19: the pipeline passes the meshes' polygons)
                solids = build_per_piece(piece_shape, puzzle, clearance, self.bar_factory, "solids", self.jobs)
            else:
                import numpy as np

                counts = np.bincount(np.asarray(puzzle.labels).ravel(), minlength=puzzle.piece_count + 1)
                solids = map_pieces(lambda piece: shape_from_polygons(*polygons[piece], int(counts[piece])),
                                    puzzle, self.bar_factory, "solids", self.jobs)
            if self.engravings:  # --labels (issue 20): the same boxes as the meshes, cut by OCP
                from ..solids.labels import engrave_all, engrave_solid

                solids = engrave_all(engrave_solid, solids, self.engravings, self.puzzle, self.clearance, self.jobs)
            return solids

    @cached_property
    def layout(self) -> Any:
        """The print-plate layout of the piece meshes (built once, on first use)."""
        from ..solids.plate import layout_plates

        with self.stage("export 3mf"):
            return layout_plates(self.meshes, plate=self.plate, margin=self.plate_margin, pitch=self.puzzle.pitch)


def build_per_piece(build: Callable, puzzle: "Puzzle", clearance: float, bar_factory, desc: str,
               jobs: int | None = None) -> dict:
    """``build(cells, pitch, clearance, origin, fills=...)`` for every piece (id -> result), on up to ``jobs``
    processes (:func:`interlock.parallel.map_ordered`: the same results as one process), with a
    progress bar that fills when the pieces are done."""
    from ..solids.erosion import contact_fills

    fills = contact_fills(puzzle.labels)  # issue 18: the sub-boxes that close self-contact slits
    return map_pieces(lambda piece: build(puzzle.piece_voxels(piece), puzzle.pitch, clearance, puzzle.origin,
                                          fills=fills.get(piece)),
                      puzzle, bar_factory, desc, jobs)


def map_pieces(build: Callable[[int], Any], puzzle: "Puzzle", bar_factory, desc: str, jobs: int | None = None) -> dict:
    """``build(piece)`` for every piece id 1..K (id -> result), as :func:`build_per_piece` (same processes,
    same results as one process, the same progress bar)."""
    from ..parallel import map_ordered

    bar = bar_factory(total=puzzle.piece_count, desc=desc, unit="piece") if bar_factory else None
    pieces = list(range(1, puzzle.piece_count + 1))
    results = map_ordered(build, pieces, jobs=jobs)
    if bar is not None:
        bar.update(len(pieces))
        bar.close()
    return dict(zip(pieces, results))


def piece_surfaces(puzzle: "Puzzle", clearance: float, bar_factory, jobs: int | None = None) -> tuple[dict, dict]:
    """(piece id -> eroded mesh, piece id -> its polygons): :func:`interlock.solids.erosion.piece_polygons`
    once per piece, the mesh made from them (:func:`interlock.solids.erosion.polygon_mesh`, the same mesh as
    ``piece_mesh``) and the polygons kept for the B-rep solids (:attr:`ExportJob.polygons`)."""
    from ..solids.erosion import piece_polygons, polygon_mesh

    def surface(cells, pitch, clearance, origin, fills=None):
        polygons = piece_polygons(cells, pitch, clearance, origin, fills)
        return polygon_mesh(*polygons), polygons

    built = build_per_piece(surface, puzzle, clearance, bar_factory, "meshes", jobs)
    return {p: mesh for p, (mesh, _) in built.items()}, {p: polygons for p, (_, polygons) in built.items()}


def _write_stl(job: ExportJob) -> None:
    from .stl import write_piece_stls

    job.record("stl", write_piece_stls(job.meshes, job.folder))


def _write_step(job: ExportJob) -> None:
    from .step import write_steps

    job.record("step", write_steps(job.solids, job.folder, job.puzzle.key, job.folder / "assembly.step",
                                   colors=job.color_map, jobs=job.jobs)[0])


def _write_3mf(job: ExportJob) -> None:
    from ..solids.plate import layout_summary
    from .threemf import write_plate_3mf

    paths = write_plate_3mf(job.meshes, job.layout, job.folder / "plate.3mf", colors=job.colors)
    job.plates = layout_summary(job.layout, [p.relative_to(job.folder).as_posix() for p in paths])


def _smooth(job: ExportJob) -> Any:
    """The CAD exporters' smooth record of a smooth job, None for a voxel one."""
    if job.smooth_source is None:
        return None
    from .scad import SmoothSurface

    return SmoothSurface(job.smooth_source, job.meshes, job.smooth_obstacles)


def _write_scad(job: ExportJob) -> None:
    from .scad import write_scad

    write_scad(job.puzzle, job.clearance, job.folder, layout=job.layout, smooth=_smooth(job), colors=job.colors,
               engravings=job.engravings)


def _write_freecad(job: ExportJob) -> None:
    from .freecad import write_freecad_macro

    write_freecad_macro(job.puzzle, job.clearance, job.folder, smooth=_smooth(job), colors=job.colors,
                        engravings=job.engravings)


def _write_fcstd(job: ExportJob) -> None:
    from .freecad import build_fcstd

    build_fcstd(job.folder / "puzzle_freecad.py")


def _write_xmpuzzle(job: ExportJob) -> None:
    from .burr import write_xmpuzzle

    write_xmpuzzle(job.puzzle, job.folder / "puzzle.xmpuzzle")


def _write_puzzlecad(job: ExportJob) -> None:
    from .burr import write_puzzlecad_scad

    write_puzzlecad_scad(job.puzzle, job.folder / "puzzlecad.scad", clearance=job.clearance, layout=job.layout)


@dataclass(frozen=True)
class Format:
    """One output format.

    Attributes
    ----------
    name : str
        The ``--formats`` name.
    description : str
        What it writes, for ``--help``.
    write : callable
        ``write(job)`` writes the format into ``job.folder``.
    stage : str
        The summary's timing stage.
    default : bool
        Written when ``--formats`` is not given.
    modules : tuple of str
        Modules it imports (preloaded before a memory cap).
    needs : tuple of str
        Formats it needs written first (``fcstd`` runs the ``freecad`` macro).
    uses : tuple of str
        Shared inputs of :class:`ExportJob` it reads (``"solids"``, ``"layout"``), built before its stage is
        timed so each stage's time is its own.
    suffix : str
        The extension of the files it writes (without the dot); an output folder that ``--force`` may
        replace holds only such files (:func:`interlock.pipeline.replaceable_output`).
    """

    name: str
    description: str
    write: Callable[[ExportJob], None]
    stage: str
    default: bool = False
    modules: tuple[str, ...] = ()
    needs: tuple[str, ...] = ()
    uses: tuple[str, ...] = ()
    suffix: str = ""   # [tidy] one definition of the written file names' extensions (pipeline._OUTPUT_NAME)


#: Every format, in the order they are written.
FORMATS: dict[str, Format] = {f.name: f for f in (
    Format("stl", "pieces/piece-NN.stl, one watertight mesh per piece", _write_stl, "export stl", True,
           ("interlock.export.stl",), suffix="stl"),
    Format("step", "pieces/piece-NN.step and assembly.step, B-rep solids", _write_step, "export step", True,
           ("interlock.export.step", "interlock.solids.brep"), uses=("solids",), suffix="step"),
    Format("scad", "puzzle.scad, parametric OpenSCAD", _write_scad, "export scad", True,
           ("interlock.solids.plate", "interlock.export.scad"), uses=("layout",), suffix="scad"),
    Format("3mf", "plate-1.3mf, plate-2.3mf, ..., the pieces laid out for the slicer", _write_3mf, "export 3mf", True,
           ("interlock.solids.plate", "interlock.export.threemf"), uses=("layout",), suffix="3mf"),
    Format("freecad", "puzzle_freecad.py, a FreeCAD macro", _write_freecad, "export freecad", True,
           ("interlock.export.freecad",), suffix="py"),
    Format("fcstd", "puzzle.FCStd, built by running the macro in FreeCAD", _write_fcstd, "export fcstd", False,
           ("interlock.export.freecad",), needs=("freecad",), suffix="FCStd"),
    Format("xmpuzzle", "puzzle.xmpuzzle for BurrTools", _write_xmpuzzle, "export burr", False,
           ("interlock.export.burr",), suffix="xmpuzzle"),
    Format("puzzlecad", "puzzlecad.scad for the puzzlecad library", _write_puzzlecad, "export burr", False,
           ("interlock.export.burr", "interlock.solids.plate"), uses=("layout",), suffix="scad"),
)}
ALL_FORMATS: tuple[str, ...] = tuple(FORMATS)
DEFAULT_FORMATS: tuple[str, ...] = tuple(name for name, f in FORMATS.items() if f.default)


def parse_formats(text: str) -> tuple[str, ...]:
    """``"stl,step"`` -> ("stl", "step"); ``"all"`` -> every format. Unknown names are a clear error.

    Raises
    ------
    BadInputError
        For an empty list or an unknown name.
    """
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    if not names:
        raise BadInputError(f"{param('formats')} is empty; give a comma list such as stl,step,scad,3mf or 'all'")
    if "all" in names:
        return ALL_FORMATS
    unknown = [n for n in names if n not in FORMATS]
    if unknown:
        raise BadInputError(f"{param('formats')}: unknown format {unknown[0]!r}; use a comma list of "
                            f"{', '.join(ALL_FORMATS)} or 'all'")
    return with_needed(names)


def with_needed(names) -> tuple[str, ...]:
    """The formats ``names`` and those they need, in writing order."""
    wanted = set(names)
    for name in list(wanted):
        wanted.update(FORMATS[name].needs)
    return tuple(n for n in ALL_FORMATS if n in wanted)


def formats_help() -> str:
    """One line per format for ``--help``."""
    return "; ".join(f"{f.name}: {f.description}{' (default)' if f.default else ''}" for f in FORMATS.values())


def preload_modules(formats) -> list[str]:
    """The modules that writing ``formats`` imports."""
    names: list[str] = []
    for name in with_needed(formats):
        names += [m for m in FORMATS[name].modules if m not in names]
    return names


def write_formats(job: ExportJob, formats) -> Iterator[str]:
    """Write every format of ``formats`` into ``job.folder``; yields each name once written."""
    for name in with_needed(formats):
        entry = FORMATS[name]
        for shared in entry.uses:
            getattr(job, shared)  # built (and timed) once, outside this format's stage
        with job.stage(entry.stage):
            entry.write(job)
        yield name

