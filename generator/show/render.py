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

Cost (design notes). One scene (off-screen window) per process serves every picture of a call: each
piece's actors are added once (raw VTK actors: pyvista's ``add_mesh`` costs tens of milliseconds a
call, and a new window costs its context and shader compiles), and pictures only resize the window,
move actors and toggle their visibility. Nothing is drawn twice: a slide's last GIF frame is also its
storyboard tile (the GIF has the tiles' shape). A long puzzle's slides get fewer frames
(:func:`slide_frames_for`; one per slide past 72 steps, so every removal is still seen, in order),
so the rendered frames grow with the steps but not six-fold. The stills and the source are
supersampled; GIF frames and piece tiles are not (a third of the cost; outlines at half width).
The work is cut into parts of fixed size (:data:`RENDER_PART_STEPS`) that run on every core
through :func:`interlock.parallel.map_ordered`; a picture's pixels depend only on what is shown,
not on what the window drew before, so any number of processes writes the same bytes.

Layout rules (shared with the viewer, see :func:`explode_offsets`): each piece slides along its
removal direction; the last piece never moves.

Identity (issue 20). Every picture carries an axis triad (x, y, z of the puzzle frame, z up) in its
lower left corner, drawn in 2D from the camera's axes (the projection is parallel, so it is exact).
Tags and labels are anchored on what the picture shows: :meth:`_Scene.piece_ids` renders the scene
once more without lighting or supersampling, each piece in a flat colour that encodes its id, so a
pixel tells which piece is seen there (hidden pieces and occluded parts are not). A label's anchor is
the visible pixel of its piece farthest from that region's border (a distance transform). The key's
tag in ``assembled.png`` and the numbers in ``exploded.png`` are then placed by :func:`place_labels`:
in turn, each box goes where it overlaps no box placed before, covers no other anchor and stays in
the picture, centred on its anchor when the box fits inside the piece, else off it at the nearest
free spot (preferring background) with a leader line to a dot on the anchor.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image, ImageDraw, ImageFont

from ..puzzle import DisassemblyStep, Puzzle, VoxelGrid, direction_vector
from .palette import KEY_MARK, NEUTRAL, PieceColors, puzzle_colors

#: Axis triad colours (x, y, z: the usual red, green, blue, darkened so they read on white).
AXIS_COLORS = ((0.78, 0.12, 0.12), (0.10, 0.52, 0.10), (0.12, 0.28, 0.80))
#: Axis triad arrow length as a share of the picture height (at least AXIS_MIN_PX pixels).
AXIS_SHARE = 0.075
AXIS_MIN_PX = 20

#: Where the camera looks from (towards the model centre): front-right, above; +z is up.
VIEW_DIRECTION = np.array([1.0, -1.6, 1.1]) / np.linalg.norm([1.0, -1.6, 1.1])
STILL_SIZE = (960, 720)
TILE_SIZE = (320, 280)
#: The GIF's frames have the tiles' shape, so a slide's last frame is also its storyboard tile.
GIF_SIZE = (480, 420)
#: Disassembly GIF timing: frames per slide (at most), frames held after each slide, ms per frame.
GIF_SLIDE_FRAMES = 6
#: About how many frames all slides together get before a slide gets fewer than GIF_SLIDE_FRAMES
#: (see :func:`slide_frames_for`): 6 per slide up to 12 steps, 3 at 24, 2 at 36, 1 from 72 on.
GIF_SLIDE_BUDGET = 72
#: Piece tiles and animation steps are drawn in runs of this many, each run in its own scene (and
#: process, see :func:`render_all`); fixed, so the pictures do not depend on the number of processes.
RENDER_PART_STEPS = 25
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

#: Whether this process has opened an OpenGL window: after that it must not fork workers that draw.
_GL_OPENED = False


def _pyvista():
    """Import pyvista lazily (it costs about a second), asking VTK for EGL on headless Linux."""
    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    # Mesa's llvmpipe rasterises on its own threads, one per core, in every drawing process; the parts of
    # render_all already run on every core as processes, so those threads only contend with them (cube
    # 25^3 K=100, one process: 24.0 -> 21.5 CPU-s, the same pixels). A user's own setting is kept.
    os.environ.setdefault("LP_NUM_THREADS", "0")
    import pyvista as pv
    import pyvista.plotting  # noqa: F401 - pyvista loads it on first use; this is the expensive part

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
    #: Sharp edges (see :func:`_feature_edges`): their points and (n, 2) point index pairs.
    edge_points: np.ndarray | None = None
    edge_pairs: np.ndarray | None = None

    @property
    def bounds(self) -> np.ndarray:
        return np.asarray(self.mesh.bounds, dtype=float)


def _polydata(mesh: trimesh.Trimesh):
    pv = _pyvista()
    faces = np.hstack([np.full((len(mesh.faces), 1), 3), mesh.faces]).astype(np.int64).ravel()
    return pv.PolyData(np.asarray(mesh.vertices, dtype=float), faces)


def _feature_edges(mesh: trimesh.Trimesh, angle_deg: float = EDGE_ANGLE_DEG) -> tuple[np.ndarray, np.ndarray]:
    """Sharp edges (dihedral angle above ``angle_deg``) as (points, (n, 2) index pairs): the voxel
    outlines, without the triangulation's diagonals. Plain numpy, so it is computed once per piece."""
    merged = mesh.copy()
    merged.merge_vertices()  # STL readers give three vertices per face: no adjacency without this
    sharp = merged.face_adjacency_edges[merged.face_adjacency_angles > np.radians(angle_deg)]
    return np.asarray(merged.vertices, dtype=float), np.asarray(sharp, dtype=np.int64).reshape(-1, 2)


def _lines(points: np.ndarray, pairs: np.ndarray):
    pv = _pyvista()
    lines = np.hstack([np.full((len(pairs), 1), 2), pairs]).astype(np.int64).ravel()
    return pv.PolyData(points, lines=lines)


def _actor(dataset, color, ambient: float = 0.28, diffuse: float = 0.72, line_width: float | None = None):
    """A VTK actor for ``dataset`` in one flat colour (no scalars), built without pyvista's add_mesh
    (which costs tens of milliseconds per call, and a scene holds two actors per piece)."""
    from vtkmodules.vtkRenderingCore import vtkActor, vtkPolyDataMapper

    mapper = vtkPolyDataMapper()
    mapper.SetInputData(dataset)
    mapper.ScalarVisibilityOff()
    mapper.SetResolveCoincidentTopologyToPolygonOffset()
    actor = vtkActor()
    actor.SetMapper(mapper)
    prop = actor.GetProperty()
    prop.SetColor(*(float(c) for c in color))
    prop.SetSpecular(0.0)
    if line_width is None:
        prop.SetAmbient(ambient)
        prop.SetDiffuse(diffuse)
        prop.SetInterpolationToFlat()
    else:
        prop.SetLineWidth(line_width)
        prop.LightingOff()  # outlines in their own colour, whatever the light
    return actor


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
    """One off-screen VTK window with every given piece (and its edges) added once; pictures only
    move actors and toggle their visibility."""

    def __init__(self, size: tuple[int, int], pieces: list[_Piece], key: int | None = None):
        pv = _pyvista()
        global _GL_OPENED
        _GL_OPENED = True
        self.size = size
        self.plotter = pv.Plotter(off_screen=True, window_size=list(size), lighting="none")
        self.plotter.set_background(BACKGROUND)
        self.plotter.enable_anti_aliasing("ssaa")
        # Key light above-left, fill light right, a weak headlight; white, so hues stay true. Measured
        # on a white cube: top face ~240, left ~190, right ~170 (no channel clips).
        for position, intensity in LIGHTS:
            self.plotter.add_light(pv.Light(position=position, focal_point=(0, 0, 0), light_type="camera light",
                                            intensity=intensity))
        self.antialias = True
        renderer = self.plotter.renderer
        self.actors: dict[int, list] = {}
        self.outlines: list[tuple[object, float]] = []  # (edge actor, its width with antialiasing)
        for piece in pieces:
            actors = [_actor(_polydata(piece.mesh), piece.color)]
            if piece.edge_pairs is None:
                piece.edge_points, piece.edge_pairs = _feature_edges(piece.mesh)
            if len(piece.edge_pairs):
                is_key = piece.pid == key
                width = KEY_LINE_WIDTH if is_key else EDGE_LINE_WIDTH
                actors.append(_actor(_lines(piece.edge_points, piece.edge_pairs), KEY_MARK if is_key else EDGE_COLOR,
                                     line_width=width))
                self.outlines.append((actors[-1], width))
            for actor in actors:
                renderer.AddActor(actor)
            self.actors[piece.pid] = actors
        self.extra: list = []
        self.back, self.right, self.up = _camera_frame(VIEW_DIRECTION)
        self.focal = np.zeros(3)
        self.scale = 1.0
        self.offsets: dict[int, np.ndarray] = {}
        #: The labels :func:`render_assembled` / :func:`render_exploded` drew on their last picture.
        self.labels: list[PlacedLabel] = []

    def configure(self, size: tuple[int, int], antialias: bool) -> None:
        """Resize the window and switch supersampling, keeping the context (and its compiled shaders).

        Without supersampling the outlines are drawn at half their width, which is how wide they
        look with it (VTK's SSAA renders at twice the size and scales down).
        """
        if tuple(size) != tuple(self.size):
            self.plotter.window_size = list(size)
            self.size = tuple(size)
        if antialias != self.antialias:
            if antialias:
                self.plotter.enable_anti_aliasing("ssaa")
            else:
                self.plotter.disable_anti_aliasing()
            self.antialias = antialias
            for actor, width in self.outlines:
                actor.GetProperty().SetLineWidth(width if antialias else max(1.0, width / 2))

    def add(self, dataset, **kwargs):
        # render=False: add_mesh would otherwise draw the scene once more (a tile's arrow cost a second render)
        actor = self.plotter.add_mesh(dataset, reset_camera=False, render=False, **kwargs)
        self.extra.append(actor)
        return actor

    def clear_extra(self) -> None:
        for actor in self.extra:
            self.plotter.remove_actor(actor, render=False)
        self.extra = []

    def set_state(self, offsets: Mapping[int, np.ndarray] | None = None, visible: set[int] | None = None) -> None:
        self.offsets = {pid: np.asarray(v, dtype=float) for pid, v in (offsets or {}).items()}
        for pid, actors in self.actors.items():
            offset = (0.0, 0.0, 0.0) if offsets is None else tuple(float(v) for v in offsets.get(pid, (0, 0, 0)))
            shown = visible is None or pid in visible
            for actor in actors:
                actor.SetPosition(*offset)
                actor.SetVisibility(shown)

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

    def shot(self, axes: bool = True) -> Image.Image:
        """The picture under the current camera and state, with the axis triad (unless ``axes`` is False)."""
        self.plotter.renderer.ResetCameraClippingRange()
        self.plotter.render()
        image = Image.fromarray(self.plotter.screenshot(return_img=True)[:, :, :3])
        if axes:
            draw_axes(image, self.right, self.up)
        return image

    def piece_ids(self) -> np.ndarray:
        """The id of the piece seen at each pixel (an (h, w) int array, 0 where no piece is), under the
        current camera and state: one render without lights, outlines, extras or supersampling in which
        each shown piece has a flat colour encoding its id (ids below 2**24). The scene is restored after."""
        saved = []
        for pid, actors in self.actors.items():
            prop = actors[0].GetProperty()
            saved.append((prop, prop.GetColor()))
            prop.SetColor(((pid >> 16) & 255) / 255.0, ((pid >> 8) & 255) / 255.0, (pid & 255) / 255.0)
            prop.LightingOff()
        hidden = [a for actors in self.actors.values() for a in actors[1:] if a.GetVisibility()]
        hidden += [a for a in self.extra if a.GetVisibility()]
        for actor in hidden:
            actor.SetVisibility(False)
        antialias = self.antialias
        if antialias:
            self.plotter.disable_anti_aliasing()
        try:
            self.plotter.renderer.ResetCameraClippingRange()
            self.plotter.render()
            rgb = np.asarray(self.plotter.screenshot(return_img=True)[:, :, :3], dtype=np.int64)
        finally:
            for prop, color in saved:
                prop.SetColor(*color)
                prop.LightingOn()
            for actor in hidden:
                actor.SetVisibility(True)
            if antialias:
                self.plotter.enable_anti_aliasing("ssaa")
        ids = (rgb[:, :, 0] << 16) | (rgb[:, :, 1] << 8) | rgb[:, :, 2]
        ids[~np.isin(ids, list(self.actors))] = 0  # the white background, and any blend
        return ids

    def close(self) -> None:
        self.plotter.close()
# --------------------------------------------------------------------------------------------
# 2D overlays


@lru_cache(maxsize=32)
def _font(size: int) -> ImageFont.FreeTypeFont:
    return ImageFont.load_default(size=size)


def _caption(image: Image.Image, text: str, size: int = 18, where: str = "top") -> Image.Image:
    draw = ImageDraw.Draw(image)
    font = _font(size)
    y = 8 if where == "top" else image.height - size - 12
    draw.text((10, y), text, fill=(20, 20, 20), font=font)
    return image


def axes_box(size: tuple[int, int]) -> tuple[float, float, float, float]:
    """The corner (left, top, right, bottom, pixels) that :func:`draw_axes` may draw in, for a picture of
    ``size``: labels are kept out of it."""
    length = max(AXIS_MIN_PX, AXIS_SHARE * size[1])
    return (0.0, size[1] - 2.9 * length - 6, 2.9 * length + 6, float(size[1]))


def draw_axes(image: Image.Image, right: np.ndarray, up: np.ndarray) -> Image.Image:
    """Draw the x, y, z axis triad of the puzzle frame in the lower left corner of ``image`` (in place):
    an arrow per axis, as the camera with screen axes ``right`` and ``up`` (world unit vectors) sees it
    under parallel projection, and its letter at the tip, over a thin white halo. Returns ``image``."""
    draw = ImageDraw.Draw(image)
    left, top, box_right, bottom = axes_box(image.size)
    length = max(AXIS_MIN_PX, AXIS_SHARE * image.height)
    origin = np.array([(left + box_right) / 2, (top + bottom) / 2])
    width = max(2, int(round(length / 16)))
    font = _font(max(11, int(round(length * 0.42))))
    arrows = []
    for axis, color in enumerate(AXIS_COLORS):
        unit = np.zeros(3)
        unit[axis] = 1.0
        screen = np.array([float(unit @ right), -float(unit @ up)])  # pixels: y grows downwards
        tip = origin + screen * length
        norm = float(np.linalg.norm(screen))
        head = []
        text_at = tip + np.array([0.3, -0.3]) * length
        if norm > 0.2:  # an axis seen end-on gets no head (none is, from the pictures' camera)
            along, side = screen / norm, np.array([-screen[1], screen[0]]) / norm
            size = 0.28 * length
            head = [tuple(tip + along * 2), tuple(tip - along * size + side * size * 0.45),
                    tuple(tip - along * size - side * size * 0.45)]
            text_at = tip + along * (0.32 * length)
        arrows.append((tuple(int(round(c * 255)) for c in color), tip, head, text_at, "xyz"[axis]))
    for _, tip, _, _, _ in arrows:  # halos first, so no arrow hides another
        draw.line([tuple(origin), tuple(tip)], fill=(255, 255, 255), width=width + 4)
    for rgb, tip, head, text_at, letter in arrows:
        draw.line([tuple(origin), tuple(tip)], fill=rgb, width=width)
        if head:
            draw.polygon(head, fill=rgb)
        draw.text(tuple(text_at), letter, fill=rgb, font=font, anchor="mm")
    draw.ellipse([tuple(origin - width), tuple(origin + width)], fill=(40, 40, 40))
    return image


def visible_anchor(ids: np.ndarray, piece: int, where: tuple[slice, slice] | None = None
                   ) -> tuple[tuple[float, float], float] | None:
    """Where to pin a label on ``piece`` in a :meth:`_Scene.piece_ids` picture: the pixel of its visible
    part farthest from that part's border (pixel x right, y down), and that distance (pixels); None when
    no pixel of the piece is seen. ``where``: the piece's pixel box (``scipy.ndimage.find_objects``), when
    known. Deterministic (the first such pixel in row order)."""
    from scipy import ndimage

    if where is None:
        found = ndimage.find_objects(np.where(ids == piece, 1, 0))
        where = found[0] if found else None
    if where is None:
        return None
    top, left = where[0].start, where[1].start
    mask = ids[where] == piece  # the piece's box only: cheap
    if not mask.any():
        return None
    distance = ndimage.distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1]
    row, col = np.unravel_index(int(np.argmax(distance)), distance.shape)
    return (float(col + left) + 0.5, float(row + top) + 0.5), float(distance[row, col])


