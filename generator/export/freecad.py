"""The puzzle as a parametric FreeCAD document: a macro (always) and the ``.FCStd`` it builds (when FreeCAD is here).

``puzzle_freecad.py`` is rendered from ``cad_templates/puzzle_freecad.py.in``: a spreadsheet holds pitch and
clearance, every eroded box is a ``Part::Box`` bound to it by expressions, and each piece is one refined
``Part::MultiFuse``. :func:`build_fcstd` runs the macro through ``freecadcmd``. FreeCAD exits 0 even when a
script raises, so the macro ends with status 1 on any error, and its output path is passed in the
environment (extra command-line arguments would be opened as documents).

FreeCAD's Refine can make an invalid shape of a correct fuse (FreeCAD 0.20.2, pieces of a 100-piece cube:
"Unorientable shape"), so the macro checks every refined piece with ``isValid()`` and keeps Refine off
for a piece whose refined shape is not one valid solid. When the macro fails it writes one line
``interlock-error: <exception>``; :func:`build_fcstd` shows that line (FreeCAD's own output ends with
recompute progress such as ``(100 %)``, which says nothing).

Smooth puzzles (``smooth=SmoothSurface(...)``): the boxes are each piece's cells eroded against the other
pieces only, and each piece is a ``Part::Common`` of its fused boxes with the model (``source.stl`` beside the
macro, read with ``Mesh``, sewn by ``Part.Shape.makeShapeFromMesh`` into a solid that must pass ``isValid``), so
the clearance stays live. The smooth code enters the template only through the ``@@SMOOTH_DEFS@@`` and
``@@SMOOTH_CALL@@`` markers, which are empty for voxel puzzles: their macro is unchanged byte for byte.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import BadInputError, OutputError, param
from ..puzzle import Puzzle, piece_label, piece_stem
from ..show.palette import PieceColors, puzzle_colors
from ..solids.erosion import contact_fills, eroded_boxes, region_boxes
from .scad import SmoothSurface, render_template

__all__ = ["macro_source", "write_freecad_macro", "build_fcstd", "failure_detail", "macro_box_count", "freecad_command", "MISSING_FREECAD"]

MISSING_FREECAD = f"FreeCAD is not installed (freecadcmd not found); install it or drop fcstd from {param('formats')}"
#: Environment variable through which the macro learns where to save the document.
OUTPUT_ENV = "INTERLOCK_FCSTD"
#: Prefix of the line the macro prints with the reason it failed.
ERROR_PREFIX = "interlock-error:"
_PROGRESS = re.compile(r"^[\s(\d%)]*$")


def _tuple(values) -> str:
    return "(" + ", ".join(str(int(v)) for v in values) + ")"


#: The smooth macro's extra definitions (``@SOURCE@`` is the model's file name as a Python literal).
_SMOOTH_DEFS = '''# ---------------------------------------------------------------------------------------------------------
# SMOOTH PUZZLE: the boxes of each piece are its cells, eroded by clearance only against the other pieces;
# the piece is that fused body in common with the model (SOURCE_STL, in model coordinates, next to this
# macro), so the model's own surface is kept and clearance stays live. The model is read as a mesh, sewn
# into a solid (Part.Shape.makeShapeFromMesh) and checked with isValid.
SOURCE_STL = @SOURCE@


def _model_solid():
    import Mesh
    import Part

    here = globals().get("__file__")
    folder = os.path.dirname(os.path.abspath(here)) if here else os.getcwd()
    mesh = Mesh.Mesh(os.path.join(folder, SOURCE_STL))
    shell = Part.Shape()
    shell.makeShapeFromMesh(mesh.Topology, 1e-6)
    solid = Part.Solid(Part.Shell(shell.Faces))
    if solid.Volume < 0:
        solid.reverse()
    if not solid.isValid():
        raise RuntimeError("%s did not sew into a valid solid" % SOURCE_STL)
    return solid


def _smooth(doc, bodies):
    """Each piece body in common with the model; returns [(common, rgb, hidden objects)]."""
    model = doc.addObject("Part::Feature", "Model")
    model.Label = "model (%s)" % SOURCE_STL
    model.Shape = _model_solid()
    out = []
    for n, (body, rgb, parts) in enumerate(bodies):
        common = doc.addObject("Part::Common", body.Name + "_smooth")
        common.Base = body
        common.Tool = model
        common.Refine = False
        label = body.Label
        body.Label = label + " cells"  # labels are unique: free the piece's name first
        common.Label = label
        hidden = list(parts) + ([body] if body not in parts else [])
        out.append((common, rgb, hidden + ([model] if n == 0 else [])))
    doc.recompute()
    return out


'''


#: The labelled macro's extra definitions (``--labels``, issue 20; ``@TABLE@`` is the boxes per piece).
_LABELS_DEFS = '''# ---------------------------------------------------------------------------------------------------------
# ENGRAVED PIECE NUMBERS: piece -> boxes cut from a face the piece shares with another piece (hidden when
# assembled). A box is (lo, hi), each corner three (h, s, o) terms: the coordinate along that axis is
# pitch * h / 2 + clearance * s + o (mm) in grid coordinates, so the cut follows pitch and clearance.
LABEL_BOXES = @TABLE@


def _term(h, s, o):
    text = "%s.pitch * %d / 2" % (SHEET, h)
    if s:
        text += " %s %s.clearance * %d" % ("-" if s < 0 else "+", SHEET, abs(s))
    if o:
        text += " %s %r" % ("-" if o < 0 else "+", abs(o))
    return text


def _engrave(doc, bodies):
    """Each piece body minus its engraved number (a Part::Cut); returns [(cut, rgb, hidden objects)]."""
    out = []
    for (piece, name, label, _rgb, _boxes), (body, rgb, parts) in zip(PIECES, bodies):
        cuts = LABEL_BOXES.get(piece)
        if not cuts:
            out.append((body, rgb, parts))
            continue
        tools = []
        for i, (lo, hi) in enumerate(cuts):
            box = doc.addObject("Part::Box", "%s_label%02d" % (name, i + 1))
            box.Label = "%s label box %d" % (label, i + 1)
            for prop, k in (("Length", 0), ("Width", 1), ("Height", 2)):
                box.setExpression(prop, "(%s) - (%s)" % (_term(*hi[k]), _term(*lo[k])))
            for k, axis in enumerate(AXES):
                box.setExpression(".Placement.Base." + axis, "%s.origin_%s + %s" % (SHEET, axis, _term(*lo[k])))
            tools.append(box)
        tool = tools[0]
        if len(tools) > 1:
            tool = doc.addObject("Part::MultiFuse", name + "_label")
            tool.Shapes = tools
            tool.Label = label + " label"
        cut = doc.addObject("Part::Cut", name + "_labelled")
        cut.Base = body
        cut.Tool = tool
        cut.Refine = False
        body.Label = label + " unlabelled"  # labels are unique: free the piece's name first
        cut.Label = label
        out.append((cut, rgb, list(parts) + [body] + tools + ([tool] if tool not in tools else [])))
    doc.recompute()
    return out


'''


def _labels_table(engravings) -> str:
    """The macro's LABEL_BOXES literal: piece -> [(lo, hi)] of (half, sign, offset) terms."""
    rows = []
    for piece in sorted(engravings):
        boxes = ",\n        ".join(repr(box) for box in engravings[piece].terms())
        rows.append(f"    {piece}: [\n        {boxes}],")
    return "{\n" + "\n".join(rows) + "\n}"


