"""STEP files of the eroded piece solids: one file per piece and one coloured, named assembly.

Cost (design notes, measured on the 100-piece cube 25^3, 2 shared cores): OCCT's STEP writer costs
about the same per face in a piece file as in the assembly (piece files 21 s, assembly 20 s of CPU
with parametric curves), so the writing is linear in the faces written; the files are independent, so
:func:`write_steps` writes them on every core, the assembly as one item beside the pieces (one writer,
one transfer of each solid into it). Every face is planar, so no p-curves (2D copies of each edge in
the parameter space of each of its faces) are written (``write.surfacecurve.mode`` 0): readers
rebuild them exactly from the plane, and leaving them out halves the writing time and makes the
files 2.7x smaller.

Byte-identical output: OCCT numbers assembly occurrences with a process-wide counter and orders the colour
blocks by shape address, so both are rewritten (:func:`_step_bytes`, :func:`_canonical_styles`); the same
solids then give the same bytes in any process, which is what lets the files be written by workers.
Colours are the one palette of :mod:`interlock.show.palette` (the pictures, viewer, 3MF, SCAD and FreeCAD
use it too). The header's FILE_NAME names interlock and its version as author and originating system; its
time stamp is fixed (or ``SOURCE_DATE_EPOCH`` when set), so the same solids give the same bytes.

Writer (issue 19): OCP's XCAF document and ``STEPCAFControl_Writer`` are driven here directly
(:func:`_document`, :func:`_occ_step`), building the same document build123d's ``export_step`` builds (millimetres,
auto-naming, a name and an sRGB colour on each part and on its component), so the files are byte for byte
what they were through build123d, whose import alone cost about 5 s of CPU per run. The solids may be OCP
shapes or build123d objects (their ``wrapped`` shape is written).
"""

from __future__ import annotations

import io
import os
import re
from collections.abc import Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import OutputError
from ..puzzle import piece_filename, piece_label
from ..show.palette import piece_colors
from .stl import PIECES_DIR

__all__ = ["default_piece_colors", "piece_label", "write_piece_steps", "write_assembly_step", "write_steps"]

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


#: One part of a STEP file: (OCP shape, name, RGB in 0..1 or None).
_Part = tuple[Any, str | None, tuple[float, float, float] | None]


def _rgba(rgb: tuple[float, float, float]):
    """An OCCT colour from sRGB components in 0..1, opaque (as build123d's ``Color(r, g, b)``)."""
    from OCP.Quantity import Quantity_Color, Quantity_ColorRGBA, Quantity_TypeOfColor

    return Quantity_ColorRGBA(Quantity_Color(*(float(c) for c in rgb), Quantity_TypeOfColor.Quantity_TOC_sRGB), 1.0)


def _document(root: _Part, children: list[_Part] | None):
    """The XCAF document of one named, coloured shape (``children`` None) or of an assembly: ``root`` names
    the compound of the ``children``, each a named, coloured component."""
    from OCP.TCollection import TCollection_ExtendedString
    from OCP.TDataStd import TDataStd_Name
    from OCP.TDF import TDF_Label
    from OCP.TDocStd import TDocStd_Document
    from OCP.XCAFApp import XCAFApp_Application
    from OCP.XCAFDoc import XCAFDoc_ColorType, XCAFDoc_DocumentTool, XCAFDoc_ShapeTool

    doc = TDocStd_Document(TCollection_ExtendedString("XmlOcaf"))
    application = XCAFApp_Application.GetApplication_s()
    application.NewDocument(TCollection_ExtendedString("MDTV-XCAF"), doc)
    application.InitDocument(doc)
    XCAFDoc_DocumentTool.SetLengthUnit_s(doc, 0.001)  # millimetres
    shapes = XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    color_tool = XCAFDoc_DocumentTool.ColorTool_s(doc.Main())
    shapes.SetAutoNaming_s(True)

    def describe(label, name: str | None, rgb) -> None:
        referred = TDF_Label()
        if not XCAFDoc_ShapeTool.IsReference_s(label) or not XCAFDoc_ShapeTool.GetReferredShape_s(label, referred) \
                or referred.IsNull():
            referred = None
        if name:
            TDataStd_Name.Set_s(label, TCollection_ExtendedString(name))
            if referred is not None:
                TDataStd_Name.Set_s(referred, TCollection_ExtendedString(name))
        if rgb is not None:
            color = _rgba(rgb)
            color_tool.SetColor(label, color, XCAFDoc_ColorType.XCAFDoc_ColorGen)
            if referred is not None:
                color_tool.SetColor(referred, color, XCAFDoc_ColorType.XCAFDoc_ColorGen)

    shape, name, rgb = root
    if children is not None:
        from OCP.BRep import BRep_Builder
        from OCP.TopoDS import TopoDS_Compound

        builder = BRep_Builder()
        shape = TopoDS_Compound()
        builder.MakeCompound(shape)
        for child, _, _ in children:
            builder.Add(shape, child)
    top = shapes.AddShape(shape, False)
    describe(top, name, rgb)
    for child, child_name, child_rgb in children or ():
        component = shapes.AddComponent(top, child)
        if not component.IsNull():
            describe(component, child_name, child_rgb)
    shapes.UpdateAssemblies()
    return doc


