"""A clearance coupon: the puzzle's sliding joint printed at several clearances, so a maker can pick one.

Each clearance gets a **set** of two parts made by the same exact erosion as the puzzle pieces
(:func:`interlock.solids.erosion.piece_mesh`, pitch ``p``, clearance ``c``):

- a **channel**: a 2 x 3 x 2-cell block (x, y, z) whose middle top row is empty, a U open at both ends
  along x and at the top;
- a **bar**: the 2 x 1 x 1-cell piece that fills that row and slides along x.

Bar and channel meet on three faces, each gap ``2c`` wide, exactly like two puzzle pieces. Both print as
they lie (channel floor and bar bottom on the bed, no overhang). The clearance is embossed, in hundredths
of a millimetre (``05`` = 0.05 mm), as 3 x 5 pixel digits (the font of :data:`interlock.solids.labels.GLYPHS`) on the top of the channel's front wall and on the
bar's top, so the parts of a set stay matched. Sets stand in a row along x, each bar in front (-y) of its
channel, centred on the plate. Written as ``coupon.stl`` (every part in one file) and ``coupon.3mf`` (one
named, coloured object per part: ``c0.05 channel``, ``c0.05 bar``, ...); colours come from the one palette.

The bars are not interchangeable: the bar of clearance ``c1`` in the channel of ``c2`` has gap ``c1 + c2``.
Try each bar in its own channel; the smallest clearance whose bar slides freely is the one to give
``--clearance``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import BadInputError, OutputError
from ..solids.bed import DEFAULT_MARGIN, DEFAULT_PLATE

if TYPE_CHECKING:  # numpy and the geometry libraries load when a coupon is made, not for the command line's --help
    import manifold3d
    import trimesh

__all__ = ["DEFAULT_CLEARANCES", "DEFAULT_PITCH", "CouponPart", "coupon_parts", "write_coupon", "label_text"]

#: Clearances (mm per face) of the default coupon.
DEFAULT_CLEARANCES: tuple[float, ...] = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3)
#: Default cell size (mm) of the coupon joint.
DEFAULT_PITCH = 6.0
#: Height (mm) of the embossed digits above the face they stand on.
EMBOSS = 0.6
#: Gap (mm) between a bar and its channel, and between neighbouring sets.
SET_GAP = 4.0


_CHANNEL = [(x, y, z) for x in range(2) for y in range(3) for z in range(2) if not (y == 1 and z == 1)]
_BAR = [(x, 0, 0) for x in range(2)]


@dataclass(frozen=True)
class CouponPart:
    """One printable part, placed on the plate (z = 0 is the bed)."""

    #: ``c0.05 channel`` or ``c0.05 bar``.
    name: str
    clearance: float
    mesh: trimesh.Trimesh
    #: index into the palette (the channel and bar of set i share colour i).
    color_index: int


def label_text(clearance: float) -> str:
    """The embossed label: the clearance in hundredths of a millimetre, two digits at least (0.05 -> ``05``)."""
    hundredths = clearance * 100.0
    if abs(hundredths - round(hundredths)) > 1e-6:
        raise BadInputError(f"coupon clearance {clearance:g} mm is not a whole number of hundredths of a mm "
                            f"(use e.g. 0.05, 0.1, 0.15)")
    return f"{int(round(hundredths)):02d}"


def _manifold(mesh: trimesh.Trimesh) -> manifold3d.Manifold:
    import manifold3d
    import numpy as np

    return manifold3d.Manifold(manifold3d.Mesh64(vert_properties=np.asarray(mesh.vertices, dtype=np.float64),
                                                 tri_verts=np.asarray(mesh.faces, dtype=np.uint64)))


def _trimesh(solid: manifold3d.Manifold) -> trimesh.Trimesh:
    import numpy as np
    import trimesh

    mesh = solid.to_mesh64()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts, dtype=np.int64),
                           process=True)


def _embossed(mesh: trimesh.Trimesh, text: str, x0: float, x1: float, y0: float, y1: float, top: float
              ) -> trimesh.Trimesh:
    """``mesh`` with ``text`` raised by :data:`EMBOSS` on its face at height ``top``, centred in the rectangle
    [x0, x1] x [y0, y1] (text along +x, glyph tops towards +y)."""
    columns = 4 * len(text) - 1
    pixel = min((x1 - x0) / (columns + 1), (y1 - y0) / 6.0)
    if pixel < 0.4:
        raise BadInputError(f"the coupon face is too small for the label {text!r}: use a larger --pitch")
    left = (x0 + x1 - columns * pixel) / 2.0
    bottom = (y0 + y1 - 5 * pixel) / 2.0
    import manifold3d

    from ..solids.labels import GLYPHS  # the one 3 x 5 pixel font (also the engraved piece numbers)

    boxes = []
    for k, char in enumerate(text):
        for row, line in enumerate(GLYPHS[char]):
            for col, mark in enumerate(line):
                if mark == "#":
                    box = manifold3d.Manifold.cube((pixel, pixel, EMBOSS + 0.2))
                    boxes.append(box.translate((left + (4 * k + col) * pixel, bottom + (4 - row) * pixel,
                                                top - 0.2)))
    solid = manifold3d.Manifold.batch_boolean([_manifold(mesh)] + boxes, manifold3d.OpType.Add)
    return _trimesh(solid)


def coupon_parts(clearances: tuple[float, ...] = DEFAULT_CLEARANCES, pitch: float = DEFAULT_PITCH,
                 plate: tuple[float, float] = DEFAULT_PLATE, margin: float = DEFAULT_MARGIN) -> list[CouponPart]:
    """The coupon's parts (channel and bar per clearance, in the order given), laid out on the plate.

    Raises :class:`BadInputError` for no or repeated clearances, a clearance outside (0, pitch / 4), one that
    is not a whole number of hundredths, a pitch too small for the labels, or a row that does not fit the
    plate inside ``margin``.
    """
    import numpy as np

    from ..solids.erosion import piece_mesh

    clearances = tuple(float(c) for c in clearances)
    if not clearances:
        raise BadInputError("give at least one coupon clearance, e.g. --clearances 0.05,0.1,0.15")
    if len(set(round(c, 6) for c in clearances)) != len(clearances):
        raise BadInputError("coupon clearances must differ from each other")
    if not (np.isfinite(pitch) and pitch > 0):
        raise BadInputError(f"coupon pitch {pitch:g} mm must be positive")
    for c in clearances:
        if not 0.0 < c < pitch / 4.0:
            raise BadInputError(f"coupon clearance {c:g} mm must lie between 0 and pitch/4 = {pitch / 4:g} mm")
        label_text(c)
    set_width = 2 * pitch
    row_width = len(clearances) * set_width + (len(clearances) - 1) * SET_GAP
    row_depth = 4 * pitch + SET_GAP
    width, depth = float(plate[0]), float(plate[1])
    if row_width > width - 2 * margin + 1e-9 or row_depth > depth - 2 * margin + 1e-9:
        raise BadInputError(f"the coupon row ({row_width:.1f} x {row_depth:.1f} mm) does not fit the "
                            f"{width:g} x {depth:g} mm plate inside a {margin:g} mm margin: give fewer clearances "
                            f"or a smaller --pitch")
    x_start = (width - row_width) / 2.0
    y_bar = (depth - row_depth) / 2.0          # bar cells at y = y_bar .. y_bar + pitch
    y_channel = y_bar + pitch + SET_GAP        # channel cells at y = y_channel .. + 3 pitch
    parts = []
    for index, c in enumerate(clearances):
        text = label_text(c)
        x = x_start + index * (set_width + SET_GAP)
        channel = piece_mesh(np.array(_CHANNEL), pitch, c, (x, y_channel, 0.0))
        bar = piece_mesh(np.array(_BAR), pitch, c, (x, y_bar, 0.0))
        # every part rests on the bed: its lowest face is at z = c after erosion
        channel.apply_translation((0.0, 0.0, -c))
        bar.apply_translation((0.0, 0.0, -c))
        channel = _embossed(channel, text, x + c, x + 2 * pitch - c, y_channel + c, y_channel + pitch - c,
                            2 * pitch - 2 * c)
        bar = _embossed(bar, text, x + c, x + 2 * pitch - c, y_bar + c, y_bar + pitch - c, pitch - 2 * c)
        parts.append(CouponPart(f"c{c:g} channel", c, channel, index))
        parts.append(CouponPart(f"c{c:g} bar", c, bar, index))
    return parts


def write_coupon(out_dir: Path | str, clearances: tuple[float, ...] = DEFAULT_CLEARANCES,
                 pitch: float = DEFAULT_PITCH, plate: tuple[float, float] = DEFAULT_PLATE,
                 margin: float = DEFAULT_MARGIN) -> list[Path]:
    """Write ``coupon.stl`` and ``coupon.3mf`` into ``out_dir``; return their paths.

    Raises :class:`BadInputError` (see :func:`coupon_parts`) and :class:`OutputError` when a file cannot be
    written.
    """
    import numpy as np
    import trimesh

    from ..show.palette import piece_colors_uint8
    from .threemf import write_objects_3mf

    parts = coupon_parts(clearances, pitch, plate, margin)
    out = Path(out_dir)
    colors = piece_colors_uint8(len(clearances))
    stl = out / "coupon.stl"
    try:
        out.mkdir(parents=True, exist_ok=True)
        trimesh.util.concatenate([p.mesh for p in parts]).export(stl, file_type="stl")
    except OSError as err:
        raise OutputError(f"cannot write {stl}: {err.strerror or err}") from err
    objects = [(p.name, np.asarray(p.mesh.vertices, dtype=np.float64), np.asarray(p.mesh.faces, dtype=np.int64),
                colors[p.color_index]) for p in parts]
    labels = ", ".join(f"{c:g}" for c in clearances)
    threemf = write_objects_3mf(objects, out / "coupon.3mf",
                                f"Interlock clearance coupon: pitch {pitch:g} mm, clearances {labels} mm")
    return [stl, threemf]


# ------------------------------------------------------------------------------------------------
# The ``interlock coupon`` subcommand (cli.py only registers it)

HELP = "write a clearance test coupon (STL + 3MF) to find the --clearance your printer needs"
DESCRIPTION = ("Write coupon.stl and coupon.3mf: the puzzle's sliding joint (a bar in a U channel) once per "
               "clearance, each part labelled with its clearance in hundredths of a mm (05 = 0.05 mm).")
EPILOG = ("example:\n  interlock coupon --pitch 6 --clearances 0.05,0.1,0.15,0.2,0.25,0.3 --out outputs/coupon\n\n"
          "  Print coupon.3mf, push each bar into the channel with the same number; give the smallest clearance\n"
          "  whose bar slides freely to `interlock make --clearance`. Use the pitch of the puzzle you will print.")


def _clearance_list(text: str) -> tuple[float, ...]:
    import argparse

    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma list of millimetres, e.g. 0.05,0.1,0.15") \
            from None


def add_arguments(parser, plate_type) -> None:
    """Add the coupon options to an argparse ``parser``; ``plate_type`` parses ``WxD``."""
    parser.add_argument("--pitch", type=float, default=DEFAULT_PITCH,
                        help=f"cell size of the joint in mm (default {DEFAULT_PITCH:g}; use your puzzle's pitch)")
    parser.add_argument("--clearances", type=_clearance_list, default=DEFAULT_CLEARANCES,
                        help="comma list of clearances per face in mm (default "
                             + ",".join(f"{c:g}" for c in DEFAULT_CLEARANCES) + ")")
    parser.add_argument("--plate", type=plate_type, default=DEFAULT_PLATE, help="print plate WxD in mm (default "
                        f"{DEFAULT_PLATE[0]:g}x{DEFAULT_PLATE[1]:g})")
    parser.add_argument("--plate-margin", type=float, default=DEFAULT_MARGIN, metavar="MM",
                        help=f"free border kept on every side of the plate (default {DEFAULT_MARGIN:g})")
    parser.add_argument("--out", "-o", type=Path, default=Path("outputs/coupon"),
                        help="output folder (default outputs/coupon)")
    parser.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors")


def run(args) -> int:
    """Run ``interlock coupon`` from parsed arguments; returns the exit status (errors raise)."""
    paths = write_coupon(args.out, tuple(args.clearances), args.pitch, tuple(args.plate), args.plate_margin)
    if not args.quiet:
        labels = ", ".join(f"{label_text(c)} = {c:g} mm" for c in args.clearances)
        print(f"coupon: pitch {args.pitch:g} mm, labels {labels}")
        print("wrote: " + ", ".join(str(p) for p in paths))
    return 0
