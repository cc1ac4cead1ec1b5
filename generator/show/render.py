"""Pictures of a puzzle: assembled, exploded, one tile per piece, the disassembly, the input.

Tool: pyvista (VTK) off-screen. VTK's wheels pick an EGL context at run time, and Debian's Mesa
(``libegl-mesa0``, llvmpipe, in the base image) gives it a software OpenGL with no GPU and no X
server; on Linux without ``DISPLAY`` we ask for EGL directly (``VTK_DEFAULT_OPENGL_WINDOW``) rather
than let VTK try X first. Measured here (2 shared, busy cores): a 480x360 frame of
a 10-piece, 4,200-triangle puzzle with VTK's SSAA takes about 0.11 s of CPU, where matplotlib's
mplot3d (not a project dependency; it also sorts whole faces by depth, so interlocking pieces draw
wrongly) needs seconds. Two renders of the same scene gave identical pixels, so the pictures are
reproducible: fixed image sizes, a fixed parallel-projection camera fitted to the geometry, fixed
lights, no randomness. Captions and labels are drawn afterwards with Pillow's bundled font.

Geometry is added to the scene once per picture set; frames only move actors (``actor.position``)
and toggle their visibility, which keeps the disassembly GIF cheap.

Layout rules (shared with the viewer, see :func:`explode_offsets`): each piece slides along its
removal direction; the last piece never moves.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image, ImageDraw, ImageFont

from .palette import KEY_MARK, NEUTRAL, piece_colors
from ..puzzle import DisassemblyStep, Puzzle, VoxelGrid, direction_vector

#: Where the camera looks from (towards the model centre): front-right, above; +z is up.
VIEW_DIRECTION = np.array([1.0, -1.6, 1.1]) / np.linalg.norm([1.0, -1.6, 1.1])
STILL_SIZE = (960, 720)
TILE_SIZE = (320, 280)
GIF_SIZE = (480, 360)
#: Disassembly GIF timing: frames per slide, frames held after each slide, ms per frame.
GIF_SLIDE_FRAMES = 6
GIF_HOLD_FRAMES = 2
GIF_FRAME_MS = 90
BACKGROUND = (1.0, 1.0, 1.0)
EDGE_COLOR = (0.12, 0.12, 0.14)
EDGE_ANGLE_DEG = 30.0
#: Line widths at VTK's supersampled (SSAA) resolution; about half that on screen.
EDGE_LINE_WIDTH = 2.6
KEY_LINE_WIDTH = 6.0
#: Camera lights: (position in camera coordinates, intensity).
LIGHTS = (((-0.6, 1.0, 1.4), 0.92), ((1.0, -0.3, 0.6), 0.42), ((0.0, 0.0, 1.0), 0.25))

Progress = Callable[[str, int, int], None]


def _pyvista():
    """Import pyvista lazily (it costs about a second), asking VTK for EGL on headless Linux."""
    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    pv.OFF_SCREEN = True
    return pv


# --------------------------------------------------------------------------------------------
# Layout: pure numpy, shared with the viewer


def _bbox_clear_distance(box: np.ndarray, direction: np.ndarray, obstacles: list[np.ndarray], gap: float) -> float:
    """How far ``box`` ((2, 3) min/max) must slide along the unit axis ``direction`` to pass every
    obstacle box that overlaps it across the slide and reaches ahead of it, plus ``gap``."""
    axis = int(np.flatnonzero(direction)[0])
    sign = float(direction[axis])
    others = [a for a in range(3) if a != axis]
    eps = 1e-9
    distance = 0.0
    for ob in obstacles:
        if any(ob[0, a] >= box[1, a] - eps or ob[1, a] <= box[0, a] + eps for a in others):
            continue
        need = ob[1, axis] - box[0, axis] if sign > 0 else box[1, axis] - ob[0, axis]
        distance = max(distance, need)
    return distance + gap


def _order(puzzle: Puzzle) -> list[DisassemblyStep]:
    return list(puzzle.disassembly)


def explode_offsets(bounds: Mapping[int, np.ndarray], puzzle: Puzzle,
                    gap_fraction: float = 0.12) -> dict[int, np.ndarray]:
    """Translation of each piece in the exploded view.

    In removal order, each piece slides along its direction just far enough that its bounding box
    clears the pieces still in place and those already moved, plus a gap; the last piece stays.
    So no two exploded boxes overlap and every piece can be seen. ``bounds`` maps piece id to its
    (2, 3) bounding box in the assembly.
    """
    size = float(np.max(np.ptp(np.vstack(list(bounds.values())), axis=0)))
    gap = gap_fraction * size
    offsets = {pid: np.zeros(3) for pid in bounds}
    moved: list[int] = []
    removed = set()
    for step in _order(puzzle):
        removed.add(step.piece)
        d = direction_vector(step.direction).astype(float)
        obstacles = [bounds[p] for p in bounds if p not in removed]
        obstacles += [bounds[p] + offsets[p] for p in moved]
        offsets[step.piece] = d * _bbox_clear_distance(bounds[step.piece], d, obstacles, gap)
        moved.append(step.piece)
    return offsets


def slide_distances(bounds: Mapping[int, np.ndarray], puzzle: Puzzle, gap_fraction: float = 0.12) -> dict[int, float]:
    """How far each removed piece travels in the disassembly animation: until its box clears its
    own place and the pieces still in place (removed pieces leave the scene), plus a gap."""
    size = float(np.max(np.ptp(np.vstack(list(bounds.values())), axis=0)))
    gap = gap_fraction * size
    removed: set[int] = set()
    out = {}
    for step in _order(puzzle):
        removed.add(step.piece)
        d = direction_vector(step.direction).astype(float)
        obstacles = [bounds[p] for p in bounds if p not in removed] + [bounds[step.piece]]
        out[step.piece] = _bbox_clear_distance(bounds[step.piece], d, obstacles, gap)
    return out


# --------------------------------------------------------------------------------------------
# Scene


@dataclass
class _Piece:
    pid: int
    mesh: trimesh.Trimesh
    color: tuple[float, float, float]
    voxels: int
    direction: str | None

    @property
    def bounds(self) -> np.ndarray:
        return np.asarray(self.mesh.bounds, dtype=float)


def _polydata(mesh: trimesh.Trimesh):
    pv = _pyvista()
    faces = np.hstack([np.full((len(mesh.faces), 1), 3), mesh.faces]).astype(np.int64).ravel()
    return pv.PolyData(np.asarray(mesh.vertices, dtype=float), faces)


def _feature_edges(mesh: trimesh.Trimesh, angle_deg: float = EDGE_ANGLE_DEG):
    """Sharp edges (dihedral angle above ``angle_deg``) as line segments: the voxel outlines,
    without the triangulation's diagonals."""
    pv = _pyvista()
    merged = mesh.copy()
    merged.merge_vertices()  # STL readers give three vertices per face: no adjacency without this
    sharp = merged.face_adjacency_edges[merged.face_adjacency_angles > np.radians(angle_deg)]
    if len(sharp) == 0:
        return None
    lines = np.hstack([np.full((len(sharp), 1), 2), sharp]).astype(np.int64).ravel()
    return pv.PolyData(np.asarray(merged.vertices, dtype=float), lines=lines)


