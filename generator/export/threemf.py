"""Print plates as 3MF files: one named, coloured object per piece, laid out by :mod:`interlock.solids.plate`.

The 3MF package is written directly (core specification, 2015/02 namespace) rather than through a scene
exporter so that the bytes are deterministic (fixed zip timestamps, fixed attribute order, no UUIDs) and the
object names are exactly ``piece-01 (key)``, ``piece-02``, ... Vertices are written already transformed onto
the plate, so every slicer sees the same arrangement whatever it does with build-item transforms.
"""

from __future__ import annotations

import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from ..errors import OutputError
from ..puzzle import piece_label
from ..show.palette import piece_colors_uint8, rgb_uint8
from ..solids.plate import PlateLayout

__all__ = ["write_plate_3mf", "write_objects_3mf", "plate_paths"]

_CONTENT_TYPES = (
    '<?xml version="1.0" encoding="UTF-8"?>\n'
    '<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">\n'
    ' <Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>\n'
    ' <Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>\n'
    "</Types>\n"
)
_RELS = (
    '<?xml version="1.0" encoding="UTF-8"?>\n'
    '<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">\n'
    ' <Relationship Target="/3D/3dmodel.model" Id="rel0" '
    'Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>\n'
    "</Relationships>\n"
)
#: Fixed timestamp for every zip entry (the earliest a zip can hold) so equal inputs give equal bytes.
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def plate_paths(path: Path | str, plate_count: int) -> list[Path]:
    """``plate-1.3mf``, ``plate-2.3mf``, ... for ``plate_count`` plates, named after ``path`` (``plate.3mf``).

    Every plate is numbered, also the only one, so the names do not change with the plate count. (PrusaSlicer
    has one bed per project, so each plate is its own file.)
    """
    path = Path(path)
    return [path.with_name(f"{path.stem}-{i + 1}{path.suffix}") for i in range(plate_count)]


def _fmt(value: float) -> str:
    text = f"{value:.9g}"
    return "0" if text == "-0" else text


def _model_xml(objects: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]], title: str) -> str:
    """The 3dmodel.model document for (name, vertices, faces, rgb) objects."""
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<model unit="millimeter" xml:lang="en-US" '
        'xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">',
        f' <metadata name="Title">{escape(title)}</metadata>',
        " <resources>",
        '  <basematerials id="1">',
    ]
    for name, _, _, rgb in objects:
        color = "#{:02X}{:02X}{:02X}FF".format(*(int(c) for c in rgb))
        lines.append(f"   <base name={quoteattr(name)} displaycolor=\"{color}\"/>")
    lines.append("  </basematerials>")
    for index, (name, vertices, faces, _) in enumerate(objects):
        lines.append(f'  <object id="{index + 2}" type="model" name={quoteattr(name)} pid="1" pindex="{index}">')
        lines.append("   <mesh>")
        lines.append("    <vertices>")
        lines.extend(f'     <vertex x="{_fmt(x)}" y="{_fmt(y)}" z="{_fmt(z)}"/>' for x, y, z in vertices)
        lines.append("    </vertices>")
        lines.append("    <triangles>")
        lines.extend(f'     <triangle v1="{a}" v2="{b}" v3="{c}"/>' for a, b, c in faces)
        lines.append("    </triangles>")
        lines.append("   </mesh>")
        lines.append("  </object>")
    lines.append(" </resources>")
    lines.append(" <build>")
    lines.extend(f'  <item objectid="{index + 2}"/>' for index in range(len(objects)))
    lines.append(" </build>")
    lines.append("</model>")
    return "\n".join(lines) + "\n"


def _write_zip(path: Path, members: list[tuple[str, str]]) -> None:
    with zipfile.ZipFile(path, "w") as archive:
        for name, text in members:
            info = zipfile.ZipInfo(name, date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, text.encode("utf-8"))


def write_objects_3mf(objects: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]], path: Path | str,
                      title: str) -> Path:
    """Write one 3MF of ``(name, vertices (n, 3) mm, faces (m, 3), rgb uint8 (3,))`` objects, as placed.

    Raises :class:`OutputError` when the file cannot be written.
    """
    out = Path(path)
    members = [
        ("[Content_Types].xml", _CONTENT_TYPES),
        ("_rels/.rels", _RELS),
        ("3D/3dmodel.model", _model_xml(objects, title)),
    ]
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        _write_zip(out, members)
    except OSError as err:
        raise OutputError(f"cannot write {out}: {err.strerror or err}") from err
    return out


def write_plate_3mf(meshes: Mapping[int, object], layout: PlateLayout, path: Path | str,
                    colors: Sequence[tuple[float, float, float]] | None = None) -> list[Path]:
    """Write one 3MF per plate (``plate-1.3mf``, ``plate-2.3mf``, ... beside ``path``) and return the paths.

    ``meshes`` maps piece id -> watertight trimesh in model coordinates (the frame the layout was computed
    in); every piece of the layout must have a mesh. ``colors[n - 1]`` is piece ``n``'s RGB in 0..1 (e.g.
    :func:`interlock.show.palette.puzzle_colors`; default: the palette in piece order).
    """
    count = max(meshes, default=0)
    colors = piece_colors_uint8(count) if colors is None else rgb_uint8(colors)
    paths = plate_paths(path, layout.plate_count)
    written = []
    for plate_index, out in enumerate(paths):
        objects = []
        for placement in layout.on_plate(plate_index):
            mesh = meshes[placement.piece]
            vertices = np.asarray(mesh.vertices, dtype=np.float64)
            moved = vertices @ placement.transform[:3, :3].T + placement.transform[:3, 3]
            objects.append((piece_label(placement.piece, count), moved, np.asarray(mesh.faces, dtype=np.int64),
                            colors[placement.piece - 1]))
        title = f"Interlock puzzle, plate {plate_index + 1} of {layout.plate_count}"
        written.append(write_objects_3mf(objects, out, title))
    return written
