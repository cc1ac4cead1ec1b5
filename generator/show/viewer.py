"""``viewer.html``: the puzzle in 3D in any browser, from disk, with no network and no server.

One self-contained file: three.js r147 and its OrbitControls (vendored, minified, MIT; see
``assets/README.md``) and the viewer script are inlined, and every piece's geometry is embedded as
base64 little-endian float32 vertices and uint32 triangle indices. It offers orbit / zoom / pan,
an explode slider (pieces move along their removal directions, as in ``exploded.png``; the camera
refits so every piece stays in the frame), back / play / next buttons that play the disassembly (as in
``disassembly.gif``), click-to-inspect (number, voxels, direction), a checkbox per piece, the piece
numbers in the scene (each pinned to a point inside its piece, faded when another piece is in front)
and an x/y/z axis triad of the puzzle frame (z up) that turns with the camera. The output is
byte-deterministic.
"""

from __future__ import annotations

import base64
import html
import json
import webbrowser
from collections.abc import Mapping
from importlib import resources
from pathlib import Path

import numpy as np
import trimesh

from ..errors import BadInputError, OutputError
from ..puzzle import Puzzle, direction_vector
from .palette import PieceColors, puzzle_colors, rgb_to_hex
from .render import VIEW_DIRECTION, explode_offsets, slide_distances

_STYLE = """
html, body { margin: 0; height: 100%; font: 14px/1.35 system-ui, sans-serif; color: #222; overflow: hidden; }
#view { position: absolute; top: 0; bottom: 0; left: 272px; width: calc(100% - 272px); height: 100%; display: block; }
#panel { position: absolute; top: 0; bottom: 0; left: 0; width: 247px; padding: 10px 12px; background: #f7f7f9;
         border-right: 1px solid #ccc; overflow: auto; }
#panel h1 { font-size: 15px; margin: 0 0 6px; }
#panel .row { margin: 8px 0; }
#panel button { font: inherit; padding: 2px 8px; margin: 2px 0; }
#explode { width: 100%; }
#info { min-height: 2.7em; padding: 4px 6px; background: #fff; border: 1px solid #ddd; border-radius: 4px; }
#pieces label { display: inline-block; width: 78px; white-space: nowrap; }
.swatch { display: inline-block; width: 11px; height: 11px; margin: 0 3px; border: 1px solid #333;
          vertical-align: -1px; }
#help { color: #666; font-size: 12px; }
#labels, #axes-labels { position: absolute; top: 0; bottom: 0; left: 272px; width: calc(100% - 272px);
                        pointer-events: none; overflow: hidden; }
.piece-label { position: absolute; display: none; transform: translate(-50%, -50%); padding: 0 4px;
               font: bold 12px/16px system-ui, sans-serif; background: #fff; border: 2px solid #333;
               border-radius: 5px; white-space: nowrap; }
.piece-label.behind { opacity: 0.35; }
.axis-label { position: absolute; transform: translate(-50%, -50%); font: bold 13px system-ui, sans-serif; }
"""


def _asset(name: str) -> str:
    return resources.files("interlock.resources").joinpath("assets", name).read_text(encoding="utf-8")


def _b64(array: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(array, dtype=dtype).tobytes()).decode("ascii")


def _script(text: str) -> str:
    if "</script" in text.lower():
        raise ValueError("inline script contains </script")
    return f"<script>{text}</script>\n"


def label_anchor(puzzle: Puzzle, piece: int, mesh: trimesh.Trimesh) -> np.ndarray:
    """Where the viewer pins a piece's number (model coordinates): the centre of the piece's cell nearest
    the centre of its cells (so it lies inside the piece, also for a hollow or bent piece); the middle of
    the mesh's box for a piece without cells."""
    cells = puzzle.piece_voxels(piece)
    if not len(cells):
        return np.asarray(mesh.bounds, dtype=float).mean(axis=0)
    middle = cells.mean(axis=0)
    nearest = cells[int(np.argmin(((cells - middle) ** 2).sum(axis=1)))]
    return np.asarray(puzzle.origin, dtype=float) + puzzle.pitch * (nearest + 0.5)


