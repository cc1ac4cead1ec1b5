"""The puzzle as an editable, standalone OpenSCAD file whose clearance can be changed after the fact.

Each piece is written as the union of its eroded boxes (:func:`interlock.solids.erosion.eroded_boxes`) with every
coordinate spelled ``pitch*N + clearance*S``; OpenSCAD evaluates them, so editing ``clearance`` (or
``pitch``) at the top of the file, or passing ``-D clearance=0.2``, re-makes the exact erosion. The file also
holds the colours, the slide directions (exploded view) and the print-plate layout of :mod:`interlock.solids.plate`
(rotations are exact; the plate positions are those computed at the export clearance, and the pieces are
re-seated on z = 0 for any clearance).

Smooth puzzles (``smooth=SmoothSurface(...)``): each piece module is ``intersection() { _model(); union() {
boxes } }`` where ``_model()`` imports the model (``source.stl`` beside the file) and the boxes are the piece's
cells eroded by ``clearance`` against the other pieces only (:func:`interlock.solids.erosion.region_boxes`), so
``clearance`` and ``bevel`` stay live; the bounding boxes and plate layout come from the printed meshes. Without
``smooth`` the file is byte-for-byte the voxel file.

The template lives in ``cad_templates/``; :func:`template_path` finds it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import BadInputError, OutputError
from ..puzzle import DIRECTION_VECTORS, Puzzle, piece_label, piece_stem
from ..show.palette import PieceColors, puzzle_colors
from ..solids.erosion import (
    ParametricBoxes,
    contact_fills,
    eroded_boxes,
    piece_mesh,
    refined_occupancy,
    region_boxes,
    region_occupancy,
)
from ..solids.plate import PlateLayout, layout_plates

__all__ = [
    "template_path",
    "render_template",
    "coordinate_expr",
    "ConvexEdges",
    "convex_edges",
    "piece_meshes",
    "scad_source",
    "write_scad",
    "SmoothSurface",
]


@dataclass(frozen=True)
class SmoothSurface:
    """What the CAD exporters need to write a smooth puzzle (``"surface": "smooth"``) live.

    ``source`` is the model's file name as the CAD file should open it, relative to the CAD file's folder
    (``"source.stl"``: S in puzzle coordinates); ``meshes`` are the printed pieces by id (model coordinates),
    used only for the numbers a CAD file cannot cheaply re-derive (bounding boxes and the plate layout).
    Each piece is then written as ``intersection() { import(source); <its cells eroded by `clearance`
    against the other pieces> }`` (the FreeCAD macro: the same boxes, fused, ``Part::Common`` with the
    model), so ``clearance`` and ``bevel`` stay live. ``obstacles`` (bool mask, or None for none) are the cells
    owned by no piece that the pieces are eroded against as well (:class:`interlock.solids.smooth.SmoothPieces`).
    """

    source: str
    meshes: Mapping[int, object]
    obstacles: object = None


def template_path(name: str) -> Path:
    """The path of a CAD template such as ``"puzzle.scad.in"``, from the package's ``cad_templates``.

    Raises :class:`OutputError` when the installed package lacks it.
    """
    candidate = Path(str(resources.files("interlock.cad_templates").joinpath(name)))
    if not candidate.is_file():
        raise OutputError(f"CAD template {name!r} is missing (looked in {candidate.parent}); reinstall interlock")
    return candidate


def render_template(name: str, values: Mapping[str, str]) -> str:
    """The template text with every ``@@KEY@@`` replaced; every key must be used and every marker filled."""
    text = template_path(name).read_text(encoding="utf-8")
    for key, value in values.items():
        marker = f"@@{key}@@"
        if marker not in text:
            raise KeyError(f"template {name} has no {marker}")
        text = text.replace(marker, value)
    if "@@" in text:
        start = text.index("@@")
        raise KeyError(f"template {name} still has the marker {text[start:text.index('@@', start + 2) + 2]}")
    return text


@lru_cache(maxsize=4096)
def coordinate_expr(cell: int, sign: int, pitch: str = "pitch", clearance: str = "clearance") -> str:
    """``pitch*N + clearance*S`` spelled out, e.g. ``pitch*3 - clearance*1`` (cached: a big puzzle spells the
    same few planes hundreds of thousands of times)."""
    op = "-" if sign < 0 else "+"
    return f"{pitch}*{int(cell)} {op} {clearance}*{abs(int(sign))}"


def _refined_corners(boxes: ParametricBoxes) -> tuple[np.ndarray, np.ndarray]:
    """Box corners as refined boundary indices (3 * cell + sign), which order exactly like the planes."""
    lo = 3 * boxes.lo_cell.astype(np.int64) + boxes.lo_sign.astype(np.int64)
    hi = 3 * boxes.hi_cell.astype(np.int64) + boxes.hi_sign.astype(np.int64)
    return lo, hi


@dataclass(frozen=True)
class ConvexEdges:
    """The convex edges of one eroded piece as maximal straight runs, in refined boundary indices.

    Run ``n`` lies along axis ``axis[n]`` from plane ``start[n]`` to ``stop[n]`` on the line where axes
    ``b = (a+1) % 3`` and ``c = (a+2) % 3`` are at ``line[n] = (rb, rc)``; the piece is on the ``inward[n]``
    = (db, dc) side (+1 / -1 per axis). A refined index ``r = 3 * cell + sign`` is the plane
    ``pitch * cell + clearance * sign``.
    """

    axis: np.ndarray  # (e,) int
    start: np.ndarray  # (e,) int
    stop: np.ndarray  # (e,) int
    line: np.ndarray  # (e, 2) int
    inward: np.ndarray  # (e, 2) int

    def __len__(self) -> int:
        return int(self.axis.shape[0])


def convex_edges(cells: np.ndarray, fills: np.ndarray | None = None) -> ConvexEdges:
    """Every convex edge of the eroded piece, exactly and independent of the clearance.

    On the refined grid (:func:`interlock.solids.erosion.refined_occupancy`) a grid line is on a convex edge where
    exactly one of the four sub-boxes around it is kept; consecutive sub-boxes with the same kept quadrant
    form one run.
    """
    return _convex_runs(*refined_occupancy(cells, fills))


def _convex_runs(kept: np.ndarray, offset: np.ndarray) -> ConvexEdges:
    """The convex edges of a refined occupancy grid ``kept`` whose index 0 is refined index ``offset``.

    Per axis ``a``, one pass finds the grid lines where exactly one of the four sub-boxes around is kept
    (the only full-grid scan: the lines themselves are few), the kept quadrant is read at those lines, and
    the runs are the maximal stretches of consecutive indices along ``a`` with the same line and quadrant.
    """
    blocks: list[np.ndarray] = []  # (n, 7) rows (axis, start, stop, line b, line c, inward b, inward c)
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        k = np.moveaxis(kept, (a, b, c), (0, 1, 2))
        quads = [k[:, qb:k.shape[1] - 1 + qb, qc:k.shape[2] - 1 + qc] for qb in (0, 1) for qc in (0, 1)]
        count = quads[0].astype(np.int8) + quads[1] + quads[2] + quads[3]
        ia, ib, ic = np.nonzero(count == 1)  # (na, nb-1, nc-1): the line between sub-boxes i, i+1 and j, j+1
        quadrant = np.zeros(len(ia), dtype=np.int64)
        for n in (1, 2, 3):
            quadrant[quads[n][ia, ib, ic]] = n
        order = np.lexsort((ia, ic, ib, quadrant))
        ia, ib, ic, quadrant = ia[order], ib[order], ic[order], quadrant[order]
        # a run breaks where the line or the quadrant changes, or the index along a skips
        breaks = np.ones(len(ia) + 1, dtype=bool)
        if len(ia) > 1:
            breaks[1:-1] = (np.diff(ia) != 1) | (np.diff(ib) != 0) | (np.diff(ic) != 0) | (np.diff(quadrant) != 0)
        first = np.flatnonzero(breaks[:-1])
        last = np.flatnonzero(breaks[1:])
        qb, qc = quadrant[first] // 2, quadrant[first] % 2
        blocks.append(np.column_stack([
            np.full(len(first), a), ia[first] + offset[a], ia[last] + 1 + offset[a],
            ib[first] + 1 + offset[b], ic[first] + 1 + offset[c], 2 * qb - 1, 2 * qc - 1,
        ]).astype(np.int64))
    arr = np.concatenate(blocks).reshape(-1, 7)
    arr = arr[np.lexsort(arr.T[::-1])]  # rows in lexicographic order (as sorting the tuples)
    return ConvexEdges(axis=arr[:, 0], start=arr[:, 1], stop=arr[:, 2], line=arr[:, 3:5], inward=arr[:, 5:7])


def piece_meshes(puzzle: Puzzle, clearance: float) -> dict[int, object]:
    """Eroded piece meshes in model coordinates, keyed by piece id."""
    fills = contact_fills(puzzle.labels)
    return {
        piece: piece_mesh(puzzle.piece_voxels(piece), puzzle.pitch, clearance, puzzle.origin, fills.get(piece))
        for piece in range(1, puzzle.piece_count + 1)
    }


#: The smooth file's model, inserted before the piece modules (``@SOURCE@`` is the quoted file name).
_SMOOTH_SCAD = """// ---------------------------------------------------------------------------------------------------------
// SMOOTH PUZZLE: each piece below is the model (source_file, in model coordinates) cut by the piece's cells,
// whose faces towards other pieces move inward by `clearance` (two pieces end up 2*clearance apart); the
// model's own surface is kept as it is. `bevel` chamfers the convex edges of those cells (where they lie
// inside the model). OpenSCAD 2021 renders the intersection with CGAL: allow a while for big models.
source_file = @SOURCE@;  // the model, relative to this file
module _model() { translate(-origin) import(source_file, convexity = 10); }

