"""Exact B-rep solids of the eroded pieces (build123d / OCP), one planar face per flat region.

The shell is built straight from the merged planar polygons of :func:`interlock.solids.erosion.piece_polygons`:
every vertex and every edge is made once and shared by the two faces that meet there, so the shell is
closed without sewing and without a boolean. This is exact (the same coordinates as the parametric boxes)
and takes milliseconds per piece, where fusing boxes or voxels would take seconds.

Cost (issue 19, 100-piece cube 25^3): OCCT's ``BRepCheck_Analyzer`` took more than half of the solid stage
(about 85 ms a piece), so a built solid is checked on its integer polygon loops instead
(:func:`_closed_surface_error`: every edge run once in each direction), and :func:`solid_from_polygons`
takes the polygons the piece's mesh was made from, so the pipeline extracts them once per piece.
Importing build123d costs about 5 s of CPU (it loads far more than OCP), so this module builds and returns
plain OCP shapes (:func:`shape_from_polygons`, used by the export job and the STEP writer) and imports
build123d only in the functions that promise a build123d ``Solid`` (:func:`solid_from_polygons`,
:func:`piece_solid`, :func:`puzzle_solids`). OCP shapes do not pickle by themselves, so this module
registers the same reduction build123d registers when it is imported (OCCT's binary shape format,
lossless), for solids built in worker processes (:mod:`interlock.parallel`). Faces are made with
``BRep_Builder`` on a ``Geom_Plane`` (the shape ``BRepBuilderAPI_MakeFace(plane, wire, inside=True)`` makes,
at a third of its cost: about half of the B-rep stage was that class).
"""

from __future__ import annotations

import copyreg
import io
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike
from OCP.BinTools import BinTools
from OCP.BRep import BRep_Builder
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeVertex
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.Geom import Geom_Plane
from OCP.gp import gp_Dir, gp_Pln, gp_Pnt
from OCP.Precision import Precision
from OCP.TopoDS import TopoDS, TopoDS_Face, TopoDS_Shape, TopoDS_Shell, TopoDS_Solid, TopoDS_Wire
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..puzzle import Puzzle
from .erosion import PolygonFace, contact_fills, piece_polygons, shoelace

if TYPE_CHECKING:
    from build123d import Solid

__all__ = ["occ_shape", "piece_shape", "piece_solid", "puzzle_solids", "shape_from_polygons", "shape_is_valid",
           "solid_from_polygons"]


def _solid_from_bytes(data: bytes) -> TopoDS_Solid:
    shape = TopoDS_Shape()
    BinTools.Read_s(shape, io.BytesIO(data))
    return TopoDS.Solid(shape)


def _reduce_solid(solid: TopoDS_Solid) -> tuple:
    buffer = io.BytesIO()
    BinTools.Write_s(solid, buffer)
    return _solid_from_bytes, (buffer.getvalue(),)


copyreg.pickle(TopoDS_Solid, _reduce_solid)  # solids come back from worker processes

#: Tolerance of the faces (OCCT's confusion distance, what BRepBuilderAPI gives its vertices, edges, faces).
_TOLERANCE = Precision.Confusion_s()


def _face_components(n_vertices: int, faces: list[PolygonFace]) -> np.ndarray:
    """Label of the connected surface (shell) each face belongs to; faces of one shell share vertices."""
    rows, cols = [], []
    for i, f in enumerate(faces):
        ids = np.concatenate(f.loops)
        rows.append(np.full(len(ids), i))
        cols.append(ids)
    r, c = np.concatenate(rows), np.concatenate(cols)
    n_f = len(faces)
    # bipartite face-vertex graph: faces are nodes 0..n_f-1, vertices n_f..
    g = coo_matrix((np.ones(len(r)), (r, c + n_f)), shape=(n_f + n_vertices, n_f + n_vertices))
    _, labels = connected_components(g, directed=False)
    return labels[:n_f]


