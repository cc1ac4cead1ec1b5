"""A small smooth puzzle built in code, straight from the contract, so the smooth tests need no generator.

The model S is a 40 x 40 x 30 mm box whose four vertical edges and four top edges are rounded (radius 4 mm,
the hull of four cylinders and four spheres, a few hundred triangles). The grid is 4 x 4 x 3 cells of 10 mm at
the origin, all of them cover cells; the cells on the rounded edges are shell cells, the rest lie fully inside S.
LABELS is a 4-piece recursive interlocking puzzle (found once by the voxel partitioner, seed 6, and written
out here) whose labelling restricted to the core cells still interlocks at every stage.

Each printed piece is P' = S ∩ (union of its cells) - (union of every other piece's cells grown by the
clearance), built cube by cube with manifold3d, independently of :mod:`interlock.core.verify_geometry`.
"""

from __future__ import annotations

from pathlib import Path

import manifold3d
import numpy as np
import trimesh

from interlock.puzzle import DisassemblyStep, Puzzle, piece_filename
from interlock.puzzle_file import puzzle_document, write_puzzle_json

PITCH = 10.0
CLEARANCE = 0.2
RADIUS = 4.0
SEGMENTS = 24
LABELS = np.array([[[2, 4, 4], [4, 4, 1], [4, 4, 4], [4, 4, 4]],
                   [[2, 1, 1], [3, 2, 1], [3, 3, 1], [4, 3, 3]],
                   [[2, 2, 1], [4, 2, 4], [3, 3, 1], [4, 3, 1]],
                   [[2, 2, 2], [4, 4, 4], [4, 4, 4], [4, 3, 1]]], dtype=np.int32)
STEPS = (DisassemblyStep(1, "+z"), DisassemblyStep(2, "-y"), DisassemblyStep(3, "+z"))


def model() -> manifold3d.Manifold:
    """The rounded box S."""
    r = RADIUS
    parts = []
    for x in (r, 40 - r):
        for y in (r, 40 - r):
            parts.append(manifold3d.Manifold.cylinder(30 - r, r, r, SEGMENTS).translate([x, y, 0]))
            parts.append(manifold3d.Manifold.sphere(r, SEGMENTS).translate([x, y, 30 - r]))
    return manifold3d.Manifold.batch_hull(parts)


def _cube(cell, grow: float = 0.0) -> manifold3d.Manifold:
    lo = PITCH * np.asarray(cell, dtype=np.float64) - grow
    return manifold3d.Manifold.cube([PITCH + 2 * grow] * 3).translate(lo.tolist())


def printed_piece(s: manifold3d.Manifold, labels: np.ndarray, piece: int, clearance: float) -> manifold3d.Manifold:
    """P' of one piece, by the contract's definition (no fragment is dropped in this fixture)."""
    own = manifold3d.Manifold.batch_boolean([_cube(c) for c in np.argwhere(labels == piece)], manifold3d.OpType.Add)
    others = [_cube(c, clearance) for c in np.argwhere((labels > 0) & (labels != piece))]
    body = s ^ own
    if others:
        body = body - manifold3d.Manifold.batch_boolean(others, manifold3d.OpType.Add)
    return body


def to_trimesh(m: manifold3d.Manifold) -> trimesh.Trimesh:
    mesh = m.to_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts), process=False)


def piece_meshes(clearance: float = CLEARANCE, labels: np.ndarray | None = None) -> dict[int, trimesh.Trimesh]:
    s = model()
    labels = LABELS if labels is None else labels
    return {p: to_trimesh(printed_piece(s, labels, p, clearance)) for p in range(1, int(labels.max()) + 1)}


def puzzle() -> Puzzle:
    return Puzzle(labels=LABELS.copy(), pitch=PITCH, origin=np.zeros(3), disassembly=STEPS, seed=6)


def write_folder(folder: Path, meshes: dict[int, trimesh.Trimesh] | None = None, labels: np.ndarray | None = None,
                 lost_volume: float = 0.0) -> Path:
    """Write a smooth puzzle folder (puzzle.json, source.stl, pieces/piece-NN.stl) and return it."""
    folder = Path(folder)
    (folder / "pieces").mkdir(parents=True, exist_ok=True)
    meshes = piece_meshes() if meshes is None else meshes
    (folder / "source.stl").write_bytes(trimesh.exchange.stl.export_stl(to_trimesh(model())))
    count = int(LABELS.max())
    files, volumes = {}, {}
    for pid, mesh in meshes.items():
        name = f"pieces/{piece_filename(pid, count, 'stl')}"
        (folder / name).write_bytes(trimesh.exchange.stl.export_stl(mesh))
        files[pid] = {"stl": name}
        volumes[pid] = float(mesh.volume)
    record = puzzle() if labels is None else Puzzle(labels=labels, pitch=PITCH, origin=np.zeros(3),
                                                     disassembly=STEPS, seed=6)
    doc = puzzle_document(record, CLEARANCE, {"file": "rounded-box", "sha256": None}, files, volumes,
                          extra={"surface": "smooth", "min_wall": 0.8, "lost_volume": float(lost_volume)})
    write_puzzle_json(folder / "puzzle.json", doc)
    return folder