"""


def _scad_string(text: str) -> str:
    """An OpenSCAD string literal."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _num(value: float) -> str:
    """The shortest text that reads back as the same double (``10`` for whole numbers)."""
    value = float(value)
    if value == 0.0:
        return "0"
    if value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(value)


def _vec(values) -> str:
    return "[" + ", ".join(_num(v) for v in values) + "]"


@lru_cache(maxsize=4096)
def _refined_expr(r: int) -> str:
    """A refined boundary index ``3 * cell + sign`` as ``pitch*cell + clearance*sign``."""
    cell = (int(r) + 1) // 3
    return coordinate_expr(cell, int(r) - 3 * cell)


def _module_name(piece: int, count: int) -> str:
    """``piece_07``: the piece's file stem as an identifier."""
    return piece_stem(piece, count).replace("-", "_")


def _term_expr(half: int, sign: int, offset: float) -> str:
    """An engraving coordinate ``pitch*half/2 + clearance*sign + offset`` (:class:`interlock.solids.labels.Engraving`)."""
    text = f"pitch*{int(half)}/2"
    if sign:
        text += f" {'-' if sign < 0 else '+'} clearance*{abs(int(sign))}"
    if offset:
        text += f" {'-' if offset < 0 else '+'} {_num(abs(offset))}"
    return text