def _signed_volume_term(vertices: np.ndarray, face: PolygonFace) -> float:
    """This face's share of the enclosed signed volume (divergence theorem): (n . p) * area / 3.

    Positive sums mark an outer shell, negative ones the shell of an enclosed cavity.
    """
    u, v = (face.axis + 1) % 3, (face.axis + 2) % 3
    area = sum(shoelace(vertices[ids, u], vertices[ids, v]) for ids in face.loops)
    # loops run counter-clockwise seen from outside, so in (u, v) the signed area already carries the normal
    return float(vertices[face.loops[0][0], face.axis]) * area / 3.0


def _shell_faces(vertices: np.ndarray, faces: list[PolygonFace]):
    """OCP faces of a polygon surface, with one shared TopoDS_Vertex / TopoDS_Edge per vertex / edge."""
    builder = BRep_Builder()
    topo_vertices: dict[int, object] = {}
    edges: dict[tuple[int, int], object] = {}
    points = np.asarray(vertices, dtype=np.float64).tolist()  # Python floats, the same values

    def vertex(i: int):
        v = topo_vertices.get(i)
        if v is None:
            v = BRepBuilderAPI_MakeVertex(gp_Pnt(*points[i])).Vertex()
            topo_vertices[i] = v
        return v

    def edge(a: int, b: int):
        key = (a, b) if a < b else (b, a)
        e = edges.get(key)
        if e is None:
            e = BRepBuilderAPI_MakeEdge(vertex(key[0]), vertex(key[1])).Edge()
            edges[key] = e
        return e if a == key[0] else e.Reversed()

    out = []
    for f in faces:
        wires = []
        for ids in f.loops:
            w = TopoDS_Wire()
            builder.MakeWire(w)
            ids = np.asarray(ids, dtype=np.int64).tolist()
            for a, b in zip(ids, ids[1:] + ids[:1]):
                builder.Add(w, edge(a, b))
            w.Closed(True)
            wires.append(w)
        n = f.normal_vector
        plane = Geom_Plane(gp_Pln(gp_Pnt(*points[int(f.loops[0][0])]), gp_Dir(*(float(t) for t in n))))
        # the face straight from the builder, as BRepBuilderAPI_MakeFace(plane, wire, inside=True) makes it
        # (same plane, tolerance and wires; that class costs a quarter of a millisecond a face on top)
        face = TopoDS_Face()
        builder.MakeFace(face, plane, _TOLERANCE)
        for wire in wires:
            builder.Add(face, wire)
        out.append(face)
    return out


def occ_shape(shape):
    """The OCP shape of ``shape``: an OCP ``TopoDS_Shape`` itself, or the one a build123d object wraps."""
    return getattr(shape, "wrapped", shape)


def shape_is_valid(shape) -> bool:
    """BRepCheck_Analyzer's verdict on an OCP shape (or a build123d object wrapping one)."""
    return bool(BRepCheck_Analyzer(occ_shape(shape)).IsValid())


def _closed_surface_error(faces: list[PolygonFace]) -> str | None:
    """Why the polygon loops do not bound a closed, consistently oriented surface (None when they do).

    The surface is closed and oriented exactly when every directed edge ``(a, b)`` of the loops occurs once
    and its reverse ``(b, a)`` occurs once too: each edge is then shared by two faces that run it in opposite
    directions. This is the property the shared vertices and edges of :func:`_shell_faces` rely on; it is
    checked on the integer loops, which costs microseconds where OCCT's ``BRepCheck_Analyzer`` costs tens of
    milliseconds per piece (the analyzer's verdict on the pieces is covered by the tests).
    """
    if not faces:
        return "it has no faces"
    heads, tails = [], []
    for f in faces:
        for ids in f.loops:
            ids = np.asarray(ids, dtype=np.int64)
            if len(ids) < 3:
                return "a face loop has fewer than three corners"
            heads.append(ids)
            tails.append(np.roll(ids, -1))
    a, b = np.concatenate(heads), np.concatenate(tails)
    if np.any(a == b):
        return "a face loop repeats a corner"
    span = int(max(a.max(), b.max())) + 1
    forward = np.sort(a * span + b)
    backward = np.sort(b * span + a)
    if np.any(forward[1:] == forward[:-1]):
        return "an edge is run twice in the same direction"
    if not np.array_equal(forward, backward):
        return "an edge is not shared by two faces"
    return None


