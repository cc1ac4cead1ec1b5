"""Stage 1: read a mesh file, check that it encloses a volume, repair what is safe, scale it.

Everything that cannot be used raises :class:`~interlock.errors.BadInputError` with one line that names the
file, the problem with the number behind it, and what to try. Repairs that cannot change the intended shape
(merging split vertices, making the winding consistent, flipping an inside-out mesh, filling holes whose
patch is under 1% of the surface, uniting overlapping or touching bodies, keeping the largest of separate
bodies) are done and reported in
:attr:`LoadedMesh.repairs`, one sentence each.

Two steps are only done when asked for:

- ``repair=True`` (``--repair``) hands a surface that is open or not manifold (a typical scan) to MeshFix
  (the ``pymeshfix`` wrapper): it closes the holes, removes the edges shared by more than two faces, the
  self-intersections and the small loose components, and keeps the largest component. What it changed
  (holes closed, faces, surface area and enclosed volume before and after) is reported in
  :attr:`LoadedMesh.repair`. A surface MeshFix cannot turn into one closed solid (a triangle soup) is still
  refused. A mesh that is already closed and manifold is left alone.
- ``up`` (``--up``) names the model axis that points up; the mesh is turned by the proper rotation (an
  exact integer matrix, determinant +1, so nothing is mirrored) that takes that axis to +z, before scaling
  and voxelizing. The key slides and the plate stands along the new z.
"""

from __future__ import annotations

import hashlib
import logging
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from ..errors import BadInputError, param
from ..puzzle import DIRECTION_NAMES, direction_vector

__all__ = ["LoadedMesh", "RepairReport", "SUPPORTED_FORMATS", "UP_AXES", "load_mesh", "prepare_mesh",
           "up_rotation", "winding_number"]

#: File extensions we read, with the name used in messages.
SUPPORTED_FORMATS: dict[str, str] = {
    ".stl": "STL",
    ".obj": "OBJ",
    ".ply": "PLY",
    ".off": "OFF",
    ".glb": "GLB",
    ".gltf": "glTF",
    ".3mf": "3MF",
}

#: Largest model file read (bytes); a bigger one is refused before it is read.
MAX_FILE_BYTES = 1 << 30
#: Largest total a model may unpack to (bytes): the sizes a 3MF (zip) archive declares for its members, or the
#: buffers and accessors a glTF/GLB declares. Refused before unpacking; zipfile never reads past a declared size.
MAX_UNPACKED_BYTES = 1 << 29
#: A body dropped as "separate" worth more than this share of the volume is warned about on stderr.
DROPPED_VOLUME_WARNING = 0.0

#: Holes are filled only when the patch is at most this fraction of the surface area.
SMALL_HOLE_AREA = 0.01

_HOLE_HINT = (f"use {param('repair')} to close them with MeshFix, or close the holes in a mesh editor, e.g. "
              f"Meshmixer or Blender's 3D-Print toolbox")
_MANIFOLD_HINT = (f"use {param('repair')} to repair it with MeshFix, or repair it in a mesh editor, e.g. "
                  f"Blender's 3D-Print toolbox (Make Manifold) or Meshmixer")

#: The axis names ``up`` accepts (the slide-direction names).
UP_AXES = DIRECTION_NAMES


@dataclass(frozen=True)
class RepairReport:
    """What ``repair=True`` changed (lengths in mm after scaling, as the puzzle is made).

    ``volume_before`` is the signed volume of the open input surface measured from its centroid (an open
    surface encloses no volume, so this is only indicative); ``volume_added`` is ``volume_after`` minus it.
    """

    #: False when the mesh was already closed and manifold (nothing was handed to MeshFix).
    repaired: bool
    holes_closed: int = 0
    open_edges: int = 0
    non_manifold_edges: int = 0
    components_dropped: int = 0
    faces_before: int = 0
    faces_after: int = 0
    area_before: float = 0.0
    area_after: float = 0.0
    volume_before: float = 0.0
    volume_after: float = 0.0

    @property
    def area_added(self) -> float:
        return self.area_after - self.area_before

    @property
    def volume_added(self) -> float:
        return self.volume_after - self.volume_before

    def scaled(self, scale: float) -> "RepairReport":
        """The same report with lengths multiplied by ``scale``."""
        from dataclasses import replace

        return replace(self, area_before=self.area_before * scale**2, area_after=self.area_after * scale**2,
                       volume_before=self.volume_before * scale**3, volume_after=self.volume_after * scale**3)

    def as_dict(self) -> dict:
        """Plain JSON for the run summary."""
        return {"tool": "MeshFix (pymeshfix)", "repaired": self.repaired, "holes_closed": self.holes_closed,
                "open_edges": self.open_edges,
                "non_manifold_edges": self.non_manifold_edges, "components_dropped": self.components_dropped,
                "faces_before": self.faces_before, "faces_after": self.faces_after,
                "area_added_mm2": round(self.area_added, 4), "volume_added_mm3": round(self.volume_added, 4),
                "volume_after_mm3": round(self.volume_after, 4)}

    def sentence(self) -> str:
        """One line for the report's repairs."""
        if not self.repaired:
            return "repair: the mesh was already closed and manifold, MeshFix was not needed"
        bits = [f"closed {_plural(self.holes_closed, 'hole')} ({_plural(self.open_edges, 'open edge')})"]
        if self.non_manifold_edges:
            bits.append(f"removed {_plural(self.non_manifold_edges, 'non-manifold edge')}")
        if self.components_dropped:
            bits.append(f"dropped {_plural(self.components_dropped, 'small loose component')}")
        return (f"MeshFix repair: {', '.join(bits)}; {self.faces_before} -> {self.faces_after} faces, surface area "
                f"{self.area_added:+.4g} mm^2, volume {self.volume_added:+.4g} mm^3 (now {self.volume_after:.4g} "
                f"mm^3)")