def macro_source(puzzle: Puzzle, clearance: float, smooth: SmoothSurface | None = None,
                 colors: PieceColors | None = None, engravings=None) -> str:
    """The text of ``puzzle_freecad.py`` for a puzzle eroded by ``clearance`` mm (the sheet's default).

    With ``smooth`` each piece's boxes are its cells eroded against the other pieces only and the piece is
    their fusion in common with the model ``smooth.source`` (beside the macro); without it the output is
    the voxel macro, unchanged. ``colors[n - 1]`` is piece ``n``'s RGB (default:
    :func:`interlock.show.palette.puzzle_colors`). ``engravings`` (``--labels``: piece id ->
    :class:`interlock.solids.labels.Engraving`) cuts each piece's number with a ``Part::Cut``; without it the
    macro is as before, byte for byte.
    """
    count = puzzle.piece_count
    if colors is None:
        colors = puzzle_colors(puzzle.labels, puzzle.key)
    entries = []
    fills = contact_fills(puzzle.labels) if smooth is None else {}
    for piece in range(1, count + 1):
        boxes = (eroded_boxes(puzzle.piece_voxels(piece), fills.get(piece)) if smooth is None
                 else region_boxes(puzzle.labels, piece, smooth.obstacles))
        rows = []
        for m in range(len(boxes)):
            rows.append("(" + ", ".join(_tuple(v[m]) for v in (boxes.lo_cell, boxes.lo_sign, boxes.hi_cell,
                                                              boxes.hi_sign)) + ")")
        rgb = "(" + ", ".join(f"{c:.4f}" for c in colors[piece - 1]) + ")"
        entries.append(
            f"    ({piece}, {piece_stem(piece, count).replace('-', '_')!r}, {piece_label(piece, count)!r}, {rgb}, [\n        "
            + ",\n        ".join(rows) + "]),"
        )
    origin = np.asarray(puzzle.origin, dtype=np.float64)
    values = {
        "TITLE": f"Interlock puzzle: {count} pieces, pitch {puzzle.pitch:g} mm, grid "
                 f"{' x '.join(str(s) for s in puzzle.labels.shape)}",
        "VERSION": __version__,
        "PITCH": repr(float(puzzle.pitch)),
        "CLEARANCE": repr(float(clearance)),
        "ORIGIN": "(" + ", ".join(repr(float(v)) for v in origin) + ")",
        "PIECES": "[\n" + "\n".join(entries) + "\n]",
        "SMOOTH_DEFS": "" if smooth is None else _SMOOTH_DEFS.replace("@SOURCE@", repr(str(smooth.source))),
        "SMOOTH_CALL": "" if smooth is None else "    bodies = _smooth(doc, bodies)\n",
        "LABELS_DEFS": _LABELS_DEFS.replace("@TABLE@", _labels_table(engravings)) if engravings else "",
        "LABELS_CALL": "    bodies = _engrave(doc, bodies)\n" if engravings else "",
    }
    return render_template("puzzle_freecad.py.in", values)