@dataclass(frozen=True)
class PlacedLabel:
    """A label in a picture: the piece it names, its text, the point it names (pixels, on the piece) and
    its box (left, top, right, bottom); ``leader`` when the box is off the anchor and a line joins them."""

    piece: int
    text: str
    anchor: tuple[float, float]
    box: tuple[float, float, float, float]
    leader: bool


@dataclass(frozen=True)
class LabelRequest:
    """A label to place: ``size`` (width, height) in pixels; ``fits``: the box may sit on its anchor."""

    piece: int
    text: str
    anchor: tuple[float, float]
    size: tuple[float, float]
    fits: bool


def _overlaps(box: np.ndarray, others: np.ndarray, pad: float) -> np.ndarray:
    """For (n, 4) candidate boxes and (m, 4) boxes: (n,) whether each candidate meets any of ``others``."""
    if not len(others):
        return np.zeros(len(box), dtype=bool)
    return ((box[:, None, 0] < others[None, :, 2] + pad) & (box[:, None, 2] > others[None, :, 0] - pad)
            & (box[:, None, 1] < others[None, :, 3] + pad) & (box[:, None, 3] > others[None, :, 1] - pad)).any(axis=1)


def place_labels(requests: list[LabelRequest], size: tuple[int, int], busy: np.ndarray | None = None,
                 keep_out: list[tuple[float, float, float, float]] | None = None,
                 pad: float = 3.0) -> list[PlacedLabel]:
    """Boxes for ``requests``, in order, that never overlap (by ``pad`` pixels) nor the ``keep_out`` boxes,
    stay inside a picture of ``size`` and cover no other request's anchor.

    Each box goes to the free candidate of least cost: candidates are the anchor itself (when the request
    ``fits``) and rings of 24 directions around it, 0.6 box heights apart; the cost is the distance from the
    anchor plus two box heights times the share of the box over ``busy`` pixels ((h, w) bool: drawn pieces),
    so a box off its piece prefers the background. A box that does not fit never covers its own anchor (it
    gets a leader line). When no candidate is free (a crowded picture) the rules relax in turn: first the
    other anchors, then the picture's border. Deterministic.
    """
    width, height = size
    placed: list[PlacedLabel] = []
    boxes = np.zeros((0, 4)) if not keep_out else np.array(keep_out, dtype=float).reshape(-1, 4)
    anchors = np.array([r.anchor for r in requests], dtype=float).reshape(-1, 2)
    table = None
    if busy is not None:  # summed-area table: the busy pixels in any box in O(1)
        table = np.zeros((busy.shape[0] + 1, busy.shape[1] + 1))
        table[1:, 1:] = np.cumsum(np.cumsum(busy, axis=0), axis=1)
    angles = np.arange(24) * (2 * np.pi / 24)
    for n, request in enumerate(requests):
        w, h = request.size
        ax, ay = request.anchor
        step = 0.6 * h
        rings = np.arange(1, int(np.ceil(np.hypot(width, height) / step)) + 1) * step
        centres = np.concatenate([[[ax, ay]] if request.fits else np.zeros((0, 2)),
                                  np.stack([(ax + np.outer(rings, np.cos(angles))).ravel(),
                                            (ay + np.outer(rings, np.sin(angles))).ravel()], axis=1)])
        cand = np.stack([centres[:, 0] - w / 2, centres[:, 1] - h / 2, centres[:, 0] + w / 2,
                         centres[:, 1] + h / 2], axis=1)
        inside = (cand[:, 0] >= 1) & (cand[:, 1] >= 1) & (cand[:, 2] <= width - 1) & (cand[:, 3] <= height - 1)
        free = ~_overlaps(cand, boxes, pad)
        others = np.delete(anchors, n, axis=0)
        own = (cand[:, 0] <= ax) & (ax <= cand[:, 2]) & (cand[:, 1] <= ay) & (ay <= cand[:, 3])
        clear_own = np.ones(len(cand), dtype=bool) if request.fits else ~own
        covers = (((cand[:, None, 0] - pad <= others[None, :, 0]) & (others[None, :, 0] <= cand[:, None, 2] + pad)
                   & (cand[:, None, 1] - pad <= others[None, :, 1]) & (others[None, :, 1] <= cand[:, None, 3] + pad))
                  .any(axis=1) if len(others) else np.zeros(len(cand), dtype=bool))
        cost = np.hypot(centres[:, 0] - ax, centres[:, 1] - ay)
        if table is not None:
            x0 = np.clip(np.floor(cand[:, 0]), 0, table.shape[1] - 1).astype(int)
            x1 = np.clip(np.ceil(cand[:, 2]), 0, table.shape[1] - 1).astype(int)
            y0 = np.clip(np.floor(cand[:, 1]), 0, table.shape[0] - 1).astype(int)
            y1 = np.clip(np.ceil(cand[:, 3]), 0, table.shape[0] - 1).astype(int)
            area = np.maximum((x1 - x0) * (y1 - y0), 1)
            over = (table[y1, x1] - table[y0, x1] - table[y1, x0] + table[y0, x0]) / area
            cost = cost + 2.0 * h * over * (~own)
        choice = None
        for rule in (free & clear_own & inside & ~covers, free & clear_own & inside, free & inside, free):
            if rule.any():
                choice = int(np.flatnonzero(rule)[np.argmin(cost[rule])])
                break
        if choice is None:  # nothing is free anywhere: the anchor itself (never reached in practice)
            choice = 0
        box = tuple(float(v) for v in cand[choice])
        placed.append(PlacedLabel(request.piece, request.text, request.anchor, box, not bool(own[choice])))
        boxes = np.vstack([boxes, np.array(box)[None, :]])
    return placed