@dataclass(frozen=True)
class LoadedMesh:
    """A mesh that encloses one volume, ready to voxelize."""

    #: Closed, consistently wound outward, in mm (after ``size`` scaling).
    mesh: trimesh.Trimesh
    #: Model name for output folders (file stem, or e.g. ``"demo"``).
    name: str
    #: File name as given (basename); None for a built-in model.
    source_file: str | None
    #: sha256 of the input file bytes; None for a built-in model.
    sha256: str | None
    #: One human sentence per repair that was made.
    repairs: tuple[str, ...]
    #: Factor applied by ``size`` (1.0 if none).
    scale: float
    #: Bounding-box extents of the checked mesh before scaling, in file units.
    original_extents: tuple[float, float, float]
    #: The model axis that was turned to +z (``"+z"``: not turned).
    up: str = "+z"
    #: What ``repair=True`` changed; None when no repair was asked for.
    repair: RepairReport | None = None
    #: Repairs that lost part of the model (dropped bodies), each with the share of volume lost; the command
    #: line prints them on stderr.
    warnings: tuple[str, ...] = ()


def load_mesh(path: str | Path, size: float | None = None, *, up: str = "+z", repair: bool = False) -> LoadedMesh:
    """Read a mesh file (STL, OBJ, PLY, OFF, GLB/glTF, 3MF) and check it with :func:`prepare_mesh`.

    ``size`` scales the model uniformly so the longest side of its bounding box is ``size`` mm; ``up`` and
    ``repair`` are as in :func:`prepare_mesh`.
    """
    path = Path(path)
    label = path.name or str(path)
    _check_size(size)
    import errno
    import os
    import stat

    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise BadInputError(f"{label}: file not found (check the path: {path})") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise BadInputError(f"{label}: is a loop of symbolic links that never reaches a file; give the path "
                                f"of the model file itself") from None
        if exc.errno == errno.ENOTDIR:
            raise BadInputError(f"{label}: file not found (a part of the path is not a folder: {path})") from None
        raise BadInputError(f"{label}: cannot use this path: {_one_line(exc)}") from exc
    except ValueError:  # a NUL byte: no file can have this name
        raise BadInputError(f"{label}: file not found (a file name cannot hold a NUL byte: {path})") from None
    if stat.S_ISDIR(info.st_mode):
        raise BadInputError(f"{label}: is a directory, not a mesh file (give the path of one model file)")
    if not stat.S_ISREG(info.st_mode):  # a pipe or a device would block or never end
        raise BadInputError(f"{label}: is not a regular file (a pipe or a device?); give the path of a model file")
    ext = path.suffix.lower()
    if ext not in SUPPORTED_FORMATS:
        shown = f"'{path.suffix}'" if path.suffix else "no extension"
        raise BadInputError(f"{label}: unsupported file type ({shown}); use one of {_format_list()}")
    if info.st_size > MAX_FILE_BYTES:
        raise BadInputError(f"{label}: the file is {_bytes(info.st_size)}, above the {_bytes(MAX_FILE_BYTES)} "
                            f"limit for a model; simplify (decimate) the mesh in a mesh editor, e.g. Blender's "
                            f"Decimate modifier")
    try:
        from ..safe_paths import read_regular

        data = read_regular(path, limit=MAX_FILE_BYTES)
    except ValueError as exc:  # swapped for something else since the stat
        raise BadInputError(f"{label}: cannot read the file: {_one_line(exc)}") from exc
    except OSError as exc:
        raise BadInputError(f"{label}: cannot read the file: {_one_line(exc)}") from exc
    if not data:
        raise BadInputError(f"{label}: file is empty (0 bytes); export the model again")
    _check_declared_sizes(label, ext, data)
    if ext == ".stl":
        _check_stl_bytes(label, data)

    fmt = SUPPORTED_FORMATS[ext]
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"), _quiet_trimesh():
            warnings.simplefilter("ignore")
            source = _trimesh_source(path, data)
            resolver = _FolderResolver(str(path)) if isinstance(source, str) else None
            loaded = trimesh.load(source, file_type=ext[1:], force="mesh", process=False, resolver=resolver)
    except MemoryError:
        raise  # not a property of the file: the caller reports it (exit 3)
    except Exception as exc:  # trimesh raises many types; the user gets one line
        raise BadInputError(f"{label}: cannot read the file as {fmt}: {_one_line(exc)} "
                            f"(open it in a mesh editor and export it again)") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise BadInputError(f"{label}: no triangles found in the file (is it a valid {fmt} file? "
                            f"open it in a mesh editor and export it again)")
    # names undecodable in UTF-8 (surrogate escapes) get U+FFFD, so they can go into puzzle.json and reports
    return prepare_mesh(loaded, name=_printable(path.stem), size=size, source_file=_printable(path.name),
                        sha256=hashlib.sha256(data).hexdigest(), label=label, up=up, repair=repair)