#: OCCT numbers assembly occurrences with a counter that lives as long as the process (and wraps the
#: line by its length), so each occurrence entity is rewritten with its rank in the file, on one line.
_NAUO = re.compile(rb"NEXT_ASSEMBLY_USAGE_OCCURRENCE\('\d+'(.*?)\);", re.DOTALL)


def _occ_step(root: _Part, children: list[_Part] | None) -> bytes:
    """OCCT's STEP text (AP214, millimetres, no p-curves) of :func:`_document`, as it leaves the writer."""
    from OCP.APIHeaderSection import APIHeaderSection_MakeHeader
    from OCP.IFSelect import IFSelect_ReturnStatus
    from OCP.Interface import Interface_Static
    from OCP.Message import Message, Message_Gravity
    from OCP.STEPCAFControl import STEPCAFControl_Controller, STEPCAFControl_Writer
    from OCP.STEPControl import STEPControl_Controller, STEPControl_StepModelType
    from OCP.TCollection import TCollection_HAsciiString
    from OCP.XSControl import XSControl_WorkSession

    doc = _document(root, children)
    for printer in Message.DefaultMessenger_s().Printers():  # OCCT's console chatter: failures only
        printer.SetTraceLevel(Message_Gravity.Message_Fail)
    writer = STEPCAFControl_Writer(XSControl_WorkSession(), False)
    writer.SetColorMode(True)
    writer.SetLayerMode(True)
    writer.SetNameMode(True)
    header = APIHeaderSection_MakeHeader(writer.Writer().Model())
    if not header.IsDone():
        header = APIHeaderSection_MakeHeader(0)
        header.Apply(writer.Writer().Model())
    if root[1]:
        header.SetName(TCollection_HAsciiString(root[1]))
    header.SetTimeStamp(TCollection_HAsciiString(_TIMESTAMP))
    STEPCAFControl_Controller.Init_s()
    STEPControl_Controller.Init_s()
    Interface_Static.SetIVal_s("write.surfacecurve.mode", 0)  # planar faces: no p-curves (module notes)
    Interface_Static.SetIVal_s("write.precision.mode", 0)  # the average tolerance of the shape
    writer.Transfer(doc, STEPControl_StepModelType.STEPControl_AsIs)
    buf = io.BytesIO()
    if writer.WriteStream(buf) != IFSelect_ReturnStatus.IFSelect_RetDone:
        raise OutputError("the STEP writer failed")
    return buf.getvalue()


def _step_bytes(shape, label: str | None = None, rgb: tuple[float, float, float] | None = None,
                children: list[_Part] | None = None) -> bytes:
    """The STEP text of a shape (OCP, or a build123d object) named ``label`` and coloured ``rgb``, or of an
    assembly of ``children`` ``(shape, name, rgb)`` named ``label``: the same bytes for the same input in any
    process."""
    from ..solids.brep import occ_shape

    data = _occ_step((occ_shape(shape) if shape is not None else None, label, rgb),
                     None if children is None else [(occ_shape(s), n, c) for s, n, c in children])
    data = _FILE_NAME.sub(lambda m: _file_name(m.group(1)), data, count=1)
    counter = iter(range(1, 1 << 31))

    def renumber(m: re.Match) -> bytes:
        tail = re.sub(rb"\r?\n *", b"", m.group(1))
        return b"NEXT_ASSEMBLY_USAGE_OCCURRENCE('%d'%s);" % (next(counter), tail)

    return _canonical_styles(_NAUO.sub(renumber, data))


_ENTITY = re.compile(rb"^#(\d+) = ", re.M)
_REF = re.compile(rb"#(\d+)")
_STYLES = b"MECHANICAL_DESIGN_GEOMETRIC_PRESENTATION_REPRESENTATION"


