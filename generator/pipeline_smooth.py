"""`interlock make --surface smooth`: load -> cover -> smooth partition -> verify -> smooth solids -> export.

The smooth counterpart of :func:`interlock.pipeline.compute` and :func:`interlock.pipeline.write`, which
hand over to :func:`compute_smooth` (after loading the model and checking the options) and :func:`write_smooth`
(after checking the destination) when ``surface == "smooth"``. Each stage is a call into its own module:
:mod:`interlock.core.cover` (cover / core cells), :mod:`interlock.core.smooth_partition` (the cells, under the
soundness rule), :mod:`interlock.solids.smooth` (the printed pieces), :mod:`interlock.solids.mesh_brep` (STEP
solids). The output folder is written atomically as in voxel mode and holds, besides a voxel run's files,
``source.stl`` (the model as loaded, in puzzle coordinates); ``puzzle.json`` gets ``"surface": "smooth"``,
``"min_wall"`` and ``"lost_volume"``; ``puzzle.scad`` and the FreeCAD macro cut the pieces from
``source.stl`` live (``ExportJob.smooth_source``). Formats that only describe voxel pieces (xmpuzzle,
puzzlecad) are not written in smooth mode, and the summary says so.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from . import __version__
from .errors import BadInputError, OutputError, UnreachableError, param
from .export.formats import ExportJob
from .puzzle import VoxelGrid

__all__ = ["SMOOTH_FORMATS", "SOURCE_STL", "SmoothComputed", "check_min_wall", "compute_smooth", "write_smooth",
           "write_source_stl"]

#: Formats a smooth run writes (others asked for are skipped and named in the summary).
SMOOTH_FORMATS = ("stl", "step", "scad", "3mf", "freecad", "fcstd")
#: The model as loaded, in puzzle coordinates.
SOURCE_STL = "source.stl"


def check_min_wall(min_wall: float, pitch: float, clearance: float) -> None:
    """A core cell keeps pitch - 2 * clearance of material behind any cut: ``min_wall`` must fit in it, or no
    piece can keep the wall at this pitch (UnreachableError, exit 3)."""
    if min_wall > pitch - 2 * clearance:
        raise UnreachableError(f"{param('min_wall', format(min_wall, 'g'))} mm is more than a cell keeps between two "
                            f"cuts ({pitch - 2 * clearance:.4g} mm at pitch {pitch:.4g} mm and clearance "
                            f"{clearance:g}); use a smaller {param('min_wall')} or fewer {param('voxels')}")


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


@dataclass
class SmoothComputed:
    """What a smooth run computed beyond a voxel run: ``meshes`` the printed pieces (trimesh, assembled
    position), ``core_labels`` the core cells each piece owns, ``info`` the summary's ``smooth`` section,
    ``obstacles`` the unowned cells the pieces are eroded against (:class:`interlock.solids.smooth.SmoothPieces`)."""

    meshes: dict[int, trimesh.Trimesh]
    core_labels: np.ndarray
    info: dict = field(default_factory=dict)
    obstacles: np.ndarray | None = None


class SmoothExportJob(ExportJob):
    """An export job whose B-rep solids are built from the smooth piece meshes (:mod:`interlock.solids.mesh_brep`)."""

    decimated: int = 0

    @cached_property
    def solids(self) -> dict[int, Any]:
        from .pipeline import _bar
        from .solids.mesh_brep import mesh_solid

        built = {}
        with self.stage("solids"):
            bar = _bar(self.bar_factory, len(self.meshes), "STEP solids")
            for piece in sorted(self.meshes):
                try:
                    solid = mesh_solid(self.meshes[piece], scale=self.puzzle.pitch)
                except ValueError as err:
                    raise UnreachableError(f"piece {piece}: {err}; leave step out of {param('formats')}",
                                           best_pieces=0) from err
                built[piece] = solid.solid
                self.decimated += solid.input_triangles - solid.triangles
                bar.update()
            bar.close()
        return built


def compute_smooth(options, loaded, watch, bar_factory: Callable | None = None):
    """The smooth stages for ``options`` (a MakeOptions) on ``loaded``; returns a pipeline ``Computed`` with
    ``smooth`` set. Writes nothing.

    Raises UnreachableError (``min_wall`` more than a cell keeps at this pitch, no core, no puzzle, a piece
    that cannot keep the wall, failed verification).
    """
    from .core.cover import classify_cells, inside_volumes, model_manifold
    from .core.partition import PartitionOptions
    from .core.smooth_partition import checks as smooth_checks
    from .core.smooth_partition import smooth_partition
    from .core.voxelize import grid_shape
    from .pipeline import Computed, PartitionProgress, _bar, time_limit
    from .solids.smooth import build_smooth_pieces

    mesh = loaded.mesh
    label = loaded.source_file or loaded.name
    try:
        pitch, shape, origin = grid_shape(mesh.bounds, voxels=None if options.pitch is not None else options.voxels,
                                          pitch=options.pitch)
    except BadInputError as err:
        raise BadInputError(f"{label}: {err.message}") from err
    check_min_wall(options.min_wall, pitch, options.clearance)

    with watch.stage("cover"):
        solid = model_manifold(mesh)
        cover = classify_cells(mesh, pitch, origin, shape)
        if not cover.cover.any():
            raise UnreachableError(f"{label}: no cell meets the model at pitch {pitch:.4g} mm; use more "
                                   f"{param('voxels')}")
        cover = _crop(cover, pitch)

    def cell_volume(cells: np.ndarray) -> np.ndarray:
        return inside_volumes(solid, pitch, cover.origin, cells)

    model_volume = float(solid.volume())
    progress = PartitionProgress(bar_factory, options.pieces)

    def overrun() -> UnreachableError:
        return UnreachableError(
            f"could not cut {options.pieces} pieces within {param('time_limit', format(options.time_limit, 'g'))} s "
            f"(smooth surface); use fewer {param('voxels')}, fewer {param('pieces')} or a longer "
            f"{param('time_limit')}", best_pieces=progress.done + 1 if progress.done else 0)

    try:
        with watch.stage("partition"), time_limit(options.time_limit * 1.1 + 1.0, overrun):
            try:
                result = smooth_partition(cover, PartitionOptions(
                    pieces=options.pieces, seed=options.seed, beta=options.beta, key_direction=options.key_direction,
                    time_limit=options.time_limit, jobs=options.jobs), cell_volume=cell_volume, model_volume=model_volume,
                    progress=progress)
            except UnreachableError as err:
                raise UnreachableError(f"{label}: {err.message}", best_pieces=err.best_pieces) from err
    finally:
        progress.close()

    with watch.stage("solids"):
        bar = _bar(bar_factory, options.pieces, "smooth pieces")
        pieces = build_smooth_pieces(solid, result.puzzle.labels, cover.core, pitch, cover.origin, options.clearance,
                                     options.min_wall, cell_volume=cell_volume, progress=lambda: bar.update(),
                                     cover=cover.cover)
        bar.close()
    puzzle = dataclasses.replace(result.puzzle, labels=pieces.labels)
    result = dataclasses.replace(result, puzzle=puzzle)

    with watch.stage("verify"):
        checks = smooth_checks(result)
    failed = [c for c in checks if not c.ok]
    if failed:
        raise UnreachableError(f"the generated smooth puzzle failed verification ({failed[0].name}: "
                               f"{failed[0].detail}); try another {param('seed')}", best_pieces=0)

    lost = result.lost_volume + pieces.wall_volume + pieces.fragment_volume
    grid = VoxelGrid(filled=pieces.labels > 0, pitch=pitch, origin=cover.origin, mesh_volume=model_volume)
    info = {
        "cover_cells": int(cover.cover.sum()), "core_cells": int(cover.core.sum()),
        "core_cells_cut": int((result.core_labels > 0).sum()),
        "dropped_cells": int(len(result.dropped)), "thin_wall_cells": int(len(pieces.wall_dropped)),
        "lost_volume": lost, "lost_share": lost / model_volume if model_volume > 0 else 0.0,
        "lost_cells_volume": result.lost_volume, "lost_thin_wall_volume": pieces.wall_volume,
        "lost_fragment_volume": pieces.fragment_volume, "min_wall": float(options.min_wall),
        "triangles": int(sum(len(m.faces) for m in pieces.meshes.values())),
        "partition_seed": int(result.seed),
    }
    return Computed(options=options, loaded=loaded, grid=grid, puzzle=puzzle, checks=checks, volumes=pieces.volumes,
                    timings=dict(watch.seconds),
                    smooth=SmoothComputed(meshes=pieces.meshes, core_labels=result.core_labels, info=info,
                                          obstacles=pieces.obstacles))


def write_smooth(computed, destination: Path, options, bar_factory: Callable | None = None):
    """Write a smooth run's output folder atomically (``destination`` already checked); returns the Summary.

    Only :data:`SMOOTH_FORMATS` of ``options.formats`` are written; the others are named in the summary's
    ``smooth.skipped_formats``.
    """
    from .export.formats import write_formats
    from .pipeline import Stopwatch, _write_pictures_and_report, atomic_output, build_summary
    from .puzzle_file import puzzle_document, write_puzzle_json
    from .solids.mesh_brep import STEP_TRIANGLE_BUDGET

    watch = Stopwatch()
    watch.seconds.update(computed.timings)
    puzzle, loaded, smooth = computed.puzzle, computed.loaded, computed.smooth
    formats = [f for f in options.formats if f in SMOOTH_FORMATS]
    info = smooth.info
    info["skipped_formats"] = [f for f in options.formats if f not in SMOOTH_FORMATS]
    with atomic_output(destination, options.force) as work:
        with watch.stage("export stl"):
            write_source_stl(loaded.mesh, work / SOURCE_STL)
        job = SmoothExportJob(puzzle=puzzle, clearance=computed.options.clearance, folder=work, meshes=smooth.meshes,
                              plate=options.plate, stage=watch.stage, bar_factory=bar_factory,
                              smooth_source=SOURCE_STL, smooth_obstacles=smooth.obstacles)
        for _ in write_formats(job, formats):
            pass
        if "step" in formats:
            info["step_triangle_budget"] = STEP_TRIANGLE_BUDGET
            info["step_triangles_decimated"] = int(job.decimated)
        source = {"file": loaded.source_file, "sha256": loaded.sha256}
        if loaded.source_file is None:
            source["builtin"] = loaded.name
        opts = computed.options
        extra = {
            "generator": {"name": "interlock", "version": __version__, "beta": opts.beta,
                          "voxels": opts.voxels if opts.pitch is None else None, "size": opts.size},
            "mesh_volume": float(loaded.mesh.volume),
            "surface": "smooth",
            "min_wall": float(opts.min_wall),
            "lost_volume": float(info["lost_volume"]),
        }
        document = puzzle_document(puzzle, opts.clearance, source, job.piece_files, computed.volumes, extra=extra)
        write_puzzle_json(work / "puzzle.json", document)
        summary = build_summary(computed, watch, destination)
        _write_pictures_and_report(summary, work, options, computed, smooth.meshes, watch, bar_factory,
                                   job.colors)
    return summary