def prepare_mesh(mesh: trimesh.Trimesh, name: str, size: float | None = None, *,
                 source_file: str | None = None, sha256: str | None = None,
                 label: str | None = None, up: str = "+z", repair: bool = False) -> LoadedMesh:
    """Check and safely repair an in-memory mesh; the same checks :func:`load_mesh` makes.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh; it is not modified.
    name : str
        Model name for output folders.
    size : float, optional
        Scale uniformly so the longest side is ``size`` mm (after turning).
    source_file, sha256 : str, optional
        Where the mesh came from, for the summary.
    label : str, optional
        The name used in messages (default: ``source_file`` or ``name``).
    up : str
        The model axis that points up (``+x -x +y -y +z -z``); it is turned to +z before scaling.
    repair : bool
        Rebuild an open or non-manifold surface with MeshFix first (see the module docstring).

    Returns
    -------
    LoadedMesh

    Raises
    ------
    BadInputError
        One line naming the file, the problem and what to try (e.g. ``repair``).
    """
    label = label or source_file or name
    _check_size(size)
    rotation = up_rotation(up)
    report: RepairReport | None = None
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"), _quiet_trimesh():
            warnings.simplefilter("ignore")
            report_merge = not (source_file or "").lower().endswith(".stl") and not _has_uv(mesh)
            if repair:
                mesh, report = _meshfix(mesh, label)
                report_merge = report_merge and not report.repaired
            checked, repairs = _check_and_repair(mesh, label, report_merge)
    except (BadInputError, MemoryError):
        raise
    except Exception as exc:  # never show a trimesh/numpy traceback for a bad mesh
        raise BadInputError(f"{label}: cannot check the mesh: {_one_line(exc)} "
                            f"(open it in a mesh editor and export it again)") from exc

    if up != "+z":
        checked.apply_transform(_homogeneous(rotation))
        repairs.append(f"turned the model so that its {up} axis points up (+z)")
    extents = tuple(float(e) for e in checked.extents)
    scale = 1.0
    if size is not None:
        scale = float(size) / max(extents)
        checked.apply_scale(scale)
    if report is not None:
        report = report.scaled(scale)
        repairs.insert(0, report.sentence())
    sentences = tuple(r(scale) if callable(r) else r for r in repairs)
    losses = tuple(f"{label}: {r(scale)} (use the file as intended by uniting or joining its bodies in a mesh "
                   f"editor)" for r in repairs if isinstance(r, _Loss))
    return LoadedMesh(mesh=checked, name=name, source_file=source_file, sha256=sha256,
                      repairs=sentences, scale=scale, original_extents=extents,  # type: ignore[arg-type]
                      up=up, repair=report, warnings=losses)


def up_rotation(up: str) -> np.ndarray:
    """The proper rotation (3x3 integer matrix, determinant +1) that turns axis ``up`` into +z.

    +z gives the identity, -z a half turn about x, any other axis a quarter turn about ``up x z``.

    Raises
    ------
    BadInputError
        For a name that is not one of :data:`UP_AXES`.
    """
    if up not in UP_AXES:
        raise BadInputError(f"{param('up', repr(up))}: use one of {' '.join(UP_AXES)} (the model axis that "
                            f"points up)")
    a = direction_vector(up)
    z = np.array([0, 0, 1], dtype=np.int64)
    if (a == z).all():
        return np.eye(3, dtype=np.int64)
    if (a == -z).all():
        return np.diag([1, -1, -1]).astype(np.int64)
    k = np.cross(a, z)  # a unit vector, since a is perpendicular to z
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]], dtype=np.int64)
    return np.eye(3, dtype=np.int64) + cross + cross @ cross  # Rodrigues for a quarter turn