def _engraved(lines: list[str], engraving) -> list[str]:
    """A piece module's ``lines`` with its engraved number cut out (``--labels``, issue 20): ``difference() {
    piece; if (labels) union() { boxes } }``, the boxes of :mod:`interlock.solids.labels`."""
    body = ["    " + line if line else line for line in lines[2:-2]]
    cut = [f"        // engraved \"{engraving.text}\": {engraving.describe()}, {_num(engraving.depth)} mm deep "
           f"(hidden when assembled)", "        if (labels) union() {"]
    for lo, hi in engraving.terms():
        cut.append("            _box([" + ", ".join(_term_expr(*t) for t in lo) + "], ["
                   + ", ".join(_term_expr(*t) for t in hi) + "]);")
    cut.append("        }")
    return lines[:2] + ["    difference() {"] + body + cut + ["    }"] + lines[-2:]


#: The Customizer switch of a labelled file (``@@LABELS_SETTING@@``; empty without labels).
_LABELS_SETTING = """// Cut the engraved piece numbers (on a face each piece shares with another, hidden when assembled)
labels = true;
"""


def _piece_module(piece: int, count: int, cells: np.ndarray,
                  labels: np.ndarray | None = None, engraving=None, fills: np.ndarray | None = None,
                  obstacles: np.ndarray | None = None) -> tuple[str, str]:
    """(module source, bounding-box expression) of one piece (with the ``fills`` that close its self-contact
    slits); with ``labels`` the smooth piece (the model cut
    by the piece's cells eroded against the other pieces only); with ``engraving`` its number cut out."""
    if labels is None:
        boxes = eroded_boxes(cells, fills)
        edges = convex_edges(cells, fills)
    else:
        boxes = region_boxes(labels, piece, obstacles)
        edges = _convex_runs(*region_occupancy(labels, piece, obstacles))
    lines = [f"// {piece_label(piece, count)}: {len(cells)} cells, {len(boxes)} boxes, {len(edges)} convex edges",
             f"module {_module_name(piece, count)}() {{", "    _bevelled(["]
    edge_rows = []
    for n in range(len(edges)):
        fields = [str(int(edges.axis[n])), _refined_expr(edges.start[n]), _refined_expr(edges.stop[n]),
                  _refined_expr(edges.line[n, 0]), _refined_expr(edges.line[n, 1]),
                  str(int(edges.inward[n, 0])), str(int(edges.inward[n, 1]))]
        edge_rows.append("        [" + ", ".join(fields) + "]")
    lines.append(",\n".join(edge_rows))
    pad = "        " if labels is None else "            "
    lines += ["    ]) union() {"] if labels is None else ["    ]) intersection() {", "        _model();",
                                                          "        union() {"]
    for m in range(len(boxes)):
        lo = ", ".join(coordinate_expr(boxes.lo_cell[m, k], boxes.lo_sign[m, k]) for k in range(3))
        hi = ", ".join(coordinate_expr(boxes.hi_cell[m, k], boxes.hi_sign[m, k]) for k in range(3))
        lines.append(f"{pad}_box([{lo}], [{hi}]);")
    lines += ["    }", "}", ""] if labels is None else ["        }", "    }", "}", ""]
    if engraving is not None:
        lines = _engraved(lines, engraving)

    rlo, rhi = _refined_corners(boxes)
    bmin, bmax = rlo.min(axis=0), rhi.max(axis=0)
    bbox = ("[[" + ", ".join(_refined_expr(r) for r in bmin) + "], ["
            + ", ".join(_refined_expr(r) for r in bmax) + "]]")
    return "\n".join(lines), bbox