def shape_from_polygons(vertices: np.ndarray, faces: list[PolygonFace], cell_count: int) -> TopoDS_Solid:
    """The B-rep solid (an OCP ``TopoDS_Solid``) of the indexed polygon surface ``(vertices, faces)`` of
    :func:`piece_polygons` for a piece of ``cell_count`` cells (the count only words the errors); see
    :func:`piece_solid`.

    Built from the same polygons as the piece's mesh, so a caller that has both shares one extraction.
    Raises ValueError when the surface falls apart into several solids (cells not 6-connected) or is not a
    closed, consistently oriented surface.
    """
    labels = _face_components(len(vertices), faces)
    volumes = np.zeros(int(labels.max()) + 1)
    np.add.at(volumes, labels, [_signed_volume_term(vertices, f) for f in faces])
    parts = int((volumes > 0).sum())
    if parts != 1:
        raise ValueError(
            f"a piece with {cell_count} cells erodes into {parts} separate parts: its cells are not "
            "6-connected (some meet only along an edge or at a corner)"
        )
    problem = _closed_surface_error(faces)
    if problem is not None:
        raise ValueError(f"the B-rep of a piece with {cell_count} cells is not valid: {problem}")
    builder = BRep_Builder()
    occ_faces = _shell_faces(vertices, faces)
    solid = TopoDS_Solid()
    builder.MakeSolid(solid)
    # the outer shell first, then the shells of enclosed cavities (negative signed volume)
    for comp in np.argsort(-volumes, kind="stable"):
        shell = TopoDS_Shell()
        builder.MakeShell(shell)
        for i in np.flatnonzero(labels == comp):
            builder.Add(shell, occ_faces[i])
        shell.Closed(True)
        builder.Add(solid, shell)
    # oriented by construction: every face lies on a plane with its outward normal and its outer loop runs
    # counter-clockwise seen from outside (cavity faces face into the cavity), so OCCT's OrientClosedSolid
    # (a point classification per solid, a fifth of the stage) has nothing to turn; the tests check the
    # volume and BRepCheck's verdict, cavities included
    return solid


def solid_from_polygons(vertices: np.ndarray, faces: list[PolygonFace], cell_count: int) -> Solid:
    """:func:`shape_from_polygons` as a build123d ``Solid`` (same errors)."""
    from build123d import Solid

    return Solid(shape_from_polygons(vertices, faces, cell_count))


def piece_shape(cells: np.ndarray, pitch: float, clearance: float, origin: ArrayLike = (0.0, 0.0, 0.0),
                fills: ArrayLike | None = None) -> TopoDS_Solid:
    """The eroded piece as one valid OCP ``TopoDS_Solid`` in model coordinates (mm).

    ``fills`` (:func:`interlock.solids.erosion.contact_fills`) close the piece's self-contact slits.

    One closed outer shell (plus one per enclosed cavity, if the piece wraps around empty cells), one planar
    face per flat region, no internal faces. Raises ValueError when the cells are not 6-connected (the
    erosion would fall apart into several solids) or if the polygons do not close into a valid shell
    (:func:`shape_from_polygons`).
    """
    vertices, faces = piece_polygons(cells, pitch, clearance, origin, fills)
    return shape_from_polygons(vertices, faces, len(np.asarray(cells)))


def piece_solid(cells: np.ndarray, pitch: float, clearance: float, origin: ArrayLike = (0.0, 0.0, 0.0),
                fills: ArrayLike | None = None) -> Solid:
    """:func:`piece_shape` as a build123d ``Solid`` (same arguments and errors)."""
    from build123d import Solid

    return Solid(piece_shape(cells, pitch, clearance, origin, fills))


def puzzle_solids(puzzle: Puzzle, clearance: float) -> dict[int, Solid]:
    """Every piece of a puzzle as an eroded Solid in place, keyed by piece id 1..K."""
    fills = contact_fills(puzzle.labels)
    return {
        piece: piece_solid(puzzle.piece_voxels(piece), puzzle.pitch, clearance, puzzle.origin, fills.get(piece))
        for piece in range(1, puzzle.piece_count + 1)
    }
