"""What a user may ask for, with the one definition of every default and limit.

:class:`MakeOptions` says what puzzle to compute, :class:`WriteOptions` what to write. The Python API's
keyword defaults and the command line's defaults are both read from these dataclasses, and
:func:`check_make_options` / :func:`check_write_options` refuse absurd values before any heavy work, naming
the parameter (see :func:`interlock.errors.param`).
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import BadInputError, param
from .export.formats import DEFAULT_FORMATS, FORMATS
from .solids.bed import DEFAULT_MARGIN

if TYPE_CHECKING:
    import trimesh

#: Limits refused before any heavy work.
MIN_PIECES = 3
MAX_PIECES = 2000
MAX_VOXELS_ALONG_SIDE = 400
#: Piece surfaces: cubes only, or the model's own surface outside (issue 15).
SURFACES = ("voxel", "smooth")
#: Lengths (``size``, ``pitch``) outside this range in mm are refused: beyond it float64 geometry loses the
#: precision the clearance needs, or overflows (volumes of 1e300 mm models are infinite).
MIN_LENGTH_MM = 1e-6
MAX_LENGTH_MM = 1e7


@dataclass
class MakeOptions:
    """What puzzle to compute; validated by :func:`check_make_options`.

    Attributes
    ----------
    model : path, trimesh.Trimesh or None
        The input mesh file, an in-memory mesh, or None for the built-in demo model.
    pieces : int
        Number of pieces K (the key is piece 1, the last piece stays).
    voxels : int or None
        Cells along the model's longest side; ignored when ``pitch`` is given.
    pitch : float or None
        Cell edge in mm, instead of ``voxels``.
    clearance : float
        Gap per face in mm; mating faces end up ``2 * clearance`` apart.
    size : float or None
        Scale the model so its longest side is ``size`` mm (many files carry no units).
    seed : int
        Random seed: the same input and seed give the same puzzle.
    beta : float
        Growth sharpness: higher takes thin, hard-to-reach voxels first.
    key_direction : str
        Direction the key slides out: one of ``+x -x +y -y +z -z``.
    time_limit : float
        Seconds the partition search may take before giving up.
    surface : str
        ``"voxel"``: pieces are unions of cubes; ``"smooth"``: pieces keep the model's own surface outside and
        are cut along the grid inside (:mod:`interlock.pipeline_smooth`).
    min_wall : float
        Smooth surface only: the thinnest wall in mm a piece may have behind a cut.
    up : str
        The model axis that points up (``+x -x +y -y +z -z``); the model is turned so it becomes +z before
        scaling and voxelizing (many scans and game models are y-up).
    repair : bool
        Rebuild a surface that is open or not manifold (a scan) with MeshFix before the checks.
    jobs : int or None
        Processes for the partition search (its restarts and exact tries); None: every core. The puzzle is
        the same for any value, only the time to find it changes.
    """

    model: str | Path | "trimesh.Trimesh" | None = None
    pieces: int = 6
    voxels: int | None = 10
    pitch: float | None = None
    clearance: float = 0.1
    size: float | None = None
    seed: int = 0
    beta: float = 3.0
    key_direction: str = "+z"
    time_limit: float = 120.0
    surface: str = "voxel"
    min_wall: float = 0.8
    up: str = "+z"
    repair: bool = False
    jobs: int | None = None


@dataclass
class WriteOptions:
    """What to write into an output folder; validated by :func:`check_write_options`.

    Attributes
    ----------
    formats : tuple of str
        Output formats (see :data:`interlock.export.formats.FORMATS`).
    plate : (float, float)
        Print plate width and depth in mm.
    plate_margin : float
        Free border in mm kept on every side of the plate, so a slicer's skirt stays on the bed
        (:data:`interlock.solids.plate.DEFAULT_MARGIN`).
    render : bool
        Draw the pictures and the 3D viewer.
    force : bool
        Replace an existing earlier output folder (never another folder).
    jobs : int or None
        Processes for the per-piece work (meshes, solids, STEP files, pictures); None: every core.
        The files are the same bytes for any value.
    labels : bool
        Engrave each piece's number on a face hidden when assembled, in every format
        (:mod:`interlock.solids.labels`); voxel surface only.
    """

    formats: tuple[str, ...] = DEFAULT_FORMATS
    plate: tuple[float, float] = (220.0, 220.0)
    plate_margin: float = DEFAULT_MARGIN
    render: bool = True
    force: bool = False
    jobs: int | None = None
    labels: bool = False  # issue 20: engraved piece numbers (interlock.solids.labels)


def default_of(options_class: type, name: str) -> Any:
    """The default value of field ``name`` of an options dataclass (for argparse and the API)."""
    for item in fields(options_class):
        if item.name == name:
            return item.default if item.default is not MISSING else item.default_factory()  # type: ignore[misc]
    raise KeyError(name)


def _finite(value: float | None) -> bool:
    return value is not None and math.isfinite(value)


def _check_jobs(jobs: int | None) -> None:
    """Refuse a process count that is not a whole number of at least 1 (None: every core)."""
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
        raise BadInputError(f"{param('jobs', jobs)} must be a whole number of processes, 1 or more")


def check_make_options(options: MakeOptions) -> None:
    """Refuse absurd computation options before loading anything, naming the limit.

    Raises
    ------
    BadInputError
        Naming the parameter and the accepted range.
    """
    if options.pieces < MIN_PIECES:
        raise BadInputError(f"{param('pieces', options.pieces)}: an interlocking puzzle needs at least "
                            f"{MIN_PIECES} pieces")
    if options.pieces > MAX_PIECES:
        raise BadInputError(f"{param('pieces', options.pieces)} is above the limit of {MAX_PIECES}")
    if options.pitch is not None:
        if not _finite(options.pitch) or options.pitch <= 0:
            raise BadInputError(f"{param('pitch', format(options.pitch, 'g'))} must be a positive number of "
                                f"millimetres")
        if not MIN_LENGTH_MM <= options.pitch <= MAX_LENGTH_MM:
            raise BadInputError(f"{param('pitch', format(options.pitch, 'g'))} mm is outside {MIN_LENGTH_MM:g} to "
                                f"{MAX_LENGTH_MM:g} mm; give a cell edge in that range")
    elif options.voxels is None or options.voxels < 1:
        raise BadInputError(f"{param('voxels', options.voxels)} must be at least 1 (cells along the longest side)")
    elif options.voxels > MAX_VOXELS_ALONG_SIDE:
        raise BadInputError(f"{param('voxels', options.voxels)} is above the limit of {MAX_VOXELS_ALONG_SIDE} "
                            f"cells along the longest side")
    if not _finite(options.clearance) or options.clearance <= 0:
        raise BadInputError(f"{param('clearance', format(options.clearance, 'g'))} must be a positive number of "
                            f"millimetres (0.05 to 0.15 is usual for FDM)")
    if options.size is not None and (not _finite(options.size) or options.size <= 0):
        raise BadInputError(f"{param('size', format(options.size, 'g'))} must be a positive number of millimetres")
    if options.size is not None and not MIN_LENGTH_MM <= options.size <= MAX_LENGTH_MM:
        raise BadInputError(f"{param('size', format(options.size, 'g'))} mm is outside {MIN_LENGTH_MM:g} to "
                            f"{MAX_LENGTH_MM:g} mm; give a size in that range")
    if not _finite(options.beta) or options.beta <= 0:
        raise BadInputError(f"{param('beta', format(options.beta, 'g'))} must be positive (1 to 6 is sensible)")
    from .directions import DIRECTION_NAMES

    if options.key_direction not in DIRECTION_NAMES:
        raise BadInputError(f"{param('key_direction', repr(options.key_direction))}: use one of "
                            f"{' '.join(DIRECTION_NAMES)}")
    if options.up not in DIRECTION_NAMES:
        raise BadInputError(f"{param('up', repr(options.up))}: use one of {' '.join(DIRECTION_NAMES)} (the model "
                            f"axis that points up)")
    if not _finite(options.time_limit) or options.time_limit <= 0:
        raise BadInputError(f"{param('time_limit', format(options.time_limit, 'g'))} must be a positive number "
                            f"of seconds")
    if options.seed < 0:
        raise BadInputError(f"{param('seed', options.seed)} must be 0 or more")
    _check_jobs(options.jobs)
    if options.surface not in SURFACES:
        raise BadInputError(f"{param('surface', repr(options.surface))}: use one of {', '.join(SURFACES)}")
    if not _finite(options.min_wall) or options.min_wall <= 0:
        raise BadInputError(f"{param('min_wall', format(options.min_wall, 'g'))} must be a positive number of "
                            f"millimetres (0.8 is usual)")
    if options.pitch is not None and options.clearance >= options.pitch / 4:
        from .advice import MIN_CELL_MM

        better = max(MIN_CELL_MM, 8 * options.clearance)
        raise BadInputError(f"{param('clearance', format(options.clearance, 'g'))} mm is not below a quarter of "
                            f"{param('pitch')} {options.pitch:g} mm; use e.g. {param('pitch', format(better, 'g'))} "
                            f"(cells of {MIN_CELL_MM:g} mm or more print well) or a {param('clearance')} below "
                            f"{options.pitch / 4:g}")


def check_write_options(options: WriteOptions) -> None:
    """Refuse unknown formats and an impossible plate before any heavy work.

    Raises
    ------
    BadInputError
        Naming the parameter.
    """
    unknown = [name for name in options.formats if name not in FORMATS]
    if unknown:
        raise BadInputError(f"{param('formats')}: unknown format {unknown[0]!r}; use a comma list of "
                            f"{', '.join(FORMATS)} or 'all'")
    _check_jobs(options.jobs)
    width, depth = options.plate
    if not (_finite(width) and _finite(depth) and min(width, depth) > 0):
        raise BadInputError(f"{param('plate', format(width, 'g'))}x{depth:g} must be positive millimetres, "
                            f"e.g. 220x220")
    margin = options.plate_margin
    if not (_finite(margin) and 0 <= margin < min(width, depth) / 2):
        raise BadInputError(f"{param('plate_margin', format(margin, 'g'))} must be 0 or more and less than half "
                            f"the plate (default {DEFAULT_MARGIN:g} mm)")


def check_labels(surface: str, labels: bool) -> None:
    """Engraved numbers (``labels``) are cut on the voxel surface only (issue 20).

    Raises
    ------
    BadInputError
        For ``labels`` with ``surface="smooth"``.
    """
    if labels and surface == "smooth":
        raise BadInputError(f"{param('labels')} is not supported with {param('surface', repr('smooth'))} yet; "
                            f"drop {param('labels')} or use {param('surface', repr('voxel'))}")


def check_clearance(clearance: float, pitch: float, extents, label: str | None = None) -> None:
    """The clearance must stay below a quarter of the voxel pitch, or the pieces lose their shape.

    ``label`` (the model's file name) starts the message when given.

    Raises
    ------
    BadInputError
        With a ``size`` that would make the clearance fit.
    """
    if clearance >= pitch / 4:
        from .advice import cells_along, printable_size

        longest = float(max(extents))
        cells = cells_along(longest, pitch)
        # a size whose cells print well (interlock.advice), and at least one where the clearance fits
        suggestion = max(printable_size(cells), int(math.ceil(cells * 8 * clearance / 10.0)) * 10)
        raise BadInputError(
            f"{label + ': ' if label else ''}{param('clearance', format(clearance, 'g'))} mm is not below a "
            f"quarter of the voxel pitch {pitch:.4g} mm: the model is only {longest:.4g} mm long (units may not "
            f"be mm); scale it with e.g. {param('size', suggestion)} (cells of {suggestion / cells:.3g} mm) or "
            f"use a smaller {param('clearance')}")

