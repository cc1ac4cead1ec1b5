"""`interlock make --surface smooth`: load -> cover -> smooth partition -> verify -> smooth solids -> export.

The smooth counterpart of :func:`interlock.pipeline.make_puzzle` (which calls :func:`make_smooth` after
loading the model and checking the options and the destination). Each stage is a call into its own module:
:mod:`interlock.core.cover` (cover / core cells), :mod:`interlock.core.smooth_partition` (the cells, under the
soundness rule), :mod:`interlock.solids.smooth` (the printed pieces), :mod:`interlock.solids.mesh_brep` (STEP
solids). The output folder is written atomically as in voxel mode and holds, besides a voxel run's files,
``source.stl`` (the model as loaded, in puzzle coordinates); ``puzzle.json`` gets ``"surface": "smooth"``,
``"min_wall"`` and ``"lost_volume"``. Formats that only describe voxel pieces (xmpuzzle, puzzlecad) and the
CAD scripts (scad, freecad: their smooth templates are built separately) are not written in smooth mode, and
the summary says so.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh

from . import __version__
from .errors import BadInputError, OutputError, UnreachableError
from .puzzle import Puzzle, VoxelGrid

__all__ = ["SMOOTH_FORMATS", "SOURCE_STL", "check_min_wall", "make_smooth", "write_source_stl"]

#: Formats a smooth run writes (others asked for are skipped and named in the summary).
SMOOTH_FORMATS = ("stl", "step", "3mf")
#: The model as loaded, in puzzle coordinates.
SOURCE_STL = "source.stl"


def check_min_wall(min_wall: float, pitch: float, clearance: float) -> None:
    """A core cell keeps pitch - 2 * clearance of material behind any cut: ``min_wall`` must fit in it."""
    if min_wall > pitch - 2 * clearance:
        raise BadInputError(f"--min-wall {min_wall:g} mm is more than a cell keeps between two cuts "
                            f"({pitch - 2 * clearance:.4g} mm at pitch {pitch:.4g} mm and clearance {clearance:g}); "
                            f"use a smaller --min-wall or fewer --voxels")


def write_source_stl(mesh: trimesh.Trimesh, path: Path) -> Path:
    """Binary STL of the model (zero header: the same mesh gives the same bytes)."""
    try:
        Path(path).write_bytes(trimesh.exchange.stl.export_stl(mesh))
    except OSError as err:
        raise OutputError(f"cannot write {path}: {err.strerror or err}") from err
    return Path(path)


def _crop(cover, pitch: float):
    """The cover cropped to its bounding box of cover cells (origin moved accordingly)."""
    from .core.cover import Cover

    spans = [np.flatnonzero(cover.cover.any(axis=tuple(a for a in range(3) if a != axis))) for axis in range(3)]
    lo = np.array([s[0] for s in spans])
    hi = np.array([s[-1] + 1 for s in spans])
    box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))
    return Cover(cover=np.ascontiguousarray(cover.cover[box]), core=np.ascontiguousarray(cover.core[box]),
                 pitch=pitch, origin=cover.origin + lo * pitch)


def make_smooth(options, loaded, out_dir: Path, watch, bar_factory: Callable | None = None):
    """Run the smooth stages for ``options`` (a MakeOptions) on ``loaded`` and write ``out_dir``.

    Returns a :class:`interlock.pipeline.MakeResult`. Raises BadInputError (bad --min-wall for the pitch),
    UnreachableError (no core, no puzzle, a piece that cannot keep the wall, failed verification).
    """
    from .core.cover import classify_cells, inside_volumes, model_manifold
    from .core.partition import PartitionOptions
    from .core.smooth_partition import checks as smooth_checks
    from .core.smooth_partition import smooth_partition
    from .core.voxelize import grid_shape
    from .pipeline import MakeResult, _bar, atomic_output, time_limit
    from .solids.smooth import build_smooth_pieces

    mesh = loaded.mesh
    label = loaded.source_file or loaded.name
    try:
        pitch, shape, origin = grid_shape(mesh.bounds, voxels=None if options.pitch is not None else options.voxels,
                                          pitch=options.pitch)
    except BadInputError as err:
        raise BadInputError(f"{label}: {err}") from err
    check_min_wall(options.min_wall, pitch, options.clearance)

    with watch.stage("cover"):
        solid = model_manifold(mesh)
        cover = classify_cells(mesh, pitch, origin, shape)
        if not cover.cover.any():
            raise UnreachableError(f"{label}: no cell meets the model at pitch {pitch:.4g} mm; use more --voxels")
        cover = _crop(cover, pitch)

    def cell_volume(cells: np.ndarray) -> np.ndarray:
        return inside_volumes(solid, pitch, cover.origin, cells)

    model_volume = float(solid.volume())
    bar = _bar(bar_factory, options.pieces, "partition")
    state = {"n": 0}

    def on_progress(done: int, total: int) -> None:
        bar.update(done - state["n"])
        state["n"] = done

    def overrun() -> UnreachableError:
        return UnreachableError(f"could not cut {options.pieces} pieces within --time-limit {options.time_limit:g} s "
                                f"(smooth mode); use fewer --voxels, fewer --pieces or a longer --time-limit",
                                best_pieces=state["n"] + 1 if state["n"] else 0)

    try:
        with watch.stage("partition"), time_limit(options.time_limit * 1.1 + 1.0, overrun):
            try:
                result = smooth_partition(cover, PartitionOptions(
                    pieces=options.pieces, seed=options.seed, beta=options.beta, key_direction=options.key_direction,
                    time_limit=options.time_limit), cell_volume=cell_volume, model_volume=model_volume,
                    progress=on_progress)
            except UnreachableError as err:
                raise UnreachableError(f"{label}: {err}", best_pieces=err.best_pieces) from err
    finally:
        bar.close()

    with watch.stage("solids"):
        bar = _bar(bar_factory, options.pieces, "smooth pieces")
        pieces = build_smooth_pieces(solid, result.puzzle.labels, cover.core, pitch, cover.origin, options.clearance,
                                     options.min_wall, cell_volume=cell_volume, progress=lambda: bar.update())
        bar.close()
    puzzle = dataclasses.replace(result.puzzle, labels=pieces.labels)
    result = dataclasses.replace(result, puzzle=puzzle)

    with watch.stage("verify"):
        checks = smooth_checks(result)
    failed = [c for c in checks if not c.ok]
    if failed:
        raise UnreachableError(f"the generated smooth puzzle failed verification ({failed[0].name}: "
                               f"{failed[0].detail}); try another --seed", best_pieces=0)

    lost = result.lost_volume + pieces.wall_volume + pieces.fragment_volume
    grid = VoxelGrid(filled=pieces.labels > 0, pitch=pitch, origin=cover.origin, mesh_volume=model_volume)
    smooth_info = {
        "cover_cells": int(cover.cover.sum()), "core_cells": int(cover.core.sum()),
        "core_cells_cut": int((result.core_labels > 0).sum()),
        "dropped_cells": int(len(result.dropped)), "thin_wall_cells": int(len(pieces.wall_dropped)),
        "lost_volume": lost, "lost_share": lost / model_volume if model_volume > 0 else 0.0,
        "lost_cells_volume": result.lost_volume, "lost_thin_wall_volume": pieces.wall_volume,
        "lost_fragment_volume": pieces.fragment_volume, "min_wall": options.min_wall,
        "triangles": int(sum(len(m.faces) for m in pieces.meshes.values())),
        "partition_seed": int(result.seed),
        "skipped_formats": [f for f in options.formats if f not in SMOOTH_FORMATS and f != "fcstd"],
    }
    with atomic_output(out_dir, options.force) as work:
        written = _write(puzzle, pieces, loaded, options, work, watch, lost, smooth_info, bar_factory)
        from .pipeline import build_summary, write_summary_files
        summary = build_summary(puzzle, grid, loaded, options, checks, watch, written.volumes, out_dir)
        summary["smooth"] = smooth_info
        write_summary_files(summary, work, options, puzzle, loaded, grid, watch, written, bar_factory)
    return MakeResult(puzzle=puzzle, out_dir=out_dir, summary=summary)


def _write(puzzle: Puzzle, pieces, loaded, options, work: Path, watch, lost: float, smooth_info: dict,
           bar_factory=None):
    """source.stl, piece STL / STEP files, the 3MF plate and puzzle.json."""
    from .export.stl import write_piece_stls
    from .pipeline import WrittenPieces, _bar
    from .puzzle_file import puzzle_document, write_puzzle_json

    formats = set(options.formats)
    count = puzzle.piece_count
    files: dict[int, dict[str, str]] = {p: {} for p in range(1, count + 1)}
    meshes = pieces.meshes
    with watch.stage("export stl"):
        write_source_stl(loaded.mesh, work / SOURCE_STL)
        if "stl" in formats:
            for piece, path in write_piece_stls(meshes, work).items():
                files[piece]["stl"] = path.relative_to(work).as_posix()
    if "step" in formats:
        from .export.step import write_assembly_step, write_piece_steps
        from .solids.mesh_brep import STEP_TRIANGLE_BUDGET, mesh_solid

        with watch.stage("solids"):
            bar = _bar(bar_factory, count, "STEP solids")
            solids = {}
            decimated = 0
            for piece in sorted(meshes):
                try:
                    built = mesh_solid(meshes[piece], scale=puzzle.pitch)
                except ValueError as err:
                    raise UnreachableError(f"piece {piece}: {err}; use --formats without step", best_pieces=0) from err
                solids[piece] = built.solid
                decimated += built.input_triangles - built.triangles
                bar.update()
            bar.close()
        smooth_info["step_triangle_budget"] = STEP_TRIANGLE_BUDGET
        smooth_info["step_triangles_decimated"] = int(decimated)
        with watch.stage("export step"):
            for piece, path in write_piece_steps(solids, work, puzzle.key).items():
                files[piece]["step"] = path.relative_to(work).as_posix()
            write_assembly_step(solids, work / "assembly.step", puzzle.key)
    if "3mf" in formats:
        from .export.threemf import write_plate_3mf
        from .solids.plate import layout_plates

        with watch.stage("export 3mf"):
            write_plate_3mf(meshes, layout_plates(meshes, plate=options.plate), work / "plate.3mf")
    source = {"file": loaded.source_file, "sha256": loaded.sha256}
    if loaded.source_file is None:
        source["builtin"] = loaded.name
    extra = {
        "generator": {"name": "interlock", "version": __version__, "beta": options.beta,
                      "voxels": options.voxels if options.pitch is None else None, "size": options.size},
        "mesh_volume": float(loaded.mesh.volume),
        "surface": "smooth",
        "min_wall": float(options.min_wall),
        "lost_volume": float(lost),
    }
    document = puzzle_document(puzzle, options.clearance, source, files, pieces.volumes, extra=extra)
    write_puzzle_json(work / "puzzle.json", document)
    return WrittenPieces(files=files, volumes=pieces.volumes, meshes=meshes)
