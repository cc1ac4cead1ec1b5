"""Pictures: files exist, show the pieces' colours, move what should move, and are reproducible."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from _render_helpers import palette_hits, toy_colors, toy_meshes, toy_puzzle, write_puzzle_dir
from PIL import Image, ImageSequence

from interlock.puzzle import VoxelGrid, direction_vector
from interlock.show import render

NAMES = ["assembled.png", "exploded.png", "pieces.png", "disassembly.gif", "disassembly.png", "source.png"]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """One ``interlock render DIR`` run on the toy puzzle."""
    puzzle = toy_puzzle()
    folder = write_puzzle_dir(tmp_path_factory.mktemp("toy"), toy_meshes(puzzle), puzzle)
    calls = []
    paths = render.render_directory(folder, progress=lambda name, done, total: calls.append((name, done, total)),
                                    jobs=2)
    return folder, paths, calls


def test_render_directory_writes_every_picture(rendered):
    folder, paths, calls = rendered
    assert [p.name for p in paths] == NAMES
    assert all(p.parent == folder and p.stat().st_size > 1000 for p in paths)
    assert [c[0] for c in calls] == NAMES and calls[-1][1:] == (6, 6)


def test_assembled_shows_every_piece_colour(rendered):
    folder, _, _ = rendered
    image = Image.open(folder / "assembled.png")
    view = image.crop((0, 0, render.STILL_SIZE[0], render.STILL_SIZE[1]))  # without the legend's swatches
    assert palette_hits(view, toy_colors(), min_pixels=800) == {1, 2, 3, 4}
    pixels = np.asarray(view.convert("RGB"))
    assert (pixels.min(axis=2) < 250).mean() > 0.1  # not blank
    # the voxel outlines are drawn: near-black edge pixels, which no shaded face of this palette has
    assert (pixels.max(axis=2) < 60).sum() > 2000


def test_sheets_show_every_piece(rendered):
    folder, _, _ = rendered
    for name in ("exploded.png", "pieces.png", "disassembly.png"):
        assert palette_hits(Image.open(folder / name), toy_colors(), min_pixels=300) == {1, 2, 3, 4}, name
    sheet = Image.open(folder / "pieces.png")
    tile_h = render.TILE_SIZE[1] + 30
    assert sheet.size == (4 * render.TILE_SIZE[0], tile_h)  # four tiles in one row
    for n in range(4):  # each tile holds exactly its own piece
        tile = sheet.crop((n * render.TILE_SIZE[0], 0, (n + 1) * render.TILE_SIZE[0], render.TILE_SIZE[1]))
        assert palette_hits(tile, toy_colors(), min_pixels=300) == {n + 1}


def test_storyboard_has_a_tile_per_state(rendered):
    folder, _, _ = rendered
    board = Image.open(folder / "disassembly.png")
    # assembled + 3 steps + "piece 4 stays" = 5 tiles, 4 to a row
    assert board.size == (4 * render.TILE_SIZE[0], 2 * render.TILE_SIZE[1])


def test_gif_frames_move(rendered):
    folder, _, _ = rendered
    gif = Image.open(folder / "disassembly.gif")
    frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(gif)]
    assert gif.info.get("loop") == 0
    assert len(frames) >= 3 * render.GIF_SLIDE_FRAMES  # three slides, each several frames
    distinct = {f.tobytes() for f in frames}
    assert len(distinct) >= 3 * render.GIF_SLIDE_FRAMES
    # The first frame shows all four pieces, the last only piece 4.
    assert palette_hits(Image.fromarray(frames[0]), toy_colors(), 200) == {1, 2, 3, 4}
    assert palette_hits(Image.fromarray(frames[-1]), toy_colors(), 200) == {4}


def test_same_input_gives_identical_files(rendered, tmp_path):
    folder, _, _ = rendered
    meshes, puzzle, source = render.load_directory(folder)
    again = render.render_all(meshes, puzzle, tmp_path)
    for path in again:
        assert path.read_bytes() == (folder / path.name).read_bytes(), path.name


def test_one_process_gives_the_same_files_as_two(rendered, tmp_path):
    """The fixture drew on two processes (every part in a worker's scene); one process draws every
    part in one scene, in order: the bytes must not depend on that."""
    folder, _, _ = rendered
    meshes, puzzle, _ = render.load_directory(folder)
    for path in render.render_all(meshes, puzzle, tmp_path, jobs=1):
        assert path.read_bytes() == (folder / path.name).read_bytes(), path.name


def test_long_puzzles_get_fewer_frames_per_slide_but_every_slide():
    frames = [render.slide_frames_for(n) for n in (1, 3, 12, 13, 24, 36, 71, 72, 99, 500)]
    assert frames == [6, 6, 6, 5, 3, 2, 1, 1, 1, 1]
    # rendered frames grow gently: at most about the budget plus one per step
    for steps in range(1, 300):
        assert steps * render.slide_frames_for(steps) <= max(render.GIF_SLIDE_BUDGET, steps)


def test_source_mesh_is_shaded_flat_on_planar_faces(tmp_path):
    """A box drawn as the input shows three flat faces: a handful of grey levels, no gradient."""
    puzzle = toy_puzzle()
    box = trimesh.creation.box(extents=puzzle.pitch * np.array(puzzle.labels.shape))
    box.apply_translation(np.asarray(puzzle.origin) + box.extents / 2)
    image = render.source_image(box, None, puzzle)
    panel = np.asarray(image.convert("L"))[40:, : image.width // 2]  # the mesh panel, below its caption
    levels, counts = np.unique(panel[panel < 250], return_counts=True)
    assert counts.sum() > 5000  # the box is drawn
    assert np.sort(counts)[-3:].sum() > 0.9 * counts.sum()  # three faces, each one grey (edges aside)


def test_source_panel_shows_mesh_and_voxels(tmp_path):
    puzzle = toy_puzzle()
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=3.0)
    grid = VoxelGrid(filled=puzzle.labels > 0, pitch=puzzle.pitch, origin=puzzle.origin)
    with_mesh = render.render_source(sphere, grid, puzzle, tmp_path / "with.png")
    alone = render.render_source(None, None, puzzle, tmp_path / "alone.png")
    w_with, _ = Image.open(with_mesh).size
    w_alone, _ = Image.open(alone).size
    assert w_with == 2 * w_alone  # two panels against one
    left = np.asarray(Image.open(with_mesh).convert("L"))[:, : w_alone]
    assert (left < 240).mean() > 0.05  # the sphere is drawn


def test_explode_offsets_separate_every_piece():
    puzzle = toy_puzzle()
    bounds = {p: np.asarray(m.bounds) for p, m in toy_meshes(puzzle).items()}
    offsets = render.explode_offsets(bounds, puzzle)
    assert np.all(offsets[puzzle.piece_count] == 0)  # the last piece stays
    for step in puzzle.disassembly:
        d = direction_vector(step.direction)
        moved = offsets[step.piece]
        assert moved @ d > 0 and np.allclose(moved, d * (moved @ d))  # along its own direction only
    boxes = [bounds[p] + offsets[p] for p in bounds]
    for a in range(len(boxes)):
        for b in range(a + 1, len(boxes)):
            overlap = np.minimum(boxes[a][1], boxes[b][1]) - np.maximum(boxes[a][0], boxes[b][0])
            assert overlap.min() <= 1e-9, (a + 1, b + 1)


def test_slides_clear_the_remaining_pieces():
    puzzle = toy_puzzle()
    bounds = {p: np.asarray(m.bounds) for p, m in toy_meshes(puzzle).items()}
    travel = render.slide_distances(bounds, puzzle)
    left = set(bounds)
    for step in puzzle.disassembly:
        left.discard(step.piece)
        box = bounds[step.piece] + direction_vector(step.direction) * travel[step.piece]
        for other in left:
            overlap = np.minimum(box[1], bounds[other][1]) - np.maximum(box[0], bounds[other][0])
            assert overlap.min() <= 1e-9
    # piece 1 (the x=3 column) must travel past piece 2's column and more: > one pitch
    assert travel[1] > puzzle.pitch


def test_palette_is_stable_and_distinguishable():
    from itertools import combinations

    from interlock.show.palette import BASE_HEX, hex_to_rgb, oklab_distance, piece_colors, rgb_to_hex

    thirty = piece_colors(30)
    assert len(thirty) == 30 and len(set(thirty)) == 30
    assert piece_colors(30) == thirty and piece_colors(12) == thirty[:12]  # a piece keeps its colour
    assert rgb_to_hex(thirty[0]) == BASE_HEX[0] == "#e6194b"  # the key's red
    assert all(0.0 <= c <= 1.0 for rgb in thirty for c in rgb)
    assert min(oklab_distance(a, b) for a, b in combinations(thirty, 2)) > 0.05
    white = (1.0, 1.0, 1.0)
    assert min(oklab_distance(c, white) for c in thirty) > 0.08  # never lost on the background
    assert hex_to_rgb(rgb_to_hex((0.2, 0.4, 0.6))) == pytest.approx((0.2, 0.4, 0.6), abs=1 / 255)