def _camera_frame(view_direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(towards-camera, right, up) unit vectors for a z-up camera looking along -view_direction."""
    back = view_direction / np.linalg.norm(view_direction)
    right = np.cross((0.0, 0.0, 1.0), back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    return back, right, up


def _corners(bounds: np.ndarray) -> np.ndarray:
    lo, hi = bounds
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


class _Scene:
    """One off-screen VTK window with every piece (and its edges) added once."""

    def __init__(self, size: tuple[int, int], pieces: list[_Piece], key: int | None = None):
        pv = _pyvista()
        self.size = size
        self.plotter = pv.Plotter(off_screen=True, window_size=list(size), lighting="none")
        self.plotter.set_background(BACKGROUND)
        self.plotter.enable_anti_aliasing("ssaa")
        # Key light above-left, fill light right, a weak headlight; white, so hues stay true. Measured
        # on a white cube: top face ~240, left ~190, right ~170 (no channel clips).
        for position, intensity in LIGHTS:
            self.plotter.add_light(pv.Light(position=position, focal_point=(0, 0, 0), light_type="camera light",
                                            intensity=intensity))
        self.actors: dict[int, list] = {}
        for piece in pieces:
            actors = [self.plotter.add_mesh(_polydata(piece.mesh), color=piece.color, ambient=0.28, diffuse=0.72,
                                            specular=0.0, smooth_shading=False, reset_camera=False)]
            edges = _feature_edges(piece.mesh)
            if edges is not None:
                is_key = piece.pid == key
                actors.append(self.plotter.add_mesh(edges, color=KEY_MARK if is_key else EDGE_COLOR,
                                                    line_width=KEY_LINE_WIDTH if is_key else EDGE_LINE_WIDTH,
                                                    reset_camera=False))
            for actor in actors:
                actor.mapper.SetResolveCoincidentTopologyToPolygonOffset()
            self.actors[piece.pid] = actors
        self.extra: list = []
        self.back, self.right, self.up = _camera_frame(VIEW_DIRECTION)
        self.focal = np.zeros(3)
        self.scale = 1.0

    def add(self, dataset, **kwargs):
        actor = self.plotter.add_mesh(dataset, reset_camera=False, **kwargs)
        self.extra.append(actor)
        return actor

    def clear_extra(self) -> None:
        for actor in self.extra:
            self.plotter.remove_actor(actor, render=False)
        self.extra = []

    def set_state(self, offsets: Mapping[int, np.ndarray] | None = None, visible: set[int] | None = None) -> None:
        for pid, actors in self.actors.items():
            offset = (0.0, 0.0, 0.0) if offsets is None else tuple(float(v) for v in offsets.get(pid, (0, 0, 0)))
            for actor in actors:
                actor.position = offset
                actor.visibility = visible is None or pid in visible

    def needed_scale(self, points: np.ndarray, margin: float = 0.08) -> float:
        """The parallel scale (half the view height, mm) that frames ``points`` with ``margin``."""
        x, y = points @ self.right, points @ self.up
        aspect = self.size[0] / self.size[1]
        half_h = max(float(np.ptp(y)) / 2, float(np.ptp(x)) / 2 / aspect, 1e-6)
        return half_h / (1.0 - 2 * margin)

    def fit(self, points: np.ndarray, margin: float = 0.08, scale: float | None = None) -> None:
        """Parallel camera along VIEW_DIRECTION centred on the (n, 3) ``points`` and framing them
        (or at the given ``scale``, so several pictures share one)."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        center = points.mean(axis=0)
        x, y = (points - center) @ self.right, (points - center) @ self.up
        self.focal = center + self.right * (x.max() + x.min()) / 2 + self.up * (y.max() + y.min()) / 2
        self.scale = self.needed_scale(points, margin) if scale is None else scale
        distance = 4.0 * float(np.ptp(points, axis=0).max()) + 1.0
        camera = self.plotter.camera
        camera.parallel_projection = True
        camera.position = tuple(self.focal + self.back * distance)
        camera.focal_point = tuple(self.focal)
        camera.up = tuple(self.up)
        camera.parallel_scale = self.scale
        self.plotter.renderer.ResetCameraClippingRange()

    def project(self, point: np.ndarray) -> tuple[float, float]:
        """Pixel coordinates (x right, y down) of a world point under the current camera."""
        w, h = self.size
        rel = np.asarray(point, dtype=float) - self.focal
        px = h / 2 / self.scale
        return w / 2 + float(rel @ self.right) * px, h / 2 - float(rel @ self.up) * px

    def shot(self) -> Image.Image:
        self.plotter.renderer.ResetCameraClippingRange()
        self.plotter.render()
        return Image.fromarray(self.plotter.screenshot(return_img=True)[:, :, :3])

    def close(self) -> None:
        self.plotter.close()


# --------------------------------------------------------------------------------------------
# 2D overlays


def _font(size: int) -> ImageFont.FreeTypeFont:
    return ImageFont.load_default(size=size)


def _caption(image: Image.Image, text: str, size: int = 18, where: str = "top") -> Image.Image:
    draw = ImageDraw.Draw(image)
    font = _font(size)
    y = 8 if where == "top" else image.height - size - 12
    draw.text((10, y), text, fill=(20, 20, 20), font=font)
    return image


def _label(draw: ImageDraw.ImageDraw, xy: tuple[float, float], text: str, color, size: int = 16) -> None:
    font = _font(size)
    draw.text(xy, text, font=font, anchor="mm", fill=(15, 15, 15))
    left, top, right, bottom = draw.textbbox(xy, text, font=font, anchor="mm")
    rgb = tuple(int(round(c * 255)) for c in color)
    draw.rounded_rectangle((left - 5, top - 4, right + 5, bottom + 4), radius=5, fill=(255, 255, 255),
                           outline=rgb, width=3)
    draw.text(xy, text, font=font, anchor="mm", fill=(15, 15, 15))


def _legend(image: Image.Image, pieces: list[_Piece], key: int) -> Image.Image:
    """Append a column of colour swatches with piece numbers at the right of ``image``."""
    font = _font(15)
    row = 22
    rows_per_col = max(1, (image.height - 40) // row)
    cols = -(-len(pieces) // rows_per_col)
    col_w = 96
    out = Image.new("RGB", (image.width + cols * col_w + 10, image.height), (255, 255, 255))
    out.paste(image, (0, 0))
    draw = ImageDraw.Draw(out)
    for n, piece in enumerate(pieces):
        x = image.width + (n // rows_per_col) * col_w
        y = 30 + (n % rows_per_col) * row
        rgb = tuple(int(round(c * 255)) for c in piece.color)
        draw.rectangle((x, y, x + 16, y + 16), fill=rgb, outline=(30, 30, 30), width=2 if piece.pid == key else 1)
        draw.text((x + 22, y), f"{piece.pid}{' key' if piece.pid == key else ''}", fill=(20, 20, 20), font=font)
    return out


def _grid_sheet(tiles: list[Image.Image], columns: int) -> Image.Image:
    columns = max(1, min(columns, len(tiles)))
    rows = -(-len(tiles) // columns)
    w, h = tiles[0].size
    sheet = Image.new("RGB", (columns * w, rows * h), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for n, tile in enumerate(tiles):
        x, y = (n % columns) * w, (n // columns) * h
        sheet.paste(tile, (x, y))
        draw.rectangle((x, y, x + w - 1, y + h - 1), outline=(205, 205, 210))
    return sheet


def _save_png(image: Image.Image, path: Path) -> Path:
    image.save(path, format="PNG", optimize=False)
    return path


# --------------------------------------------------------------------------------------------
# Pictures


def _pieces(meshes: Mapping[int, trimesh.Trimesh], puzzle: Puzzle) -> list[_Piece]:
    ids = sorted(int(p) for p in meshes)
    colors = piece_colors(max(ids + [puzzle.piece_count]))
    counts = np.bincount(puzzle.labels.ravel(), minlength=max(ids) + 1)
    return [_Piece(pid, meshes[pid], colors[pid - 1], int(counts[pid]), puzzle.direction_of(pid)) for pid in ids]


def _points(pieces: list[_Piece], offsets: Mapping[int, np.ndarray] | None = None,
            only: set[int] | None = None) -> np.ndarray:
    """All vertices of the chosen pieces, moved by their offsets: what the camera must frame."""
    offsets = offsets or {}
    return np.vstack([np.asarray(p.mesh.vertices, dtype=float) + offsets.get(p.pid, 0.0)
                      for p in pieces if only is None or p.pid in only])


def _top_point(mesh: trimesh.Trimesh, back: np.ndarray) -> np.ndarray:
    """The vertex of ``mesh`` nearest the camera: a label there is rarely hidden."""
    vertices = np.asarray(mesh.vertices)
    return vertices[int(np.argmax(vertices @ back))]


def render_assembled(scene: _Scene, pieces: list[_Piece], key: int, path: Path) -> Path:
    """The whole puzzle, each piece in its colour, the key outlined and labelled, and a legend."""
    scene.set_state()
    scene.fit(_points(pieces))
    image = scene.shot()
    draw = ImageDraw.Draw(image)
    by_id = {p.pid: p for p in pieces}
    if key in by_id:
        _label(draw, scene.project(_top_point(by_id[key].mesh, scene.back)), f"{key} key", by_id[key].color)
    _caption(image, f"Assembled: {len(pieces)} pieces")
    return _save_png(_legend(image, pieces, key), path)


def render_exploded(scene: _Scene, pieces: list[_Piece], puzzle: Puzzle, path: Path) -> Path:
    """Every piece moved out along its removal direction (see :func:`explode_offsets`), numbered."""
    bounds = {p.pid: p.bounds for p in pieces}
    offsets = explode_offsets(bounds, puzzle)
    scene.set_state(offsets)
    scene.fit(_points(pieces, offsets), margin=0.06)
    image = scene.shot()
    draw = ImageDraw.Draw(image)
    for piece in pieces:
        center = (piece.bounds[0] + piece.bounds[1]) / 2 + offsets[piece.pid]
        _label(draw, scene.project(center), str(piece.pid), piece.color, size=15)
    _caption(image, "Exploded along the removal directions (the last piece stays)")
    return _save_png(_legend(image, pieces, puzzle.key), path)


def _arrow(bounds: np.ndarray, direction: str, length: float):
    """An arrow leaving the box ``bounds`` through the middle of its face towards ``direction``."""
    pv = _pyvista()
    d = direction_vector(direction).astype(float)
    axis = int(np.flatnonzero(d)[0])
    start = (bounds[0] + bounds[1]) / 2
    start[axis] = bounds[1, axis] if d[axis] > 0 else bounds[0, axis]
    start = start + d * 0.08 * length
    return pv.Arrow(start=start, direction=d, scale=length, tip_length=0.35, tip_radius=0.12, shaft_radius=0.04)


def render_pieces(pieces: list[_Piece], key: int, path: Path, columns: int = 5) -> Path:
    """Contact sheet: every piece alone at one common scale, with its removal arrow and a caption
    (number, voxel count, direction)."""
    size = max(float(np.max(np.ptp(p.bounds, axis=0))) for p in pieces)
    arrows = {p.pid: _arrow(p.bounds, p.direction, 0.45 * size) if p.direction else None for p in pieces}
    frames = {p.pid: _points([p]) if arrows[p.pid] is None else np.vstack([_points([p]), arrows[p.pid].points])
              for p in pieces}
    tiles = []
    scale = None
    for piece in pieces:
        scene = _Scene(TILE_SIZE, [piece], key=key)
        try:
            if scale is None:
                scale = max(scene.needed_scale(points, margin=0.1) for points in frames.values())
            if arrows[piece.pid] is not None:
                scene.add(arrows[piece.pid], color=(0.2, 0.2, 0.22), ambient=0.4, diffuse=0.6)
            scene.fit(frames[piece.pid], scale=scale)
            image = scene.shot()
        finally:
            scene.close()
        label = f"{piece.pid}{' key' if piece.pid == key else ''}  {piece.voxels} vox  " + \
                (f"slides {piece.direction}" if piece.direction else "stays")
        canvas = Image.new("RGB", (TILE_SIZE[0], TILE_SIZE[1] + 30), (255, 255, 255))
        canvas.paste(image, (0, 0))
        draw = ImageDraw.Draw(canvas)
        rgb = tuple(int(round(c * 255)) for c in piece.color)
        draw.rectangle((8, TILE_SIZE[1] + 6, 26, TILE_SIZE[1] + 24), fill=rgb, outline=(30, 30, 30))
        draw.text((34, TILE_SIZE[1] + 6), label, fill=(20, 20, 20), font=_font(16))
        tiles.append(canvas)
    return _save_png(_grid_sheet(tiles, columns), path)


def _ease(t: float) -> float:
    return 0.5 - 0.5 * float(np.cos(np.pi * t))


def _steps(pieces: list[_Piece], puzzle: Puzzle) -> tuple[list[DisassemblyStep], dict[int, np.ndarray]]:
    """The disassembly steps with a mesh, and the full slide of each (direction times distance)."""
    bounds = {p.pid: p.bounds for p in pieces}
    travel = slide_distances(bounds, puzzle)
    steps = [s for s in _order(puzzle) if s.piece in bounds]
    return steps, {s.piece: direction_vector(s.direction) * travel[s.piece] for s in steps}


def _step_text(n: int, total: int, step: DisassemblyStep, key: int) -> str:
    return f"step {n}/{total}: piece {step.piece}{' (key)' if step.piece == key else ''} slides {step.direction}"


def disassembly_frames(pieces: list[_Piece], puzzle: Puzzle, size: tuple[int, int] = GIF_SIZE,
                       slide_frames: int = GIF_SLIDE_FRAMES, hold_frames: int = GIF_HOLD_FRAMES) -> list[Image.Image]:
    """The animation, one fixed camera: the assembly, then in puzzle order each piece slides out
    (eased) until it clears what is left, and leaves the scene."""
    steps, slides = _steps(pieces, puzzle)
    by_id = {p.pid: p for p in pieces}
    frame_points = np.vstack([_points(pieces)] + [_points([by_id[s.piece]], slides) for s in steps])
    scene = _Scene(size, pieces, key=puzzle.key)
    frames: list[Image.Image] = []
    try:
        scene.fit(frame_points, margin=0.05)
        visible = set(by_id)
        scene.set_state(visible=visible)
        frames += [_caption(scene.shot(), f"{len(pieces)} pieces", size=16)] * (hold_frames + 3)
        for n, step in enumerate(steps, start=1):
            text = _step_text(n, len(steps), step, puzzle.key)
            for f in range(1, slide_frames + 1):
                scene.set_state({step.piece: slides[step.piece] * _ease(f / slide_frames)}, visible)
                frames.append(_caption(scene.shot(), text, size=16))
            frames += [frames[-1]] * hold_frames
            visible = visible - {step.piece}
        scene.set_state(visible=visible)
        stays = ", ".join(str(p) for p in sorted(visible))
        frames += [_caption(scene.shot(), f"piece {stays} stays: taken apart", size=16)] * (hold_frames + 5)
    finally:
        scene.close()
    return frames


def gif_palette(colors: list[tuple[float, float, float]]) -> Image.Image:
    """A 256-entry palette image: shades of every piece colour, then greys.

    Lights are white and there is no specular term, so every lit pixel of a piece is its colour
    times one factor; shades of the piece colours therefore cover the frames far better than a
    palette guessed from sample frames, and the same pieces always give the same palette.
    """
    greys = 32
    shades = max(3, min(16, (256 - greys) // max(1, len(colors))))
    entries: list[tuple[int, int, int]] = []
    for color in colors[: (256 - greys) // shades]:
        for n in range(shades):
            level = 0.22 + 0.8 * n / (shades - 1)
            entries.append(tuple(int(round(min(1.0, c * level) * 255)) for c in color))
    entries += [(v, v, v) for v in np.linspace(0, 255, greys).round().astype(int)]
    entries += [(255, 255, 255)] * (256 - len(entries))
    image = Image.new("P", (1, 1))
    image.putpalette([c for entry in entries[:256] for c in entry])
    return image


def write_gif(frames: list[Image.Image], path: Path, colors: list[tuple[float, float, float]],
              frame_ms: int = GIF_FRAME_MS) -> Path:
    """An endlessly looping GIF of ``frames`` on the fixed palette of :func:`gif_palette`."""
    palette = gif_palette(colors)
    indexed = [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    indexed[0].save(path, format="GIF", save_all=True, append_images=indexed[1:], duration=frame_ms, loop=0,
                    optimize=False, disposal=1)
    return path


def render_storyboard(pieces: list[_Piece], puzzle: Puzzle, path: Path, columns: int = 4) -> Path:
    """One tile per disassembly step (the piece at the end of its slide, earlier pieces gone), the
    assembly first and the last piece alone at the end; one scale for every tile."""
    steps, slides = _steps(pieces, puzzle)
    states: list[tuple[str, dict[int, np.ndarray], set[int]]] = []
    visible = {p.pid for p in pieces}
    states.append(("assembled", {}, set(visible)))
    for n, step in enumerate(steps, start=1):
        states.append((f"{n}: piece {step.piece}{' key' if step.piece == puzzle.key else ''} slides {step.direction}",
                       {step.piece: slides[step.piece]}, set(visible)))
        visible = visible - {step.piece}
    if visible:
        states.append((f"piece {', '.join(str(p) for p in sorted(visible))} stays", {}, set(visible)))
    scene = _Scene(TILE_SIZE, pieces, key=puzzle.key)
    tiles = []
    try:
        scale = max(scene.needed_scale(_points(pieces, offsets, shown), margin=0.1) for _, offsets, shown in states)
        for text, offsets, shown in states:
            scene.set_state(offsets, shown)
            scene.fit(_points(pieces, offsets, shown), scale=scale)
            tiles.append(_caption(scene.shot(), text, size=15))
    finally:
        scene.close()
    return _save_png(_grid_sheet(tiles, columns), path)


def _voxel_dataset(filled: np.ndarray, pitch: float, origin: np.ndarray):
    pv = _pyvista()
    image = pv.ImageData(dimensions=np.array(filled.shape) + 1, spacing=(pitch,) * 3, origin=tuple(origin))
    image.cell_data["filled"] = np.asarray(filled, dtype=np.uint8).ravel(order="F")
    return image.threshold(0.5, scalars="filled")


def render_source(source_mesh: trimesh.Trimesh | None, grid: VoxelGrid | None, puzzle: Puzzle, path: Path) -> Path:
    """The input mesh (grey) beside its voxelization, same camera and scale; the voxels alone
    when there is no mesh."""
    filled = grid.filled if grid is not None else puzzle.labels > 0
    pitch = grid.pitch if grid is not None else puzzle.pitch
    origin = np.asarray(grid.origin if grid is not None else puzzle.origin, dtype=float)
    voxels = _voxel_dataset(filled, pitch, origin)
    cells = np.argwhere(filled)
    points = _corners(np.array([origin + pitch * cells.min(axis=0), origin + pitch * (cells.max(axis=0) + 1)]))
    if source_mesh is not None:
        points = np.vstack([points, np.asarray(source_mesh.vertices, dtype=float)])
    size = (STILL_SIZE[0] // 2 + 80, STILL_SIZE[1] - 120)
    panels = []
    if source_mesh is not None:
        scene = _Scene(size, [])
        try:
            scene.add(_polydata(source_mesh), color=NEUTRAL, ambient=0.3, diffuse=0.7, smooth_shading=True)
            scene.fit(points)
            panels.append(_caption(scene.shot(), f"input: {len(source_mesh.faces)} triangles, "
                                                 f"{abs(source_mesh.volume):.0f} mm^3", size=16))
        finally:
            scene.close()
    scene = _Scene(size, [])
    try:
        scene.add(voxels, color=(0.55, 0.68, 0.85), ambient=0.3, diffuse=0.7, show_edges=True,
                  edge_color=EDGE_COLOR, line_width=2.0)
        scene.fit(points)
        nx, ny, nz = filled.shape
        panels.append(_caption(scene.shot(), f"voxels: {int(filled.sum())} ({nx}x{ny}x{nz}, pitch {pitch:g} mm)",
                               size=16))
    finally:
        scene.close()
    sheet = Image.new("RGB", (size[0] * len(panels), size[1]), (255, 255, 255))
    for n, panel in enumerate(panels):
        sheet.paste(panel, (n * size[0], 0))
    return _save_png(sheet, path)


def render_all(meshes: Mapping[int, trimesh.Trimesh], puzzle: Puzzle, out_dir: Path,
               source_mesh: trimesh.Trimesh | None = None, grid: VoxelGrid | None = None,
               progress: Progress | None = None) -> list[Path]:
    """Write every picture into ``out_dir`` and return their paths, in this order:

    ``assembled.png``, ``exploded.png``, ``pieces.png``, ``disassembly.gif``, ``disassembly.png``
    and ``source.png`` (the voxels alone when ``source_mesh`` is None; voxels from the puzzle's
    labels when ``grid`` is None). ``meshes`` maps piece id to its mesh in model coordinates.
    ``progress``, when given, is called as ``progress(file_name, done, total)`` after each file.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not meshes:
        raise ValueError("no piece meshes to render")
    pieces = _pieces(meshes, puzzle)
    key = puzzle.key

    def stills(path: Path) -> list[Path]:
        scene = _Scene(STILL_SIZE, pieces, key=key)
        try:
            return [render_assembled(scene, pieces, key, path / "assembled.png"),
                    render_exploded(scene, pieces, puzzle, path / "exploded.png")]
        finally:
            scene.close()

    jobs: list[tuple[tuple[str, ...], Callable[[], list[Path]]]] = [
        (("assembled.png", "exploded.png"), lambda: stills(out_dir)),
        (("pieces.png",), lambda: [render_pieces(pieces, key, out_dir / "pieces.png")]),
        (("disassembly.gif",), lambda: [write_gif(disassembly_frames(pieces, puzzle), out_dir / "disassembly.gif",
                                               [p.color for p in pieces])]),
        (("disassembly.png",), lambda: [render_storyboard(pieces, puzzle, out_dir / "disassembly.png")]),
        (("source.png",), lambda: [render_source(source_mesh, grid, puzzle, out_dir / "source.png")]),
    ]
    total = sum(len(names) for names, _ in jobs)
    written: list[Path] = []
    for names, job in jobs:
        for path in job():
            written.append(path)
            if progress is not None:
                progress(path.name, len(written), total)
    return written


# --------------------------------------------------------------------------------------------
# From an output folder


def load_directory(path: Path) -> tuple[dict[int, trimesh.Trimesh], Puzzle, trimesh.Trimesh | None]:
    """Piece meshes, the puzzle and the source mesh (when ``source.file`` in ``puzzle.json`` names
    a file inside the folder) from an ``interlock make`` output folder."""
    path = Path(path)
    data = json.loads((path / "puzzle.json").read_text())
    grid = data["grid"]
    shape = tuple(int(s) for s in grid["shape"])
    labels = np.zeros(shape, dtype=np.int32)
    meshes: dict[int, trimesh.Trimesh] = {}
    for piece in data["pieces"]:
        pid = int(piece["id"])
        cells = np.asarray(piece["voxels"], dtype=np.int64).reshape(-1, 3)
        labels[cells[:, 0], cells[:, 1], cells[:, 2]] = pid
        meshes[pid] = _read_folder_mesh(path, piece["files"]["stl"], f"piece {pid}'s mesh")
    steps = tuple(DisassemblyStep(int(s["piece"]), str(s["direction"])) for s in data.get("disassembly", []))
    puzzle = Puzzle(labels=labels, pitch=float(grid["pitch"]), origin=np.asarray(grid["origin"], dtype=float),
                    disassembly=steps, seed=int(data.get("seed", 0)))
    source = None
    source_name = (data.get("source") or {}).get("file") if isinstance(data.get("source"), dict) else None
    if source_name:  # drawn when a copy of the model sits in the folder; one outside is never read
        relative = Path(source_name)
        if relative.is_absolute() or ".." in relative.parts or os.path.lexists(path / relative):
            source = _read_folder_mesh(path, source_name, "the source model (source.file)")
    return meshes, puzzle, source


def _read_folder_mesh(folder: Path, name: str, what: str) -> trimesh.Trimesh:
    """A mesh file named by puzzle.json, read only if it is a regular file inside ``folder``
    (see :mod:`interlock.safe_paths`) of a type interlock reads."""
    import io

    from ..core.load import SUPPORTED_FORMATS
    from ..errors import BadInputError
    from ..safe_paths import read_inside
    from ..text_safe import printable

    shown = printable(name)
    suffix = Path(name).suffix.lower()
    if suffix not in SUPPORTED_FORMATS or suffix == ".gltf":  # a .gltf would read side files
        raise BadInputError(f"{folder}: {what} {shown} is not a mesh type interlock reads; make the puzzle again")
    try:
        data = read_inside(folder, name)
        mesh = trimesh.load(io.BytesIO(data), file_type=suffix[1:], force="mesh")
    except (OSError, ValueError) as err:
        raise BadInputError(f"{folder}: {what} {shown} cannot be used ({printable(err)}); make the puzzle "
                            f"again") from err
    except Exception as err:  # noqa: BLE001 - a damaged file is bad input, not a crash
        raise BadInputError(f"{folder}: {what} {shown} cannot be read as a mesh ({type(err).__name__}); make "
                            f"the puzzle again") from err
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise BadInputError(f"{folder}: {what} {shown} holds no triangles; make the puzzle again")
    return mesh


def render_directory(path: Path, progress: Progress | None = None) -> list[Path]:
    """``interlock render DIR``: redraw every picture of an output folder from its files."""
    import tempfile

    meshes, puzzle, source = load_directory(path)
    # drawn beside, then renamed in: a link named like a picture is replaced, never written through
    with tempfile.TemporaryDirectory(prefix=".render-", dir=path) as work:
        drawn = render_all(meshes, puzzle, Path(work), source_mesh=source, progress=progress)
        placed = []
        for picture in drawn:
            os.replace(picture, Path(path) / picture.name)
            placed.append(Path(path) / picture.name)
    return placed
