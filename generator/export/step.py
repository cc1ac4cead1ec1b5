"""STEP files of the eroded piece solids: one file per piece and one coloured, named assembly.

Colours are the one palette of :mod:`interlock.show.palette` (the pictures, viewer, 3MF, SCAD and FreeCAD
use it too). The header's FILE_NAME names interlock and its version as author and originating system; its
time stamp is fixed (or ``SOURCE_DATE_EPOCH`` when set), so the same solids give the same bytes.
"""

from __future__ import annotations

import io
import os
import re
from collections.abc import Mapping
from datetime import datetime, timezone
from pathlib import Path

from build123d import Color, Compound, Solid, export_step

from .. import __version__
from ..errors import OutputError
from ..puzzle import piece_filename, piece_label
from ..show.palette import piece_colors
from .stl import PIECES_DIR

__all__ = ["default_piece_colors", "piece_label", "write_piece_steps", "write_assembly_step"]

#: Fixed header time stamp, so the same solids always give the same bytes.
_TIMESTAMP = "2000-01-01T00:00:00"


def default_piece_colors(piece_count: int) -> dict[int, tuple[float, float, float]]:
    """Piece id -> RGB (0..1) for pieces 1..K: :func:`interlock.show.palette.piece_colors` as a mapping."""
    return {piece: rgb for piece, rgb in enumerate(piece_colors(piece_count), start=1)}


def _timestamp() -> str:
    """The header time stamp: ``SOURCE_DATE_EPOCH`` (reproducible-build convention) when set, else fixed."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if epoch.isdigit():
        return datetime.fromtimestamp(int(epoch), tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%S")
    return _TIMESTAMP


#: OCCT's FILE_NAME header entity (name, time stamp, author, organization, preprocessor, system, authorization).
_FILE_NAME = re.compile(rb"FILE_NAME\('((?:[^']|'')*)',.*?\);", re.DOTALL)


def _file_name(name: bytes) -> bytes:
    tool = f"interlock {__version__}".encode()
    return (b"FILE_NAME('%s','%s',('%s'),('interlock'),\n  'Open CASCADE STEP processor','%s','');"
            % (name, _timestamp().encode(), tool, tool))


def _labelled(solid: Solid, label: str, rgb: tuple[float, float, float] | None) -> Solid:
    """A new Solid on the same shape, carrying a label and an optional colour (the input is left alone)."""
    out = Solid(solid.wrapped)
    out.label = label
    if rgb is not None:
        out.color = Color(*(float(c) for c in rgb))
    return out


#: OCCT numbers assembly occurrences with a counter that lives as long as the process (and wraps the
#: line by its length), so each occurrence entity is rewritten with its rank in the file, on one line.
_NAUO = re.compile(rb"NEXT_ASSEMBLY_USAGE_OCCURRENCE\('\d+'(.*?)\);", re.DOTALL)


def _step_bytes(shape) -> bytes:
    """The STEP text of a shape or assembly, the same bytes for the same input in any process."""
    buf = io.BytesIO()
    export_step(shape, buf, timestamp=_TIMESTAMP)
    data = _FILE_NAME.sub(lambda m: _file_name(m.group(1)), buf.getvalue(), count=1)
    counter = iter(range(1, 1 << 31))

    def renumber(m: re.Match) -> bytes:
        tail = re.sub(rb"\r?\n *", b"", m.group(1))
        return b"NEXT_ASSEMBLY_USAGE_OCCURRENCE('%d'%s);" % (next(counter), tail)

    return _NAUO.sub(renumber, data)


def _write(shape, path: Path) -> None:
    data = _step_bytes(shape)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    except OSError as err:
        raise OutputError(f"cannot write {path}: {err.strerror or err}") from err


def write_piece_steps(solids: Mapping[int, Solid], out_dir: Path, key: int) -> dict[int, Path]:
    """Write ``out_dir/pieces/piece-NN.step``, one named solid per file, in model coordinates. Returns id -> path."""
    count = max(solids) if solids else 0
    colors = default_piece_colors(count)
    paths: dict[int, Path] = {}
    for piece in sorted(solids):
        path = Path(out_dir) / PIECES_DIR / piece_filename(piece, count, "step")
        _write(_labelled(solids[piece], piece_label(piece, count, key), colors[piece]), path)
        paths[piece] = path
    return paths


def write_assembly_step(
    solids: Mapping[int, Solid],
    path: Path,
    key: int,
    colors: Mapping[int, tuple[float, float, float]] | None = None,
) -> Path:
    """Write every piece in place as one STEP assembly: a part per piece, named and coloured.

    ``colors`` maps piece id -> RGB in 0..1 (default: :func:`default_piece_colors`).
    """
    count = max(solids) if solids else 0
    palette = dict(default_piece_colors(count))
    if colors:
        palette.update(colors)
    children = [_labelled(solids[p], piece_label(p, count, key), palette.get(p)) for p in sorted(solids)]
    assembly = Compound(children=children)
    assembly.label = "interlock puzzle"
    path = Path(path)
    _write(assembly, path)
    return path