def draw_labels(image: Image.Image, labels: list[PlacedLabel], colors: Mapping[int, tuple[float, float, float]],
                font_size: int) -> Image.Image:
    """Draw placed labels (in place): leader lines and anchor dots first, then the boxes, outlined in the
    piece's colour, with their text. Returns ``image``."""
    draw = ImageDraw.Draw(image)
    font = _font(font_size)
    for label in labels:
        if label.leader:
            left, top, right, bottom = label.box
            ax, ay = label.anchor
            near = (min(max(ax, left), right), min(max(ay, top), bottom))
            draw.line([label.anchor, near], fill=(25, 25, 25), width=2)
            draw.ellipse((ax - 3.5, ay - 3.5, ax + 3.5, ay + 3.5), fill=(25, 25, 25), outline=(255, 255, 255))
    for label in labels:
        rgb = tuple(int(round(c * 255)) for c in colors[label.piece])
        draw.rounded_rectangle(label.box, radius=5, fill=(255, 255, 255), outline=rgb, width=3)
        left, top, right, bottom = label.box
        draw.text(((left + right) / 2, (top + bottom) / 2), label.text, font=font, anchor="mm", fill=(15, 15, 15))
    return image


def label_size(text: str, font_size: int) -> tuple[float, float]:
    """The box (width, height, pixels) :func:`draw_labels` needs for ``text``."""
    left, top, right, bottom = ImageDraw.Draw(Image.new("RGB", (1, 1))).textbbox((0, 0), text, font=_font(font_size),
                                                                                 anchor="mm")
    return right - left + 12.0, bottom - top + 10.0