def _homogeneous(rotation: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    return out


def _meshfix(mesh: trimesh.Trimesh, label: str) -> tuple[trimesh.Trimesh, RepairReport]:
    """Rebuild an open or non-manifold surface with MeshFix; a closed manifold mesh is returned as it is.

    Raises
    ------
    BadInputError
        When MeshFix is missing, or cannot make one closed solid of the surface.
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1:] != (3,) or faces.ndim != 2 or faces.shape[1:] != (3,) \
            or len(faces) == 0 or not np.isfinite(vertices).all() or faces.min() < 0 or faces.max() >= len(vertices):
        return mesh, RepairReport(repaired=False)  # the checks that follow refuse it with their own reason
    merged = _merge_exact(vertices, faces)
    merged.merge_vertices()
    open_edges, shared_edges = _edge_problems(merged)
    if open_edges == 0 and shared_edges == 0:
        return mesh, RepairReport(repaired=False)
    try:
        import pymeshfix
    except ImportError:  # pragma: no cover - a dependency
        raise BadInputError(f"{label}: {param('repair')} needs the pymeshfix package (pip install pymeshfix)") from None
    holes = _count_holes(merged) if open_edges else 0
    components = _component_count(merged)
    fixer = pymeshfix.MeshFix(np.asarray(merged.vertices, dtype=np.float64),
                              np.asarray(merged.faces, dtype=np.int32))
    fixer.repair(joincomp=False, remove_smallest_components=True)
    points, new_faces = np.asarray(fixer.points, dtype=np.float64), np.asarray(fixer.faces, dtype=np.int64)
    fixed = trimesh.Trimesh(vertices=points, faces=new_faces.reshape(-1, 3), process=False)
    if len(fixed.faces) < 4 or _edge_problems(fixed) != (0, 0):
        raise BadInputError(
            f"{label}: {param('repair')} could not turn the surface into one closed solid (MeshFix kept "
            f"{len(fixed.faces)} of {len(faces)} triangles: the file is loose triangles rather than a surface "
            f"around a volume); model it as a closed solid in a mesh editor")
    centroid = merged.vertices.mean(axis=0)
    before = _signed_volume(trimesh.Trimesh(merged.vertices - centroid, merged.faces, process=False))
    after = _signed_volume(fixed)
    if after < 0:
        fixed.invert()
        after = -after
        before = -before
    report = RepairReport(repaired=True, holes_closed=holes, open_edges=open_edges, non_manifold_edges=shared_edges,
                          components_dropped=max(components - _component_count(fixed), 0), faces_before=len(faces),
                          faces_after=len(fixed.faces), area_before=float(merged.area), area_after=float(fixed.area),
                          volume_before=before, volume_after=after)
    return fixed, report


def winding_number(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Generalised winding number of each point with respect to a closed mesh (solid-angle sum / 4 pi).

    About 1 inside an outward-wound body, 0 outside, -1 inside an inverted one; exact for closed meshes.
    """
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    tri = mesh.triangles
    out = np.empty(len(points))
    for n, p in enumerate(points):
        a, b, c = (tri[:, k] - p for k in range(3))
        la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
        det = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la
               + np.einsum("ij,ij->i", c, a) * lb)
        out[n] = 2.0 * np.arctan2(det, den).sum() / (4.0 * np.pi)
    return out


# ----------------------------------------------------------------------------------------------- checks


