"""Test helpers: a small hand-made puzzle, its piece meshes (built without ``interlock.solids.erosion``), its
output folder (puzzle.json + STLs), and a counter of the piece colours seen in a picture."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from interlock.puzzle import DisassemblyStep, Puzzle
from interlock.show.palette import puzzle_colors


def box_piece_mesh(cells: np.ndarray, pitch: float, inset: float, origin=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    """The union of one box per cell; faces on the piece's boundary are moved in by ``inset``.

    Not the exact eroded piece (concave corners differ), but watertight and close enough to draw.
    """
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 3)
    occupied = {tuple(c) for c in cells}
    boxes = []
    for c in cells:
        lo = np.asarray(origin, float) + pitch * c
        hi = lo + pitch
        for axis in range(3):
            step = np.zeros(3, dtype=np.int64)
            step[axis] = 1
            lo[axis] += -inset if tuple(c - step) in occupied else inset
            hi[axis] += inset if tuple(c + step) in occupied else -inset
        box = trimesh.creation.box(bounds=np.array([lo, hi]))
        boxes.append(box)
    if len(boxes) == 1:
        return boxes[0]
    return trimesh.boolean.union(boxes, engine="manifold")


def toy_puzzle() -> Puzzle:
    """A 4x3x2 block in four pieces, each reaching the top face and the camera's side:

    piece 1 (key) is the column x=3 and slides +x; piece 2 the column x=2, +x; piece 3 the row
    y=0 of x<2, -y; piece 4 (the rest) stays.
    """
    labels = np.zeros((4, 3, 2), dtype=np.int32)
    labels[3] = 1
    labels[2] = 2
    labels[:2, 0] = 3
    labels[:2, 1:] = 4
    steps = (DisassemblyStep(1, "+x"), DisassemblyStep(2, "+x"), DisassemblyStep(3, "-y"))
    return Puzzle(labels=labels, pitch=2.0, origin=np.array([-4.0, -3.0, 0.0]), disassembly=steps)


def toy_meshes(puzzle: Puzzle, inset: float = 0.125) -> dict[int, trimesh.Trimesh]:
    return {p: box_piece_mesh(puzzle.piece_voxels(p), puzzle.pitch, inset, puzzle.origin)
            for p in range(1, puzzle.piece_count + 1)}


def toy_colors() -> tuple:
    """The toy puzzle's piece colours (the one colouring every output uses)."""
    puzzle = toy_puzzle()
    return puzzle_colors(puzzle.labels, puzzle.key)


def palette_hits(image: Image.Image, colors, min_pixels: int) -> set[int]:
    """Piece ids whose colour (``colors[n - 1]`` is piece ``n``'s) covers at least ``min_pixels`` pixels,
    allowing for shading.

    Lights are white and there is no specular term, so a lit pixel is the piece colour scaled by
    one factor: compare directions in RGB space, only for clearly coloured pixels.
    """
    px = np.asarray(image.convert("RGB"), dtype=float).reshape(-1, 3) / 255.0
    px = px[(px.max(axis=1) - px.min(axis=1) > 0.12) & (px.max(axis=1) > 0.2)]
    palette = np.array(colors, dtype=float)
    count = len(palette)
    unit = px / np.linalg.norm(px, axis=1, keepdims=True)
    ref = palette / np.linalg.norm(palette, axis=1, keepdims=True)
    cos = unit @ ref.T
    best = cos.argmax(axis=1)
    close = cos.max(axis=1) > np.cos(np.radians(4.0))
    counts = np.bincount(best[close], minlength=count)
    return {int(i) + 1 for i in np.flatnonzero(counts >= min_pixels)}


def write_puzzle_dir(folder: Path, meshes, puzzle) -> Path:
    """The parts of an ``interlock make`` folder that rendering reads: puzzle.json and STLs."""
    (folder / "pieces").mkdir(parents=True)
    pieces = []
    for pid, mesh in meshes.items():
        name = f"pieces/piece-{pid:02d}.stl"
        mesh.export(folder / name)
        pieces.append({"id": pid, "voxels": puzzle.piece_voxels(pid).tolist(), "direction": puzzle.direction_of(pid),
                       "files": {"stl": name}})
    doc = {"grid": {"shape": list(puzzle.labels.shape), "pitch": puzzle.pitch, "origin": puzzle.origin.tolist()},
           "clearance": 0.125, "key": puzzle.key, "pieces": pieces,
           "disassembly": [{"piece": s.piece, "direction": s.direction} for s in puzzle.disassembly]}
    (folder / "puzzle.json").write_text(json.dumps(doc))
    return folder