def pin_labels(scene: "_Scene", pieces: list[_Piece], texts: Mapping[int, str], font_size: int) -> list[PlacedLabel]:
    """Place a label for each piece of ``texts`` (piece id -> text) in the scene's current picture: anchored
    on the piece's largest visible part (:func:`visible_anchor`; a hidden piece at its projected centre,
    with a leader line), placed by :func:`place_labels` in piece order, clear of the axis triad and the
    caption strip at the top."""
    from scipy import ndimage

    ids = scene.piece_ids()
    boxes = ndimage.find_objects(ids)  # each piece's pixel box, in one pass
    by_id = {p.pid: p for p in pieces}
    requests = []
    for pid, text in texts.items():
        size = label_size(text, font_size)
        where = boxes[pid - 1] if pid - 1 < len(boxes) else None
        seen = None if where is None else visible_anchor(ids, pid, where)
        if seen is None:
            offset = scene.offsets.get(pid, np.zeros(3))
            anchor = scene.project((by_id[pid].bounds[0] + by_id[pid].bounds[1]) / 2 + offset)
            requests.append(LabelRequest(pid, text, anchor, size, fits=False))
        else:
            anchor, room = seen
            requests.append(LabelRequest(pid, text, anchor, size, fits=room >= size[1] / 2 + 1))
    caption = (0.0, 0.0, float(scene.size[0]), 34.0)
    return place_labels(requests, scene.size, busy=ids > 0, keep_out=[axes_box(scene.size), caption])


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