def _check_and_repair(source: trimesh.Trimesh, label: str,
                      report_merge: bool) -> tuple[trimesh.Trimesh, list[str]]:
    """The checks in order; returns a new mesh and the repair sentences.

    ``report_merge`` is False for STL (every triangle has its own corners) and for textured meshes (UV
    seams split vertices on load), where merging is routine rather than a repair. Entries of the returned
    list may be callables of the final scale, for sentences that quote sizes.
    """
    repairs: list[str] = []
    vertices = np.asarray(source.vertices, dtype=np.float64)
    faces = np.asarray(source.faces, dtype=np.int64)
    if len(faces) == 0:
        raise BadInputError(f"{label}: the mesh has no triangles (export the model again)")
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        per = vertices.shape[1] if vertices.ndim == 2 else 1
        raise BadInputError(f"{label}: vertices have {per} coordinates instead of 3 (some vertex lines are "
                            f"incomplete); export the model again")
    if faces.ndim != 2 or faces.shape[1] != 3:
        per = faces.shape[1] if faces.ndim == 2 else 1
        raise BadInputError(f"{label}: faces have {per} corners instead of 3; export the model again")
    bad = int((~np.isfinite(vertices).all(axis=1)).sum())
    if bad:
        what = "1 vertex has" if bad == 1 else f"{bad} vertices have"
        raise BadInputError(f"{label}: {what} NaN or infinite coordinates "
                            f"(export the model again, or repair it in a mesh editor)")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise BadInputError(f"{label}: faces refer to vertices that do not exist "
                            f"(export the model again)")

    before = int(np.count_nonzero(np.bincount(faces.ravel(), minlength=len(vertices))))
    mesh = _merge_exact(vertices, faces)
    # trimesh merges within an absolute tolerance (1e-8): a model of 1e-8 mm would collapse to a point and
    # one of 1e11 mm loses its precision. Far outside 1e-3..1e6 the merge works on the model scaled by a power
    # of two (exact), so the size of a model never decides its shape; --size then scales it as wanted.
    span = float(np.ptp(mesh.vertices, axis=0).max()) if len(mesh.vertices) else 0.0
    unit = 1.0 if span == 0 or 1e-3 <= span <= 1e6 else 2.0 ** float(np.round(np.log2(span / 100.0)))
    if unit != 1.0:
        mesh.vertices = mesh.vertices / unit
    mesh.merge_vertices(merge_tex=True, merge_norm=True)  # then within trimesh's tolerance
    if unit != 1.0:
        mesh.vertices = mesh.vertices * unit
    merged = before - len(mesh.vertices)
    if merged > 0 and report_merge:
        repairs.append(f"merged {_plural(merged, 'duplicate vertex', 'duplicate vertices')}")

    extents = mesh.extents
    longest = float(extents.max())
    if longest <= 0 or float(extents.min()) <= 1e-9 * longest:
        raise BadInputError(f"{label}: the mesh is flat ({_fmt_extents(extents)}), so it encloses no volume "
                            f"(give it thickness, e.g. with Blender's Solidify modifier)")

    mesh = _close_holes(mesh, label, repairs)

    if not mesh.is_winding_consistent:
        old = mesh.faces.copy()
        trimesh.repair.fix_winding(mesh)
        if not mesh.is_winding_consistent:
            raise BadInputError(f"{label}: the faces cannot be oriented consistently (the surface is "
                                f"one-sided, like a Moebius strip); {_MANIFOLD_HINT}")
        changed = int((mesh.faces != old).any(axis=1).sum())
        repairs.append(f"fixed winding of {_plural(changed, 'face')}")

    mesh = _one_body(mesh, label, repairs)

    volume = _signed_volume(mesh)
    if not np.isfinite(volume) or volume <= 1e-12 * longest**3:
        raise BadInputError(f"{label}: the mesh encloses no volume ({volume:.3g} mm^3 in a "
                            f"{_dims(extents)} box); give it thickness in a mesh editor")
    if _edge_problems(mesh) != (0, 0) or not mesh.is_winding_consistent:
        raise BadInputError(f"{label}: the repaired mesh is still not a closed volume ({_MANIFOLD_HINT})")
    return mesh, repairs


def _close_holes(mesh: trimesh.Trimesh, label: str, repairs: list[str]) -> trimesh.Trimesh:
    """Refuse edges shared by more than two faces; fill holes only when they are tiny."""
    open_edges, shared_edges = _edge_problems(mesh)
    if shared_edges:
        joined, pairs = _drop_back_to_back(mesh)
        if pairs and _edge_problems(joined)[1] == 0:
            repairs.append(f"joined touching bodies: removed {_plural(pairs, 'pair')} of back-to-back faces")
            mesh = joined
            open_edges, shared_edges = _edge_problems(mesh)
    if shared_edges:
        also = f" and {_plural(open_edges, 'open edge')}" if open_edges else ""
        verb = "is" if shared_edges == 1 else "are"
        raise BadInputError(f"{label}: the mesh is not manifold: {_plural(shared_edges, 'edge')} {verb} shared "
                            f"by more than two faces{also} ({_MANIFOLD_HINT})")
    if not open_edges:
        return mesh
    holes = _count_holes(mesh)
    patched = mesh.copy()
    faces_before, area_before = len(patched.faces), float(patched.area)
    trimesh.repair.fill_holes(patched)
    added_area = float(patched.area_faces[faces_before:].sum())
    if (patched.is_watertight and _edge_problems(patched) == (0, 0)
            and added_area <= SMALL_HOLE_AREA * area_before):
        repairs.append(f"filled {_plural(holes, 'small hole')} ({_plural(open_edges, 'open edge')})")
        return patched
    raise BadInputError(f"{label}: the mesh is not watertight: {_plural(open_edges, 'open edge')} around "
                        f"{_plural(holes, 'hole')} ({_HOLE_HINT})")


