"""The puzzle for the puzzle-design tools: BurrTools (``.xmpuzzle``) and puzzlecad (OpenSCAD library).

BurrTools stores a gzip-compressed XML document: the grid type (0 = cubes), the shapes as voxel strings
(one character per cell at index ``x + X * (y + Y * z)``: ``_`` empty, ``#`` filled) and a problem that uses
every piece once to build the result shape (the assembled puzzle). Loading it in BurrTools lets anyone
re-solve the assembly and search its disassemblies independently.

puzzlecad describes a piece as a list of strings, one per z layer (bottom first); each string holds the rows
along y joined by ``|`` and each row one character per cell along x (``x`` filled, ``.`` empty). The file
needs the puzzlecad OpenSCAD library (MIT, https://github.com/aaron-siegel/puzzlecad: put ``puzzlecad.scad``
and its ``puzzlecad/`` folder in an OpenSCAD library folder). Given the print-plate layout, the file holds one
``burr_plate`` per plate of that layout (``plate = 1;`` picks which is shown), each piece turned into the
layout's print orientation (an exact rotation of its cells) and ``$plate_width`` set to the plate width less
the margin; puzzlecad arranges the pieces of each plate in rows itself.
"""

from __future__ import annotations

import gzip
import io
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .. import __version__
from ..errors import OutputError
from ..puzzle import Puzzle, piece_label, piece_stem

__all__ = [
    "voxel_string",
    "xmpuzzle_xml",
    "write_xmpuzzle",
    "puzzlecad_layers",
    "puzzlecad_source",
    "rotated_mask",
    "write_puzzlecad_scad",
]


def _cropped(mask: np.ndarray) -> np.ndarray:
    """The mask cut down to the bounding box of its filled cells."""
    idx = np.argwhere(mask)
    lo, hi = idx.min(axis=0), idx.max(axis=0) + 1
    return mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]


def voxel_string(mask: np.ndarray) -> str:
    """BurrTools voxel content of a boolean (X, Y, Z) array: char ``x + X * (y + Y * z)`` is ``#`` or ``_``."""
    flat = np.asarray(mask, dtype=bool).transpose(2, 1, 0).reshape(-1)  # x fastest, then y, then z
    return "".join(np.where(flat, "#", "_"))


def _write(path: Path, data: bytes) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    except OSError as err:
        raise OutputError(f"cannot write {path}: {err.strerror or err}") from err


def xmpuzzle_xml(puzzle: Puzzle) -> str:
    """The uncompressed BurrTools document: shapes 0..K-1 are the pieces, shape K the assembled result."""
    count = puzzle.piece_count
    shapes = []
    for piece in range(1, count + 1):
        shapes.append((piece_stem(piece, count), _cropped(puzzle.labels == piece)))
    shapes.append(("assembled", _cropped(puzzle.labels > 0)))
    lines = ['<?xml version="1.0"?>', '<puzzle version="2">', ' <gridType type="0"/>', " <colors/>", " <shapes>"]
    for name, mask in shapes:
        x, y, z = mask.shape
        lines.append(f'  <voxel x="{x}" y="{y}" z="{z}" name={quoteattr(name)} type="0">{voxel_string(mask)}</voxel>')
    lines.append(" </shapes>")
    lines.append(" <problems>")
    lines.append('  <problem name="interlock" state="0">')
    lines.append("   <shapes>")
    lines.extend(f'    <shape id="{i}" count="1"/>' for i in range(count))
    lines.append("   </shapes>")
    lines.append(f'   <result id="{count}"/>')
    lines.append("   <bitmap/>")
    lines.append("  </problem>")
    lines.append(" </problems>")
    order = ", ".join(f"{piece_label(s.piece, count)} {s.direction}" for s in puzzle.disassembly)
    comment = (f"Interlock {__version__}: {count} pieces, pitch {puzzle.pitch:g} mm. Pieces are numbered in "
               f"removal order; disassembly: {order or 'none'}.")
    lines.append(f" <comment>{_escape(comment)}</comment>")
    lines.append("</puzzle>")
    return "\n".join(lines) + "\n"


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def write_xmpuzzle(puzzle: Puzzle, path: Path | str) -> Path:
    """Write the BurrTools file (gzip with mtime 0 and no stored name, so the bytes are reproducible)."""
    path = Path(path)
    buffer = io.BytesIO()
    with gzip.GzipFile(filename="", mode="wb", fileobj=buffer, mtime=0) as gz:
        gz.write(xmpuzzle_xml(puzzle).encode("utf-8"))
    _write(path, buffer.getvalue())
    return path


def puzzlecad_layers(mask: np.ndarray) -> list[str]:
    """puzzlecad strings of a boolean (X, Y, Z) array: per z layer (bottom first), rows along y joined by ``|``."""
    mask = np.asarray(mask, dtype=bool)
    return [
        "|".join("".join("x" if mask[x, y, z] else "." for x in range(mask.shape[0])) for y in range(mask.shape[1]))
        for z in range(mask.shape[2])
    ]