def _pieces(meshes: Mapping[int, trimesh.Trimesh], puzzle: Puzzle, colors: PieceColors | None = None) -> list[_Piece]:
    ids = sorted(int(p) for p in meshes)
    if colors is None:
        colors = puzzle_colors(puzzle.labels, puzzle.key)
    counts = np.bincount(puzzle.labels.ravel(), minlength=max(ids) + 1)
    pieces = [_Piece(pid, meshes[pid], colors[pid - 1], int(counts[pid]), puzzle.direction_of(pid)) for pid in ids]
    for piece in pieces:  # once, before any fork, so every scene shares them
        piece.edge_points, piece.edge_pairs = _feature_edges(piece.mesh)
    return pieces


def _points(pieces: list[_Piece], offsets: Mapping[int, np.ndarray] | None = None,
            only: set[int] | None = None) -> np.ndarray:
    """All vertices of the chosen pieces, moved by their offsets: what the camera must frame."""
    offsets = offsets or {}
    return np.vstack([np.asarray(p.mesh.vertices, dtype=float) + offsets.get(p.pid, 0.0)
                      for p in pieces if only is None or p.pid in only])


def _needed_scale(points: np.ndarray, size: tuple[int, int], margin: float = 0.08) -> float:
    """The parallel scale (half the view height, mm) that frames ``points`` in a ``size`` picture."""
    _, right, up = _camera_frame(VIEW_DIRECTION)
    x, y = points @ right, points @ up
    half_h = max(float(np.ptp(y)) / 2, float(np.ptp(x)) / 2 / (size[0] / size[1]), 1e-6)
    return half_h / (1.0 - 2 * margin)


def render_assembled(scene: _Scene, pieces: list[_Piece], key: int) -> Image.Image:
    """The whole puzzle, each piece in its colour, the key outlined and labelled, and a legend."""
    scene.set_state()
    scene.fit(_points(pieces))
    image = scene.shot()
    by_id = {p.pid: p for p in pieces}
    scene.labels = pin_labels(scene, pieces, {key: f"{key} key"}, 16) if key in by_id else []
    draw_labels(image, scene.labels, {p.pid: p.color for p in pieces}, 16)
    _caption(image, f"Assembled: {len(pieces)} pieces")
    return _legend(image, pieces, key)


def render_exploded(scene: _Scene, pieces: list[_Piece], puzzle: Puzzle) -> Image.Image:
    """Every piece moved out along its removal direction (see :func:`explode_offsets`), numbered."""
    bounds = {p.pid: p.bounds for p in pieces}
    offsets = explode_offsets(bounds, puzzle)
    scene.set_state(offsets)
    scene.fit(_points(pieces, offsets), margin=0.06)
    image = scene.shot()
    scene.labels = pin_labels(scene, pieces, {p.pid: str(p.pid) for p in pieces}, 15)
    draw_labels(image, scene.labels, {p.pid: p.color for p in pieces}, 15)
    _caption(image, "Exploded along the removal directions (the last piece stays)")
    return _legend(image, pieces, puzzle.key)


def _arrow(bounds: np.ndarray, direction: str, length: float):
    """An arrow leaving the box ``bounds`` through the middle of its face towards ``direction``."""
    pv = _pyvista()
    d = direction_vector(direction).astype(float)
    axis = int(np.flatnonzero(d)[0])
    start = (bounds[0] + bounds[1]) / 2
    start[axis] = bounds[1, axis] if d[axis] > 0 else bounds[0, axis]
    start = start + d * 0.08 * length
    return pv.Arrow(start=start, direction=d, scale=length, tip_length=0.35, tip_radius=0.12, shaft_radius=0.04)


def _tile_frames(pieces: list[_Piece]) -> tuple[float, dict[int, np.ndarray]]:
    """The arrow length of every piece tile and the points each tile frames (piece and arrow)."""
    length = 0.45 * max(float(np.max(np.ptp(p.bounds, axis=0))) for p in pieces)
    frames = {}
    for p in pieces:
        points = _points([p])
        if p.direction:
            points = np.vstack([points, _arrow(p.bounds, p.direction, length).points])
        frames[p.pid] = points
    return length, frames