def _one_body(mesh: trimesh.Trimesh, label: str, repairs: list[str]) -> trimesh.Trimesh:
    """Orient each body outward, drop cavity shells, unite bodies that overlap, keep the largest."""
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    if labels.max() == 0:
        if _signed_volume(mesh) < 0:
            mesh.invert()
            repairs.append("mesh was inside out (negative volume): flipped all its faces")
        return mesh

    order = np.argsort(labels, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(labels[order])) + 1)
    bodies = list(mesh.submesh(groups, append=False, only_watertight=False))
    volumes = np.array([_signed_volume(b) for b in bodies])
    if (volumes < 0).all():
        for b in bodies:
            b.invert()
        volumes = -volumes
        repairs.append("mesh was inside out (negative volume): flipped all its faces")

    positive = [b for b, v in zip(bodies, volumes) if v > 0]
    kept, cavities, flipped = list(positive), 0, 0
    outer = trimesh.util.concatenate(positive) if positive else None
    for body, vol in zip(bodies, volumes):
        if vol > 0:
            continue
        face = int(np.argmax(body.area_faces))
        probe = body.triangles_center[face] + body.face_normals[face] * 1e-6 * float(body.scale)
        if outer is not None and winding_number(outer, probe)[0] > 0.5:
            cavities += 1  # an inner shell wound inward: a void, which the solid puzzle fills
            continue
        body.invert()
        kept.append(body)
        flipped += 1
    if flipped:
        repairs.append(f"turned {_plural(flipped, 'inside-out body', 'inside-out bodies')} right side out")
    if cavities:
        shells = "shell" if cavities == 1 else "shells"
        repairs.append(f"filled {_plural(cavities, 'enclosed cavity', 'enclosed cavities')} "
                       f"(removed the inner {shells})")

    kept = _unite_overlapping(kept, repairs)
    if len(kept) == 1:
        return kept[0]
    volumes = np.array([_signed_volume(b) for b in kept])
    best = int(np.argmax(volumes))
    count, largest = len(kept), float(volumes[best])
    share = 1.0 - largest / float(volumes[volumes > 0].sum())
    repairs.append(_Loss(lambda scale: f"{count} separate bodies: kept the largest ({largest * scale**3:.4g} mm^3), "
                                       f"dropped {count - 1} with {100 * share:.3g}% of the volume"))
    return kept[best]


class _Loss:
    """A repair sentence (a callable of the final scale) for a repair that lost part of the model."""

    def __init__(self, sentence) -> None:
        self.sentence = sentence

    def __call__(self, scale: float) -> str:
        return self.sentence(scale)


def _unite_overlapping(bodies: list[trimesh.Trimesh], repairs: list[str]) -> list[trimesh.Trimesh]:
    """Union (manifold3d) every group of bodies whose bounding boxes meet; report the groups that merged."""
    if len(bodies) < 2:
        return bodies
    import manifold3d
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    lo = np.array([b.bounds[0] for b in bodies])
    hi = np.array([b.bounds[1] for b in bodies])
    tol = 1e-9 * float(np.max(hi - lo))
    pairs = [(i, j) for i in range(len(bodies))  # one row at a time: thousands of fragments stay cheap
             for j in np.flatnonzero(((lo[i] <= hi + tol) & (lo <= hi[i] + tol)).all(axis=1))]
    rows, cols = np.array(pairs).T
    n_groups, group = connected_components(coo_matrix((np.ones(len(rows)), (rows, cols)),
                                                      shape=(len(bodies),) * 2), directed=False)
    result: list[trimesh.Trimesh] = []
    united_in = united_out = 0
    for g in range(n_groups):
        members = [bodies[i] for i in np.flatnonzero(group == g)]
        if len(members) == 1:
            result.extend(members)
            continue
        solids = [manifold3d.Manifold(manifold3d.Mesh64(vert_properties=np.asarray(b.vertices, np.float64),
                                                        tri_verts=np.asarray(b.faces, np.uint64)))
                  for b in members]
        if any(s.status() != manifold3d.Error.NoError for s in solids):
            result.extend(members)
            continue
        parts = manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add).decompose()
        if len(parts) >= len(members):
            result.extend(members)  # boxes meet but the bodies do not: keep the original triangles
            continue
        united_in += len(members)
        united_out += len(parts)
        for part in parts:
            out = part.to_mesh64()
            result.append(trimesh.Trimesh(vertices=np.asarray(out.vert_properties)[:, :3],
                                          faces=np.asarray(out.tri_verts, dtype=np.int64), process=True))
    if united_in:
        into = "" if united_out == 1 else f" into {united_out}"
        repairs.append(f"{united_in} overlapping bodies united{into}")  # united_in >= 2
    return result


# ---------------------------------------------------------------------------------------------- helpers