def viewer_data(meshes: Mapping[int, trimesh.Trimesh], puzzle: Puzzle, colors: PieceColors | None = None) -> dict:
    """Everything the page needs, as plain JSON-able values (geometry as base64). ``colors[n - 1]`` is piece
    ``n``'s RGB (default: :func:`interlock.show.palette.puzzle_colors`)."""
    ids = sorted(int(p) for p in meshes)
    if colors is None:
        colors = puzzle_colors(puzzle.labels, puzzle.key)
    counts = np.bincount(puzzle.labels.ravel(), minlength=max(ids) + 1)
    bounds = {pid: np.asarray(meshes[pid].bounds, dtype=float) for pid in ids}
    explode = explode_offsets(bounds, puzzle)
    travel = slide_distances(bounds, puzzle)
    everything = np.vstack(list(bounds.values()))
    lo, hi = everything.min(axis=0), everything.max(axis=0)
    pieces = []
    for pid in ids:
        mesh = meshes[pid].copy()
        mesh.merge_vertices()
        direction = puzzle.direction_of(pid)
        slide = direction_vector(direction) * travel[pid] if direction else np.zeros(3)
        pieces.append({
            "id": pid,
            "voxels": int(counts[pid]),
            "volume": round(float(abs(mesh.volume)), 1),
            "direction": direction,
            "color": rgb_to_hex(colors[pid - 1]),
            "explode": [round(float(v), 4) for v in explode[pid]],
            "slide": [round(float(v), 4) for v in slide],
            "anchor": [round(float(v), 4) for v in label_anchor(puzzle, pid, mesh)],
            "positions": _b64(mesh.vertices, "<f4"),
            "index": _b64(mesh.faces, "<u4"),
        })
    steps = [{"piece": s.piece, "direction": s.direction} for s in puzzle.disassembly if s.piece in bounds]
    return {
        "key": puzzle.key,
        "pieces": pieces,
        "steps": steps,
        "center": [round(float(v), 4) for v in (lo + hi) / 2],
        "size": round(float(np.max(hi - lo)), 4),
        "radius": round(float(np.linalg.norm(hi - lo)) / 2, 4),
        "view": [round(float(v), 6) for v in VIEW_DIRECTION],
    }


def viewer_html(meshes: Mapping[int, trimesh.Trimesh], puzzle: Puzzle, title: str = "Interlock puzzle",
                colors: PieceColors | None = None) -> str:
    """The page as text (see :func:`write_viewer`)."""
    data = json.dumps(viewer_data(meshes, puzzle, colors), separators=(",", ":"), sort_keys=True).replace("</", "<\\/")
    heading = html.escape(f"{title}: {len(meshes)} pieces")
    body = f"""<canvas id="view"></canvas>
<div id="labels"></div>
<div id="axes-labels"></div>
<div id="panel">
  <h1>{heading}</h1>
  <div class="row">Explode <input id="explode" type="range" min="0" max="1000" value="0"></div>
  <div class="row"><button id="back">&#9664; back</button> <button id="play">&#9654; play</button>
    <button id="next">next &#9654;</button> <button id="home" title="reset the camera">home</button></div>
  <div class="row" id="stepinfo"></div>
  <div class="row" id="info"></div>
  <div class="row"><label><input id="numbers" type="checkbox" checked> piece numbers</label></div>
  <div class="row" id="pieces"></div>
  <div class="row" id="help">Drag to orbit, right-drag or shift-drag to pan, wheel to zoom; click a piece.</div>
</div>
"""
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        f"<title>{heading}</title>\n<link rel=\"icon\" href=\"data:,\">\n<style>{_STYLE}</style>\n</head>\n<body>\n"
        + body
        + f'<script type="application/json" id="puzzle-data">{data}</script>\n'
        + _script(_asset("three.min.js"))
        + _script(_asset("OrbitControls.min.js"))
        + _script(_asset("viewer.js"))
        + "</body>\n</html>\n"
    )


def write_viewer(meshes: Mapping[int, trimesh.Trimesh], puzzle: Puzzle, path: Path,
                 colors: PieceColors | None = None) -> Path:
    """Write the self-contained ``viewer.html`` to ``path`` (a file, or a folder to put it in); ``colors`` as in
    :func:`viewer_data`."""
    path = Path(path)
    if path.is_dir():
        path = path / "viewer.html"
    from ..safe_paths import replace_file

    try:
        replace_file(path, viewer_html(meshes, puzzle, colors=colors))  # a link at the name is replaced, never written through
    except OSError as err:
        raise OutputError(f"cannot write {path}: {err.strerror or err}") from err
    return path


def _gui_browser() -> webbrowser.BaseBrowser | None:
    """The default browser when it is a graphical one; console browsers cannot show WebGL."""
    try:
        browser = webbrowser.get()
    except webbrowser.Error:
        return None
    if isinstance(browser, webbrowser.GenericBrowser) and not isinstance(browser, webbrowser.BackgroundBrowser):
        return None
    return browser


def open_viewer(path: Path) -> str:
    """``interlock view DIR``: open ``viewer.html`` in the default browser.

    ``path`` is the page or the output folder; a folder without a page but with ``puzzle.json``
    gets one first. Returns the line to show: where the page was opened, or its ``file://`` address
    to open by hand when there is no graphical browser.
    """
    path = Path(path)
    if path.is_dir():
        from ..safe_paths import LeavesFolderError, inside

        folder, page = path, path / "viewer.html"
        try:
            usable = page.is_file() and inside(folder, "viewer.html") is not None
        except LeavesFolderError:
            usable = False  # a link out of the folder: never opened, replaced by a fresh page
        if not usable and (folder / "puzzle.json").is_file():
            from .render import load_directory

            meshes, puzzle, _ = load_directory(folder)
            write_viewer(meshes, puzzle, page)
    else:
        page = path
    if not page.is_file():
        raise BadInputError(f"{page} does not exist; run `interlock make` first")
    uri = page.resolve().as_uri()
    browser = _gui_browser()
    if browser is not None and browser.open(uri):
        return f"opened {uri}"
    return f"no graphical browser here: open {uri}"