def write_freecad_macro(puzzle: Puzzle, clearance: float, out_dir: Path | str,
                        smooth: SmoothSurface | None = None, colors: PieceColors | None = None,
                        engravings=None) -> Path:
    """Write ``puzzle_freecad.py`` into ``out_dir`` and return its path (``smooth``, ``colors``, ``engravings``: see
    :func:`macro_source`)."""
    if not 0.0 < clearance < puzzle.pitch / 2.0:
        raise BadInputError(f"clearance {clearance:g} mm must lie strictly between 0 and pitch/2 = "
                            f"{puzzle.pitch / 2:g} mm")
    out = Path(out_dir) / "puzzle_freecad.py"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(macro_source(puzzle, clearance, smooth, colors, engravings), encoding="utf-8")
    except OSError as err:
        raise OutputError(f"cannot write {out}: {err.strerror or err}") from err
    return out


def freecad_command() -> str | None:
    """The path of ``freecadcmd`` (or ``FreeCADCmd``), or None when FreeCAD is not installed."""
    return shutil.which("freecadcmd") or shutil.which("FreeCADCmd")


#: Seconds allowed per FreeCAD box on top of :data:`BASE_TIMEOUT`: FreeCAD 0.20 fuses and refines about 25
#: boxes per CPU second (100-piece cube 25^3: 6456 boxes, 5 CPU minutes), ten times that leaves room for a
#: slow or busy machine.
SECONDS_PER_BOX = 0.4
#: Seconds allowed for FreeCAD to start, save and for a puzzle of a few boxes.
BASE_TIMEOUT = 600.0


def macro_box_count(source: str) -> int:
    """The number of boxes in a macro's PIECES table (one per line that starts with ``((``)."""
    return sum(1 for line in source.splitlines() if line.lstrip().startswith("(("))


def build_fcstd(macro_path: Path | str, timeout: float | None = None) -> Path:
    """Run the macro through ``freecadcmd`` and return the ``puzzle.FCStd`` saved next to it.

    ``timeout`` (seconds) defaults to :data:`BASE_TIMEOUT` plus :data:`SECONDS_PER_BOX` per box of the macro.
    Raises :class:`BadInputError` when FreeCAD is missing and :class:`OutputError` when the macro fails
    (with the reason it printed, see :func:`failure_detail`) or runs out of time.
    """
    macro_path = Path(macro_path).resolve()
    if timeout is None:
        try:
            boxes = macro_box_count(macro_path.read_text(encoding="utf-8"))
        except OSError as err:
            raise OutputError(f"cannot read {macro_path}: {err.strerror or err}") from err
        timeout = BASE_TIMEOUT + SECONDS_PER_BOX * boxes
    command = freecad_command()
    if command is None:
        raise BadInputError(MISSING_FREECAD)
    out = macro_path.with_name("puzzle.FCStd")
    if out.exists():
        out.unlink()
    env = dict(os.environ)
    env[OUTPUT_ENV] = str(out)
    try:
        proc = subprocess.run([command, str(macro_path)], cwd=str(macro_path.parent), env=env,
                              stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as err:
        raise OutputError(f"FreeCAD did not finish {macro_path.name} within {timeout:g} s") from err
    if proc.returncode != 0 or not out.is_file():
        detail = failure_detail(proc.stdout, proc.stderr, proc.returncode)
        raise OutputError(f"FreeCAD failed to build {out.name} from {macro_path.name}: {detail}")
    return out


def failure_detail(stdout: str, stderr: str, returncode: int) -> str:
    """The reason a FreeCAD run failed, from its output.

    The macro's ``interlock-error:`` line when there is one, else the last line of stderr, else the last
    stdout line that is not recompute progress (``(37 %)``), else the exit status.
    """
    lines = [line.strip() for line in re.split(r"[\r\n]+", stderr + "\n" + stdout)]
    marked = [line[len(ERROR_PREFIX):].strip() for line in lines if line.startswith(ERROR_PREFIX)]
    if marked:
        return marked[-1]
    for text in (stderr, stdout):
        useful = [line.strip() for line in re.split(r"[\r\n]+", text) if not _PROGRESS.match(line)]
        if useful:
            return useful[-1]
    return f"exit status {returncode}"