def _merge_exact(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """A mesh whose bit-identical vertices are merged (STL repeats every corner); cheaper than trimesh's
    tolerant merge on millions of corners, which then runs on the much smaller result."""
    order = np.lexsort((vertices[:, 2], vertices[:, 1], vertices[:, 0]))
    ordered = vertices[order]
    new = np.ones(len(ordered), dtype=bool)
    new[1:] = (ordered[1:] != ordered[:-1]).any(axis=1)
    ids = np.empty(len(vertices), dtype=np.int64)
    ids[order] = np.cumsum(new) - 1
    mesh = trimesh.Trimesh(vertices=ordered[new], faces=ids[faces], process=False)
    mesh.remove_unreferenced_vertices()
    return mesh


def _signed_volume(mesh: trimesh.Trimesh) -> float:
    """Enclosed volume (negative when wound inward); cheaper than trimesh's full mass properties."""
    tri = mesh.triangles
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def _edge_problems(mesh: trimesh.Trimesh) -> tuple[int, int]:
    """(edges used by one face, edges used by more than two faces)."""
    edges = np.sort(np.asarray(mesh.faces, dtype=np.int64)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = np.sort(edges[:, 0] * (int(edges.max()) + 1) + edges[:, 1])
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[starts, len(key)])
    return int((counts == 1).sum()), int((counts > 2).sum())


def _drop_back_to_back(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, int]:
    """Remove pairs of faces on the same three vertices with opposite winding.

    Such a pair is a wall of zero thickness: the contact face between two touching bodies, or a fin.
    Removing it leaves the enclosed volume unchanged and joins the bodies. Returns (mesh, pairs removed).
    """
    faces = np.asarray(mesh.faces, dtype=np.int64)
    order = np.argsort(faces, axis=1)
    # a face is an even or odd permutation of its sorted corners: that is its winding
    odd = ((order[:, 0] > order[:, 1]).astype(int) + (order[:, 0] > order[:, 2])
           + (order[:, 1] > order[:, 2])) % 2 == 1
    _, group, counts = np.unique(np.sort(faces, axis=1), axis=0, return_inverse=True, return_counts=True)
    group = group.ravel()
    drop = np.zeros(len(faces), dtype=bool)
    repeated = np.flatnonzero(counts[group] > 1)
    repeated = repeated[np.argsort(group[repeated], kind="stable")]
    cuts = np.flatnonzero(np.diff(group[repeated])) + 1
    for members in np.split(repeated, cuts) if len(repeated) else []:
        evens, odds = members[~odd[members]], members[odd[members]]
        k = min(len(evens), len(odds))
        drop[evens[:k]] = drop[odds[:k]] = True
    if not drop.any():
        return mesh, 0
    kept = trimesh.Trimesh(vertices=mesh.vertices.copy(), faces=faces[~drop], process=False)
    kept.remove_unreferenced_vertices()
    return kept, int(drop.sum()) // 2


def _component_count(mesh: trimesh.Trimesh) -> int:
    """Number of face-connected components."""
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    return int(labels.max()) + 1 if len(labels) else 0


def _count_holes(mesh: trimesh.Trimesh) -> int:
    """Number of connected loops of open edges."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    groups = trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)
    edges = mesh.edges_sorted[groups]
    nodes, inverse = np.unique(edges, return_inverse=True)
    inverse = inverse.reshape(-1, 2)
    graph = coo_matrix((np.ones(len(inverse)), (inverse[:, 0], inverse[:, 1])), shape=(len(nodes),) * 2)
    return int(connected_components(graph, directed=False)[0])


@contextmanager
def _quiet_trimesh() -> Iterator[None]:
    """Mute trimesh's log while it reads and repairs: it logs parse failures with tracebacks, which we
    turn into one line of our own."""
    logger = logging.getLogger("trimesh")
    level = logger.level
    logger.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        logger.setLevel(level)


def _printable(text: str) -> str:
    """``text`` with undecodable file-name bytes (surrogate escapes) replaced by U+FFFD."""
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "replace")


def _trimesh_source(path: Path, data: bytes):
    """The path for trimesh, or the bytes when the name is not valid UTF-8 (trimesh cannot open such names;
    a glTF or OBJ read from bytes loses its side files, which only matters for such odd names)."""
    import io

    try:
        str(path).encode("utf-8")
    except UnicodeEncodeError:
        return io.BytesIO(data)
    return str(path)


class _FolderResolver(trimesh.resolvers.FilePathResolver):
    """Side files (glTF buffers and images, OBJ materials) opened like the model itself: only regular files
    inside the model's folder, at most :data:`MAX_FILE_BYTES` each, never blocking on a FIFO."""

    def __init__(self, source: str):
        import os

        super().__init__(os.path.realpath(source))

    def get(self, name: str) -> bytes:
        from ..safe_paths import read_inside

        return read_inside(self.parent, name.strip(), limit=MAX_FILE_BYTES)

    def namespaced(self, namespace: str) -> "_FolderResolver":
        raise ValueError(f"{namespace}: side files in other folders are not read")

    def write(self, name: str, data) -> None:
        raise ValueError(f"{name}: loading a model writes no files")


def _check_declared_sizes(label: str, ext: str, data: bytes) -> None:
    """Refuse a 3MF (zip) or glTF/GLB whose declared unpacked sizes exceed :data:`MAX_UNPACKED_BYTES`, before
    anything is unpacked (a few-MB zip bomb can declare gigabytes)."""
    import io
    import json
    import struct
    import zipfile

    limit = f"the {_bytes(MAX_UNPACKED_BYTES)} limit for a model"
    if ext == ".3mf":
        try:
            with zipfile.ZipFile(io.BytesIO(data)) as archive:
                members = archive.infolist()
        except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
            raise BadInputError(f"{label}: cannot read the file as 3MF: not a zip archive ({_one_line(exc)}); export "
                                f"the model again") from exc
        total = sum(max(int(m.file_size), 0) for m in members)
        if total > MAX_UNPACKED_BYTES or len(members) > 100_000:
            raise BadInputError(f"{label}: the archive declares {_bytes(total)} unpacked in {len(members)} files, "
                                f"above {limit} (a zip bomb?); export the model again, simplified")
        return
    if ext not in (".glb", ".gltf"):
        return
    document = None
    if ext == ".glb" or data[:4] == b"glTF":
        if len(data) < 20 or data[:4] != b"glTF":
            raise BadInputError(f"{label}: cannot read the file as GLB: no glTF header; export the model again")
        declared, = struct.unpack_from("<I", data, 8)
        chunk, kind = struct.unpack_from("<II", data, 12)
        if declared > len(data) or kind != 0x4E4F534A or 20 + chunk > len(data):
            raise BadInputError(f"{label}: the GLB header declares {_bytes(max(declared, 20 + chunk))} but the file "
                                f"has {_bytes(len(data))} (truncated or damaged); export the model again")
        text = data[20:20 + chunk]
    else:
        text = data
    try:
        document = json.loads(text)
    except (ValueError, RecursionError):
        return  # trimesh reports an unreadable document in its own words
    if not isinstance(document, dict):
        return
    sizes = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
    total = 0.0
    for accessor in document.get("accessors") or []:
        if isinstance(accessor, dict):
            count = accessor.get("count", 0)
            count = count if isinstance(count, (int, float)) and count > 0 else 0
            total += float(count) * sizes.get(accessor.get("type"), 16) * 4
    for buffer in document.get("buffers") or []:
        if isinstance(buffer, dict) and isinstance(buffer.get("byteLength"), (int, float)):
            total += max(float(buffer["byteLength"]), 0.0)
    if total > MAX_UNPACKED_BYTES:
        raise BadInputError(f"{label}: its buffers and accessors declare {_bytes(int(total))}, above {limit}; export "
                            f"the model again, simplified")


def _bytes(count: int) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB"):
        if count < 1024 or unit == "TiB":
            return f"{count} {unit}" if unit == "bytes" else f"{count:.1f} {unit}"
        count /= 1024
    return f"{count} bytes"


def _check_stl_bytes(label: str, data: bytes) -> None:
    """Catch truncated or corrupt binary STL files, which trimesh reads as an empty mesh."""
    if len(data) >= 84:
        count = int(np.frombuffer(data[80:84], dtype="<u4")[0])
        if len(data) == 84 + 50 * count:
            return
    if data.lstrip()[:5].lower() == b"solid":
        return  # ASCII STL; trimesh parses it
    if len(data) < 84:
        raise BadInputError(f"{label}: not a valid STL file: {len(data)} bytes is shorter than a binary STL "
                            f"header (84 bytes); export the model again")
    expected = 84 + 50 * count
    raise BadInputError(f"{label}: truncated or corrupt binary STL: the header announces {count} triangles "
                        f"({expected} bytes) but the file has {len(data)} bytes; export the model again")


def _check_size(size: float | None) -> None:
    if size is None:
        return
    try:
        value = float(size)
    except (TypeError, ValueError):
        raise BadInputError(f"{param('size')} must be a number of millimetres, got {size!r}") from None
    if not np.isfinite(value) or value <= 0:
        raise BadInputError(f"{param('size')} must be a positive number of millimetres, got {size}")


def _plural(count: int, noun: str, plural: str | None = None) -> str:
    return f"{count} {noun}" if count == 1 else f"{count} {plural or noun + 's'}"


def _has_uv(mesh: trimesh.Trimesh) -> bool:
    return getattr(getattr(mesh, "visual", None), "uv", None) is not None


def _one_line(exc: BaseException, limit: int = 160) -> str:
    """The exception's message on one line, shortened; prefixed by its type when it is a bare word."""
    text = " ".join(str(exc).split())
    if " " not in text:
        text = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _dims(extents: np.ndarray) -> str:
    return " x ".join(f"{float(e):.4g}" for e in extents)


def _fmt_extents(extents: np.ndarray) -> str:
    return "extents " + _dims(extents)


def _format_list() -> str:
    names = sorted(set(SUPPORTED_FORMATS.values()), key=list(SUPPORTED_FORMATS.values()).index)
    return ", ".join(names[:-1]) + " or " + names[-1]