def scad_source(puzzle: Puzzle, clearance: float, layout: PlateLayout | None = None,
                smooth: SmoothSurface | None = None, colors: PieceColors | None = None,
                engravings: Mapping[int, object] | None = None) -> str:
    """The text of ``puzzle.scad`` for a puzzle eroded by ``clearance`` mm (the file's default).

    ``colors[n - 1]`` is piece ``n``'s RGB (default: :func:`interlock.show.palette.puzzle_colors`).

    With ``smooth`` (a smooth puzzle) every piece is the model ``smooth.source`` cut by its cells eroded
    against the other pieces, and the plate layout and bounding boxes come from ``smooth.meshes``; without it
    the output is the voxel file, unchanged. ``engravings`` (``--labels``: piece id -> :class:`interlock.solids.labels.Engraving`,
    voxel puzzles) cuts each piece's engraved number; without it the file is as before.
    """
    count = puzzle.piece_count
    if not 0.0 < clearance < puzzle.pitch / 2.0:
        raise BadInputError(f"clearance {clearance:g} mm must lie strictly between 0 and pitch/2 = "
                            f"{puzzle.pitch / 2:g} mm")
    if layout is None:
        try:
            layout = layout_plates(piece_meshes(puzzle, clearance) if smooth is None else dict(smooth.meshes))
        except BadInputError:  # a piece larger than the default plate: the file just has no plate part
            layout = PlateLayout(placements=(), plate_size=(220.0, 220.0), gap=5.0)
    modules, bboxes = [], []
    labels = None if smooth is None else np.asarray(puzzle.labels)
    fills = contact_fills(puzzle.labels) if smooth is None else {}
    for piece in range(1, count + 1):
        source, bbox = _piece_module(piece, count, puzzle.piece_voxels(piece), labels,
                                     (engravings or {}).get(piece), fills.get(piece),
                                     None if smooth is None else smooth.obstacles)
        if smooth is not None:
            # the printed piece's box (at the export clearance) in grid coordinates: a plate seats it on z = 0
            bounds = np.asarray(smooth.meshes[piece].bounds, dtype=np.float64) - np.asarray(puzzle.origin, float)
            bbox = "[" + _vec(bounds[0]) + ", " + _vec(bounds[1]) + "]"
        modules.append(source)
        bboxes.append(bbox)
    if colors is None:
        colors = puzzle_colors(puzzle.labels, puzzle.key)
    dispatch = "\n".join(f"    if (i == {p}) {_module_name(p, count)}();" for p in range(1, count + 1))
    colors = "[\n    " + ",\n    ".join(_vec(np.round(c, 4)) for c in colors) + "\n]"
    directions = []
    for piece in range(1, count + 1):
        d = puzzle.direction_of(piece)
        directions.append(_vec(DIRECTION_VECTORS[d] if d else (0, 0, 0)))
    layout_rows = []
    for p in sorted(layout.placements, key=lambda p: p.piece):
        rot = "[" + ", ".join("[" + ", ".join(str(int(v)) for v in row) + "]" for row in p.rotation) + "]"
        layout_rows.append(f"[{p.piece}, {p.plate + 1}, {_vec(p.corner)}, {rot}]")
    extent = float(np.max(puzzle.labels.shape)) * puzzle.pitch
    values = {
        "TITLE": f"Interlock puzzle: {count} pieces, pitch {_num(puzzle.pitch)} mm, grid "
                 f"{' x '.join(str(s) for s in puzzle.labels.shape)}",
        "VERSION": __version__,
        "PLATE_W": _num(layout.plate_size[0]),
        "PLATE_D": _num(layout.plate_size[1]),
        "PITCH": _num(puzzle.pitch),
        "CLEARANCE": _num(clearance),
        "EXPLODE": _num(round(extent, 3)),
        "EXPLODE_MAX": _num(round(3 * extent)),
        **customizer_ranges(puzzle.pitch),
        "PLATE_SLIDER_MAX": str(max(layout.plate_count, 1)),
        "ORIGIN": _vec(np.asarray(puzzle.origin, dtype=np.float64)),
        "PIECE_COUNT": str(count),
        "PLATE_COUNT": str(layout.plate_count),
        "COLORS": colors,
        "DIRECTIONS": "[" + ", ".join(directions) + "]",
        "BBOXES": "[\n    " + ",\n    ".join(bboxes) + "\n]",
        "LAYOUT": "[\n    " + ",\n    ".join(layout_rows) + "\n]",
        "PIECE_MODULES": "\n".join(modules),
        "DISPATCH": dispatch,
        "SMOOTH": "" if smooth is None else _SMOOTH_SCAD.replace("@SOURCE@", _scad_string(smooth.source)),
        "LABELS_SETTING": _LABELS_SETTING if engravings else "",
    }
    return render_template("puzzle.scad.in", values)