def rotated_mask(cells: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """The boolean mask of ``cells`` (n, 3) turned by an integer ``rotation``, cropped to its bounding box."""
    turned = np.asarray(cells, dtype=np.int64) @ np.asarray(rotation, dtype=np.int64).T
    turned -= turned.min(axis=0)
    mask = np.zeros(tuple(turned.max(axis=0) + 1), dtype=bool)
    mask[tuple(turned.T)] = True
    return mask


def _spec_lines(entries: list[tuple[list[str], str]], indent: str) -> list[str]:
    """``[ "layer", ... ],  // label`` lines, commas before the comments."""
    out = []
    for i, (layers, label) in enumerate(entries):
        comma = "," if i < len(entries) - 1 else ""
        out.append(f"{indent}[" + ", ".join(f'"{s}"' for s in layers) + f"]{comma}  // {label}")
    return out


def puzzlecad_source(puzzle: Puzzle, clearance: float | None = None, layout=None) -> str:
    """The puzzlecad file: every piece cropped to its own bounding box.

    Without ``layout`` one ``burr_plate`` holds every piece as it lies in the model. With a
    :class:`interlock.solids.plate.PlateLayout` there is one ``burr_plate`` per plate, pieces in their print
    orientation, ``$plate_width`` = plate width - 2 margin (module notes).
    """
    if layout is not None and layout.placements:
        return _puzzlecad_plates(puzzle, clearance, layout)
    count = puzzle.piece_count
    lines = [
        "// Interlock puzzle for puzzlecad: needs puzzlecad.scad (the puzzlecad library) on the OpenSCAD path.",
        f"// Written by interlock {__version__}: {count} pieces in removal order (piece 1 is the key).",
        "// One cell is $burr_scale mm; puzzlecad insets every face by $burr_inset mm (our clearance).",
        "include <puzzlecad.scad>",
        "",
        f"$burr_scale = {puzzle.pitch:g};",
        f"$burr_inset = {clearance:g};" if clearance is not None else "// $burr_inset = <clearance>;",
        "",
        "burr_plate([",
    ]
    specs = []
    for piece in range(1, count + 1):
        layers = puzzlecad_layers(_cropped(puzzle.labels == piece))
        specs.append("    [" + ", ".join(f'"{s}"' for s in layers) + f"]  // {piece_label(piece, count)}")
    # commas go before the trailing comment of each entry
    for i, spec in enumerate(specs):
        body, comment = spec.split("  // ", 1)
        lines.append(body + ("," if i < len(specs) - 1 else "") + "  // " + comment)
    lines.append("]);")
    return "\n".join(lines) + "\n"


def _puzzlecad_plates(puzzle: Puzzle, clearance: float | None, layout) -> str:
    count = puzzle.piece_count
    width = layout.plate_size[0] - 2 * layout.margin
    lines = [
        "// Interlock puzzle for puzzlecad: needs the puzzlecad OpenSCAD library (MIT,",
        "// https://github.com/aaron-siegel/puzzlecad): put puzzlecad.scad and its puzzlecad/ folder in an",
        "// OpenSCAD library folder (Help > Show Library Folder in OpenSCAD).",
        f"// Written by interlock {__version__}: {count} pieces in removal order (piece 1 is the key), on "
        f"{layout.plate_count} plate(s) of {layout.plate_size[0]:g} x {layout.plate_size[1]:g} mm, each piece turned "
        "to its print orientation.",
        "// One cell is $burr_scale mm; puzzlecad insets every face by $burr_inset mm (our clearance).",
        "include <puzzlecad.scad>",
        "",
        f"$burr_scale = {puzzle.pitch:g};",
        f"$burr_inset = {clearance:g};" if clearance is not None else "// $burr_inset = <clearance>;",
        f"$plate_width = {width:g};  // the plate width less the {layout.margin:g} mm margin on both sides",
        "",
        f"plate = 1;  // which plate to render, 1 to {layout.plate_count}",
        "",
    ]
    for plate in range(layout.plate_count):
        entries = [(puzzlecad_layers(rotated_mask(puzzle.piece_voxels(p.piece), p.rotation)),
                    piece_label(p.piece, count)) for p in layout.on_plate(plate)]
        lines.append(f"module plate_{plate + 1}() burr_plate([")
        lines += _spec_lines(entries, "    ")
        lines += ["]);", ""]
    lines += [f"if (plate == {i + 1}) plate_{i + 1}();" for i in range(layout.plate_count)]
    return "\n".join(lines) + "\n"


def write_puzzlecad_scad(puzzle: Puzzle, path: Path | str, clearance: float | None = None, layout=None) -> Path:
    """Write the puzzlecad ``.scad`` file (see :func:`puzzlecad_source`) and return its path."""
    path = Path(path)
    _write(path, puzzlecad_source(puzzle, clearance, layout).encode("utf-8"))
    return path