def piece_tiles(pieces: list[_Piece], key: int, scale: float, length: float,
                frames: Mapping[int, np.ndarray], scene: _Scene | None = None) -> list[Image.Image]:
    """One captioned tile per piece of ``pieces``, each alone at the common ``scale``, with its
    removal arrow: one scene (``scene``, which must hold these pieces, or a new one), every piece
    added once and shown in turn."""
    own = scene is None
    scene = _Scene(TILE_SIZE, pieces, key=key) if own else scene
    scene.configure(TILE_SIZE, antialias=False)
    tiles = []
    try:
        for piece in pieces:
            scene.set_state(visible={piece.pid})
            if piece.direction:
                scene.add(_arrow(piece.bounds, piece.direction, length), color=(0.2, 0.2, 0.22), ambient=0.4,
                          diffuse=0.6)
            scene.fit(frames[piece.pid], scale=scale)
            image = scene.shot()
            scene.clear_extra()
            label = f"{piece.pid}{' key' if piece.pid == key else ''}  {piece.voxels} vox  " + \
                    (f"slides {piece.direction}" if piece.direction else "stays")
            canvas = Image.new("RGB", (TILE_SIZE[0], TILE_SIZE[1] + 30), (255, 255, 255))
            canvas.paste(image, (0, 0))
            draw = ImageDraw.Draw(canvas)
            rgb = tuple(int(round(c * 255)) for c in piece.color)
            draw.rectangle((8, TILE_SIZE[1] + 6, 26, TILE_SIZE[1] + 24), fill=rgb, outline=(30, 30, 30))
            draw.text((34, TILE_SIZE[1] + 6), label, fill=(20, 20, 20), font=_font(16))
            tiles.append(canvas)
    finally:
        if own:
            scene.close()
    return tiles


def render_pieces(pieces: list[_Piece], key: int, path: Path, columns: int = 5) -> Path:
    """Contact sheet: every piece alone at one common scale, with its removal arrow and a caption
    (number, voxel count, direction)."""
    length, frames = _tile_frames(pieces)
    scale = max(_needed_scale(points, TILE_SIZE, margin=0.1) for points in frames.values())
    return _save_png(_grid_sheet(piece_tiles(pieces, key, scale, length, frames), columns), path)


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