def customizer_ranges(pitch: float) -> dict[str, str]:
    """The Customizer slider steps and maxima of ``clearance`` and ``bevel`` for a pitch (template values).

    The clearance slider ends below a quarter of the pitch (the generator's own limit, so the pieces keep
    their shape); the bevel slider at a quarter of the pitch.
    """
    step = 10.0 ** math.floor(math.log10(pitch / 1000.0))  # about a thousandth of the pitch, a power of ten
    step = max(step, 0.001)
    top = math.floor((pitch / 4) / step - 1) * step
    return {"CLEARANCE_STEP": _num(step), "CLEARANCE_MAX": _num(round(top, 6)),
            "BEVEL_MAX": _num(round(math.floor((pitch / 4) / step) * step, 6))}


def parameter_sets(pitch: float, clearance: float) -> dict:
    """OpenSCAD parameter sets for ``openscad -p puzzle.params.json -P NAME``: the clearance as made, a usual
    FDM and a usual resin clearance (each only where it stays below a quarter of the pitch)."""
    sets = {"as-made": {"clearance": _num(clearance)}}
    for name, value in (("fdm", 0.15), ("resin", 0.05)):
        if value < pitch / 4:
            sets[name] = {"clearance": _num(value)}
    return {"parameterSets": sets, "fileFormatVersion": "1"}


def write_scad(puzzle: Puzzle, clearance: float, out_dir: Path | str,
               layout: PlateLayout | None = None, smooth: SmoothSurface | None = None,
               colors: PieceColors | None = None,
               engravings: Mapping[int, object] | None = None) -> list[Path]:
    """Write ``puzzle.scad`` and its OpenSCAD parameter sets ``puzzle.params.json`` into ``out_dir``; returns
    both paths.

    ``layout`` is the print-plate layout to embed (pass the one used for ``plate.3mf``); it is computed with
    the default plate when omitted (and left empty when a piece does not fit on that plate). ``smooth``
    makes the smooth file (see :func:`scad_source`); ``smooth.source`` must be in ``out_dir``. ``colors``: as
    in :func:`scad_source`. ``engravings`` cuts
    the engraved piece numbers (see :func:`scad_source`).
    """
    out = Path(out_dir) / "puzzle.scad"
    params = Path(out_dir) / "puzzle.params.json"
    text = scad_source(puzzle, clearance, layout, smooth=smooth, colors=colors, engravings=engravings)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")
        params.write_text(json.dumps(parameter_sets(puzzle.pitch, clearance), indent=2) + "\n", encoding="utf-8")
    except OSError as err:
        raise OutputError(f"cannot write {out}: {err.strerror or err}") from err
    return [out, params]