def _canonical_styles(text: bytes) -> bytes:
    """The colour section of a STEP text in one order for the same content, in any process.

    OCCT writes the colour styles last, one block per coloured part, each block opened by a
    MECHANICAL_DESIGN_GEOMETRIC_PRESENTATION_REPRESENTATION and numbered consecutively; the order of the
    blocks follows a map keyed by shape addresses, so it changes from process to process. Each block refers
    only to itself and to entities before the colour section, so the blocks are sorted by their content
    (numbers inside a block taken relative to its start) and renumbered in that order, one entity per line.
    A text that does not have this shape is returned unchanged.
    """
    first = text.find(_STYLES)
    if first < 0:
        return text
    begin = text.rfind(b"\n", 0, first) + 1
    end = text.find(b"ENDSEC;", begin)
    starts = [m for m in _ENTITY.finditer(text, begin, end)]
    if not starts or starts[0].start() != begin:
        return text
    entities = [(int(m.group(1)), re.sub(rb"\r?\n *", b"", text[m.start():nxt]).rstrip() + b"\n")
                for m, nxt in zip(starts, [m.start() for m in starts[1:]] + [end])]
    ids = [number for number, _ in entities]
    if ids != list(range(ids[0], ids[0] + len(ids))):
        return text
    blocks: list[list[tuple[int, bytes]]] = []
    for number, body in entities:
        if _STYLES in body or not blocks:
            blocks.append([])
        blocks[-1].append((number, body))

    def shifted(block: list[tuple[int, bytes]], delta: int, mark: bytes = b"#") -> bytes:
        low, high = block[0][0], block[-1][0]

        def move(m: re.Match) -> bytes:
            number = int(m.group(1))
            return mark + b"%d" % (number + delta) if low <= number <= high else m.group(0)

        return b"".join(_REF.sub(move, body) for _, body in block)

    keyed = sorted(blocks, key=lambda block: shifted(block, -block[0][0], b"@"))
    out, next_id = [], ids[0]
    for block in keyed:
        out.append(shifted(block, next_id - block[0][0]))
        next_id += len(block)
    return text[:begin] + b"".join(out) + text[end:]


def _write_data(data: bytes, path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    except OSError as err:
        raise OutputError(f"cannot write {path}: {err.strerror or err}") from err


def _palette(solids: Mapping[int, Any], colors: Mapping[int, tuple[float, float, float]] | None) -> dict:
    palette = dict(default_piece_colors(max(solids) if solids else 0))
    if colors:
        palette.update(colors)
    return palette


def _piece_bytes(solids: Mapping[int, Any], piece: int, key: int, palette: Mapping) -> bytes:
    return _step_bytes(solids[piece], piece_label(piece, max(solids), key), palette.get(piece))


def _assembly_bytes(solids: Mapping[int, Any], key: int, palette: Mapping) -> bytes:
    count = max(solids) if solids else 0
    children = [(solids[p], piece_label(p, count, key), palette.get(p)) for p in sorted(solids)]
    return _step_bytes(None, "interlock puzzle", None, children)


def write_steps(solids: Mapping[int, Any], out_dir: Path, key: int, assembly: Path | None = None,
                colors: Mapping[int, tuple[float, float, float]] | None = None,
                jobs: int | None = None) -> tuple[dict[int, Path], Path | None]:
    """Write the piece files (as :func:`write_piece_steps`) and, when ``assembly`` is a path, the
    assembly (as :func:`write_assembly_step`), every file on its own on up to ``jobs`` processes
    (None: every core; see :mod:`interlock.parallel`); the bytes do not depend on ``jobs``. ``solids`` maps
    piece id -> OCP ``TopoDS_Solid`` (or a build123d object wrapping one). ``colors``
    (piece id -> RGB in 0..1, e.g. from :func:`interlock.show.palette.puzzle_colors`) colours the piece
    files and the assembly alike (default: :func:`default_piece_colors`).

    Returns (piece id -> path, the assembly path or None). Raises OutputError when a file cannot be
    written.
    """
    from ..parallel import map_ordered

    count = max(solids) if solids else 0
    pieces = sorted(solids)
    items: list[int] = ([0] if assembly is not None else []) + pieces  # 0: the assembly, the longest item first

    palette = _palette(solids, colors)

    def step_text(item: int) -> bytes:
        return _assembly_bytes(solids, key, palette) if item == 0 else _piece_bytes(solids, item, key, palette)

    texts = map_ordered(step_text, items, jobs=jobs, chunks_per_job=8)
    paths: dict[int, Path] = {}
    for item, data in zip(items, texts):
        if item == 0:
            _write_data(data, Path(assembly))
        else:
            paths[item] = Path(out_dir) / PIECES_DIR / piece_filename(item, count, "step")
            _write_data(data, paths[item])
    return paths, (Path(assembly) if assembly is not None else None)


def write_piece_steps(solids: Mapping[int, Any], out_dir: Path, key: int, jobs: int | None = None,
                      colors: Mapping[int, tuple[float, float, float]] | None = None) -> dict[int, Path]:
    """Write ``out_dir/pieces/piece-NN.step``, one named solid per file, in model coordinates (``colors`` as
    in :func:`write_steps`). Returns id -> path."""
    return write_steps(solids, out_dir, key, colors=colors, jobs=jobs)[0]


def write_assembly_step(
    solids: Mapping[int, Any],
    path: Path,
    key: int,
    colors: Mapping[int, tuple[float, float, float]] | None = None,
) -> Path:
    """Write every piece in place as one STEP assembly: a part per piece, named and coloured.

    ``colors`` maps piece id -> RGB in 0..1 (default: :func:`default_piece_colors`).
    """
    path = Path(path)
    _write_data(_assembly_bytes(solids, key, _palette(solids, colors)), path)
    return path
