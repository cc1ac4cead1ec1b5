"""Stage 1: read a mesh file, check that it encloses a volume, repair what is safe, scale it.

Everything that cannot be used raises :class:`~interlock.errors.BadInputError` with one line that names the
file, the problem with the number behind it, and what to try. Repairs that cannot change the intended shape
(merging split vertices, making the winding consistent, flipping an inside-out mesh, filling holes whose
patch is under 1% of the surface, uniting overlapping or touching bodies, keeping the largest of separate
bodies) are done and reported in
:attr:`LoadedMesh.repairs`, one sentence each.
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

__all__ = ["LoadedMesh", "SUPPORTED_FORMATS", "load_mesh", "prepare_mesh", "winding_number"]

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

#: Holes are filled only when the patch is at most this fraction of the surface area.
SMALL_HOLE_AREA = 0.01

_HOLE_HINT = "close the holes in a mesh editor, e.g. Meshmixer or Blender's 3D-Print toolbox"
_MANIFOLD_HINT = "repair it in a mesh editor, e.g. Blender's 3D-Print toolbox (Make Manifold) or Meshmixer"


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


def load_mesh(path: str | Path, size: float | None = None) -> LoadedMesh:
    """Read a mesh file (STL, OBJ, PLY, OFF, GLB/glTF, 3MF) and check it with :func:`prepare_mesh`.

    ``size`` scales the model uniformly so the longest side of its bounding box is ``size`` mm.
    """
    path = Path(path)
    label = path.name or str(path)
    _check_size(size)
    try:
        exists = path.exists()
    except (OSError, ValueError) as exc:
        raise BadInputError(f"{label}: cannot use this path: {_one_line(exc)}") from exc
    if not exists:
        raise BadInputError(f"{label}: file not found (check the path: {path})")
    if path.is_dir():
        raise BadInputError(f"{label}: is a directory, not a mesh file (give the path of one model file)")
    if not path.is_file():  # a pipe or a device would block or never end
        raise BadInputError(f"{label}: is not a regular file (a pipe or a device?); give the path of a model file")
    ext = path.suffix.lower()
    if ext not in SUPPORTED_FORMATS:
        shown = f"'{path.suffix}'" if path.suffix else "no extension"
        raise BadInputError(f"{label}: unsupported file type ({shown}); use one of {_format_list()}")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise BadInputError(f"{label}: cannot read the file: {_one_line(exc)}") from exc
    if not data:
        raise BadInputError(f"{label}: file is empty (0 bytes); export the model again")
    if ext == ".stl":
        _check_stl_bytes(label, data)

    fmt = SUPPORTED_FORMATS[ext]
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"), _quiet_trimesh():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(_trimesh_source(path, data), file_type=ext[1:], force="mesh", process=False)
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
                        sha256=hashlib.sha256(data).hexdigest(), label=label)


def prepare_mesh(mesh: trimesh.Trimesh, name: str, size: float | None = None, *,
                 source_file: str | None = None, sha256: str | None = None,
                 label: str | None = None) -> LoadedMesh:
    """Check and safely repair an in-memory mesh; the same checks :func:`load_mesh` makes.

    ``label`` is the name used in messages (default: ``source_file`` or ``name``). The input is not modified.
    """
    label = label or source_file or name
    _check_size(size)
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"), _quiet_trimesh():
            warnings.simplefilter("ignore")
            report_merge = not (source_file or "").lower().endswith(".stl") and not _has_uv(mesh)
            checked, repairs = _check_and_repair(mesh, label, report_merge)
    except (BadInputError, MemoryError):
        raise
    except Exception as exc:  # never show a trimesh/numpy traceback for a bad mesh
        raise BadInputError(f"{label}: cannot check the mesh: {_one_line(exc)} "
                            f"(open it in a mesh editor and export it again)") from exc

    extents = tuple(float(e) for e in checked.extents)
    scale = 1.0
    if size is not None:
        scale = float(size) / max(extents)
        checked.apply_scale(scale)
    sentences = tuple(r(scale) if callable(r) else r for r in repairs)
    return LoadedMesh(mesh=checked, name=name, source_file=source_file, sha256=sha256,
                      repairs=sentences, scale=scale, original_extents=extents)  # type: ignore[arg-type]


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
    mesh.merge_vertices(merge_tex=True, merge_norm=True)  # then within trimesh's tolerance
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
    repairs.append(lambda scale: f"{count} separate bodies: kept the largest ({largest * scale**3:.4g} mm^3), "
                                 f"dropped {count - 1}")
    return kept[best]


def _unite_overlapping(bodies: list[trimesh.Trimesh], repairs: list[str]) -> list[trimesh.Trimesh]:
    """Union (manifold3d) every group of bodies whose bounding boxes meet; report the groups that merged."""
    if len(bodies) < 2:
        return bodies
    import manifold3d
    from scipy.sparse.csgraph import connected_components
    from scipy.sparse import coo_matrix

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


def _count_holes(mesh: trimesh.Trimesh) -> int:
    """Number of connected loops of open edges."""
    from scipy.sparse.csgraph import connected_components
    from scipy.sparse import coo_matrix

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