def slide_frames_for(steps: int, most: int = GIF_SLIDE_FRAMES, budget: int = GIF_SLIDE_BUDGET) -> int:
    """Rendered frames per slide in the disassembly GIF: ``most`` for a short puzzle, fewer as the
    steps grow so all slides together take about ``budget`` frames; past ``budget`` steps one frame
    per slide (the piece out, held for GIF_HOLD_FRAMES more), so every removal is still seen, in order."""
    return max(1, min(most, budget // max(1, steps)))


@dataclass(frozen=True)
class _Animation:
    """What every part of the disassembly animation shares: steps, slides, camera, frame counts."""

    steps: list[DisassemblyStep]
    slides: dict[int, np.ndarray]
    frame_points: np.ndarray
    slide_frames: int
    hold_frames: int


def _animation(pieces: list[_Piece], puzzle: Puzzle, slide_frames: int | None = None,
               hold_frames: int = GIF_HOLD_FRAMES) -> _Animation:
    steps, slides = _steps(pieces, puzzle)
    by_id = {p.pid: p for p in pieces}
    frame_points = np.vstack([_points(pieces)] + [_points([by_id[s.piece]], slides) for s in steps])
    frames = slide_frames_for(len(steps)) if slide_frames is None else max(1, int(slide_frames))
    return _Animation(steps, slides, frame_points, frames, hold_frames)


def _storyboard_tile(image: Image.Image, text: str) -> Image.Image:
    tile = image if image.size == TILE_SIZE else image.resize(TILE_SIZE, Image.Resampling.LANCZOS)
    return _caption(tile, text, size=15)


def animation_part(pieces: list[_Piece], puzzle: Puzzle, animation: _Animation, first: int, stop: int,
                   size: tuple[int, int] = GIF_SIZE,
                   scene: _Scene | None = None) -> tuple[list[Image.Image], list[Image.Image]]:
    """Steps ``first <= n < stop`` (0-based) of the disassembly, in one scene with a fixed camera:
    (GIF frames, storyboard tiles). Step 0's part opens with the assembly, the last part ends with
    what stays. Each slide's last frame (the piece out, earlier pieces gone) is also its storyboard
    tile, so no state is rendered twice; parts are independent, so they may run in any process.
    ``scene`` (holding every piece) is reused when given. Frames are drawn without supersampling (the
    GIF has 256 colours; the storyboard tiles are scaled down from them, which smooths them)."""
    steps, slides = animation.steps, animation.slides
    own = scene is None
    scene = _Scene(size, pieces, key=puzzle.key) if own else scene
    scene.configure(size, antialias=False)
    frames: list[Image.Image] = []
    tiles: list[Image.Image] = []
    hold = animation.hold_frames
    try:
        scene.fit(animation.frame_points, margin=0.05)
        visible = {p.pid for p in pieces} - {s.piece for s in steps[:first]}
        if first == 0:
            scene.set_state(visible=visible)
            image = scene.shot()
            tiles.append(_storyboard_tile(image.copy(), "assembled"))
            frames += [_caption(image, f"{len(pieces)} pieces", size=16)] * (hold + 3)
        for n in range(first, stop):
            step = steps[n]
            text = _step_text(n + 1, len(steps), step, puzzle.key)
            for f in range(1, animation.slide_frames + 1):
                scene.set_state({step.piece: slides[step.piece] * _ease(f / animation.slide_frames)}, visible)
                image = scene.shot()
                if f == animation.slide_frames:
                    tiles.append(_storyboard_tile(
                        image.copy(), f"{n + 1}: piece {step.piece}{' key' if step.piece == puzzle.key else ''} "
                                      f"slides {step.direction}"))
                frames.append(_caption(image, text, size=16))
            frames += [frames[-1]] * hold
            visible = visible - {step.piece}
        if stop == len(steps):
            scene.set_state(visible=visible)
            stays = ", ".join(str(p) for p in sorted(visible))
            image = scene.shot()
            if visible:
                tiles.append(_storyboard_tile(image.copy(), f"piece {stays} stays"))
            frames += [_caption(image, f"piece {stays} stays: taken apart", size=16)] * (hold + 5)
    finally:
        if own:
            scene.close()
    return frames, tiles


def disassembly_frames(pieces: list[_Piece], puzzle: Puzzle, size: tuple[int, int] = GIF_SIZE,
                       slide_frames: int | None = None, hold_frames: int = GIF_HOLD_FRAMES) -> list[Image.Image]:
    """The animation, one fixed camera: the assembly, then in puzzle order each piece slides out
    (eased, :func:`slide_frames_for` frames unless ``slide_frames`` is given) until it clears what
    is left, and leaves the scene."""
    animation = _animation(pieces, puzzle, slide_frames, hold_frames)
    return animation_part(pieces, puzzle, animation, 0, len(animation.steps), size)[0]


def gif_palette(colors: list[tuple[float, float, float]]) -> Image.Image:
    """A 256-entry palette image: shades of every piece colour, the axis triad's colours, then greys.

    Lights are white and there is no specular term, so every lit pixel of a piece is its colour
    times one factor; shades of the piece colours therefore cover the frames far better than a
    palette guessed from sample frames, and the same pieces always give the same palette.
    """
    greys = 32
    reserved = greys + len(AXIS_COLORS)
    shades = max(3, min(16, (256 - reserved) // max(1, len(colors))))
    entries: list[tuple[int, int, int]] = []
    for color in colors[: (256 - reserved) // shades]:
        for n in range(shades):
            level = 0.22 + 0.8 * n / (shades - 1)
            entries.append(tuple(int(round(min(1.0, c * level) * 255)) for c in color))
    entries += [tuple(int(round(c * 255)) for c in color) for color in AXIS_COLORS]
    entries += [(v, v, v) for v in np.linspace(0, 255, greys).round().astype(int)]
    entries += [(255, 255, 255)] * (256 - len(entries))
    image = Image.new("P", (1, 1))
    image.putpalette([c for entry in entries[:256] for c in entry])
    return image


def _quantized(frames: list[Image.Image], palette: Image.Image) -> list[Image.Image]:
    """Frames on ``palette``; a repeated frame (the same object) is quantized once."""
    done: dict[int, Image.Image] = {}
    return [done.setdefault(id(f), f.quantize(palette=palette, dither=Image.Dither.NONE)) for f in frames]


def write_gif(frames: list[Image.Image], path: Path, colors: list[tuple[float, float, float]],
              frame_ms: int = GIF_FRAME_MS) -> Path:
    """An endlessly looping GIF of the RGB ``frames`` on the fixed palette of :func:`gif_palette`."""
    return _write_indexed_gif(_quantized(frames, gif_palette(colors)), path, frame_ms)


def render_storyboard(pieces: list[_Piece], puzzle: Puzzle, path: Path, columns: int = 4) -> Path:
    """One tile per disassembly step (the piece at the end of its slide, earlier pieces gone), the
    assembly first and the last piece alone at the end; the GIF's camera for every tile."""
    animation = _animation(pieces, puzzle, slide_frames=1, hold_frames=0)
    tiles = animation_part(pieces, puzzle, animation, 0, len(animation.steps), GIF_SIZE)[1]
    return _save_png(_grid_sheet(tiles, columns), path)


def _voxel_dataset(filled: np.ndarray, pitch: float, origin: np.ndarray):
    pv = _pyvista()
    image = pv.ImageData(dimensions=np.array(filled.shape) + 1, spacing=(pitch,) * 3, origin=tuple(origin))
    image.cell_data["filled"] = np.asarray(filled, dtype=np.uint8).ravel(order="F")
    return image.threshold(0.5, scalars="filled")


def _source_surface(mesh: trimesh.Trimesh):
    """The input as VTK polydata with normals split at EDGE_ANGLE_DEG: every planar face is shaded
    flat (its triangles share one normal), curved surfaces smoothly, sharp edges stay sharp."""
    return _polydata(mesh).compute_normals(cell_normals=False, point_normals=True, split_vertices=True,
                                           feature_angle=EDGE_ANGLE_DEG, consistent_normals=False,
                                           auto_orient_normals=False)


def source_image(source_mesh: trimesh.Trimesh | None, grid: VoxelGrid | None, puzzle: Puzzle,
                 scene: _Scene | None = None) -> Image.Image:
    """The input mesh (grey) beside its voxelization, same camera and scale; the voxels alone
    when there is no mesh. One scene (``scene`` with its pieces hidden, or a new one): the mesh is
    drawn, then swapped for the voxels."""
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
    own = scene is None
    scene = _Scene(size, []) if own else scene
    scene.configure(size, antialias=True)
    scene.set_state(visible=set())
    try:
        scene.fit(points)
        if source_mesh is not None:
            surface = _actor(_source_surface(source_mesh), NEUTRAL, ambient=0.3, diffuse=0.7)
            surface.GetProperty().SetInterpolationToGouraud()  # the split normals, not one per triangle
            scene.plotter.renderer.AddActor(surface)
            panels.append(_caption(scene.shot(), f"input: {len(source_mesh.faces)} triangles, "
                                                 f"{abs(source_mesh.volume):.0f} mm^3", size=16))
            scene.plotter.renderer.RemoveActor(surface)
        scene.add(voxels, color=(0.55, 0.68, 0.85), ambient=0.3, diffuse=0.7, show_edges=True,
                  edge_color=EDGE_COLOR, line_width=2.0)
        nx, ny, nz = filled.shape
        panels.append(_caption(scene.shot(), f"voxels: {int(filled.sum())} ({nx}x{ny}x{nz}, pitch {pitch:g} mm)",
                               size=16))
        scene.clear_extra()
    finally:
        if own:
            scene.close()
    sheet = Image.new("RGB", (size[0] * len(panels), size[1]), (255, 255, 255))
    for n, panel in enumerate(panels):
        sheet.paste(panel, (n * size[0], 0))
    return sheet


def render_source(source_mesh: trimesh.Trimesh | None, grid: VoxelGrid | None, puzzle: Puzzle, path: Path) -> Path:
    """Write :func:`source_image` to ``path`` (PNG)."""
    return _save_png(source_image(source_mesh, grid, puzzle), path)


def _chunks(count: int, size: int) -> list[tuple[int, int]]:
    return [(a, min(count, a + size)) for a in range(0, count, size)] or [(0, 0)]


def render_all(meshes: Mapping[int, trimesh.Trimesh], puzzle: Puzzle, out_dir: Path,
               source_mesh: trimesh.Trimesh | None = None, grid: VoxelGrid | None = None,
               progress: Progress | None = None, jobs: int | None = None,
               colors: PieceColors | None = None) -> list[Path]:
    """Write every picture into ``out_dir`` and return their paths, in this order:

    ``assembled.png``, ``exploded.png``, ``pieces.png``, ``disassembly.gif``, ``disassembly.png``
    and ``source.png`` (the voxels alone when ``source_mesh`` is None; voxels from the puzzle's
    labels when ``grid`` is None). ``meshes`` maps piece id to its mesh in model coordinates.
    ``progress``, when given, is called as ``progress(file_name, done, total)`` after each file.
    ``jobs``: processes to draw on (None: every core; see :mod:`interlock.parallel`). The work is
    cut into the same parts whatever ``jobs`` is (stills; tiles and animation steps in fixed-size
    runs; the source), each drawn in its own scene, so the files are byte-identical for any ``jobs``.
    ``colors[n - 1]`` is piece ``n``'s RGB (default: :func:`interlock.show.palette.puzzle_colors`).
    Raises ValueError when ``meshes`` is empty.
    """
    from ..parallel import map_ordered

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not meshes:
        raise ValueError("no piece meshes to render")
    pieces = _pieces(meshes, puzzle, colors)
    key = puzzle.key
    animation = _animation(pieces, puzzle)
    length, tile_points = _tile_frames(pieces)
    tile_scale = max(_needed_scale(points, TILE_SIZE, margin=0.1) for points in tile_points.values())

    _pyvista()  # imported (not opened) before any fork, so the workers share the loaded modules
    scenes: dict[int, _Scene] = {}

    def scene() -> _Scene:
        """This process's one scene for the whole call: a window with every piece, made on first use."""
        made = scenes.get(os.getpid())
        if made is None:
            made = scenes[os.getpid()] = _Scene(STILL_SIZE, pieces, key=key)
        return made

    def stills() -> list[Image.Image]:
        shared = scene()
        shared.configure(STILL_SIZE, antialias=True)
        return [render_assembled(shared, pieces, key), render_exploded(shared, pieces, puzzle)]

    # the animation parts first: they are the longest, so a pool finishes them with the rest
    parts: list[tuple[str, Callable[[], object]]] = []
    for first, stop in _chunks(len(animation.steps), RENDER_PART_STEPS):
        parts.append(("animation", lambda a=first, b=stop: _quantized_part(
            animation_part(pieces, puzzle, animation, a, b, scene=scene()), [p.color for p in pieces])))
    parts.append(("stills", stills))
    for first, stop in _chunks(len(pieces), RENDER_PART_STEPS):
        parts.append(("tiles", lambda a=first, b=stop: piece_tiles(pieces[a:b], key, tile_scale, length, tile_points,
                                                                    scene=scene())))
    parts.append(("source", lambda: source_image(source_mesh, grid, puzzle, scene=scene())))
    try:
        results = map_ordered(lambda part: part[1](), parts, jobs=1 if _GL_OPENED else jobs,
                              chunks_per_job=len(parts))
    finally:
        for made in scenes.values():  # only this process's (a worker's scene ends with the worker)
            made.close()
        scenes.clear()
    gif_frames: list[Image.Image] = []
    board: list[Image.Image] = []
    tiles: list[Image.Image] = []
    assembled = exploded = source = None
    for (kind, _), result in zip(parts, results):
        if kind == "animation":
            gif_frames += result[0]
            board += result[1]
        elif kind == "stills":
            assembled, exploded = result
        elif kind == "tiles":
            tiles += result
        else:
            source = result
    writers: list[tuple[str, Callable[[Path], Path]]] = [
        ("assembled.png", lambda p: _save_png(assembled, p)),
        ("exploded.png", lambda p: _save_png(exploded, p)),
        ("pieces.png", lambda p: _save_png(_grid_sheet(tiles, 5), p)),
        ("disassembly.gif", lambda p: _write_indexed_gif(gif_frames, p)),
        ("disassembly.png", lambda p: _save_png(_grid_sheet(board, 4), p)),
        ("source.png", lambda p: _save_png(source, p)),
    ]
    written: list[Path] = []
    for name, write in writers:
        written.append(write(out_dir / name))
        if progress is not None:
            progress(name, len(written), len(writers))
    return written


def _quantized_part(part: tuple[list[Image.Image], list[Image.Image]], colors) -> tuple[list, list]:
    """An animation part with its GIF frames already on the GIF palette (done in the worker)."""
    frames, tiles = part
    return _quantized(frames, gif_palette(colors)), tiles


def _write_indexed_gif(frames: list[Image.Image], path: Path, frame_ms: int = GIF_FRAME_MS) -> Path:
    frames[0].save(path, format="GIF", save_all=True, append_images=frames[1:], duration=frame_ms, loop=0,
                   optimize=False, disposal=1)
    return path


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


def render_directory(path: Path, progress: Progress | None = None, jobs: int | None = None) -> list[Path]:
    """``interlock render DIR``: redraw every picture of an output folder from its files (``jobs``
    as in :func:`render_all`)."""
    import tempfile

    meshes, puzzle, source = load_directory(path)
    # drawn beside, then renamed in: a link named like a picture is replaced, never written through
    with tempfile.TemporaryDirectory(prefix=".render-", dir=path) as work:
        drawn = render_all(meshes, puzzle, Path(work), source_mesh=source, progress=progress, jobs=jobs)
        placed = []
        for picture in drawn:
            os.replace(picture, Path(path) / picture.name)
            placed.append(Path(path) / picture.name)
    return placed
