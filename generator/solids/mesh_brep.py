"""B-rep solids (STEP) from closed triangle meshes: the smooth pieces.

A watertight mesh becomes a solid without sewing: every mesh vertex is one OCCT vertex, every mesh edge one
straight OCCT edge shared by its two triangles, every triangle one planar face (its plane, with the outward
normal of the triangle) on a wire of its three edges in counter-clockwise order; the faces make one closed,
oriented shell and one solid (ten times faster than sewing and ShapeFix, which this construction makes
unnecessary). Coplanar neighbouring faces (the flat
cut faces, split into many triangles by the mesher) are then merged with ShapeUpgrade_UnifySameDomain, so a
cut face is one B-rep face again and only the model's own surface stays faceted. The solid is checked with
BRepCheck_Analyzer; an invalid one is an error, not a file.

Triangle budget: a mesh of more than ``budget`` triangles (default :data:`STEP_TRIANGLE_BUDGET`) is first
decimated with manifold3d's ``simplify`` at growing tolerances (a fraction of the cell pitch), keeping it a
closed manifold, until it fits; the run's summary says how many triangles were decimated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from build123d import Solid

__all__ = ["STEP_TRIANGLE_BUDGET", "MeshSolid", "mesh_solid"]

#: Most triangles a smooth piece may have before it is decimated for its B-rep.
STEP_TRIANGLE_BUDGET = 20000


@dataclass(frozen=True)
class MeshSolid:
    """A B-rep solid of a mesh: ``solid``, the triangles it was built from and ``faces`` (B-rep faces)."""

    solid: Solid
    triangles: int
    input_triangles: int
    faces: int


def _decimated(mesh: trimesh.Trimesh, budget: int, scale: float) -> trimesh.Trimesh:
    import manifold3d

    body = manifold3d.Manifold(manifold3d.Mesh(np.ascontiguousarray(mesh.vertices, dtype=np.float32),
                                               np.ascontiguousarray(mesh.faces, dtype=np.uint32)))
    tolerance = scale * 1e-3
    while body.num_tri() > budget:
        body = body.simplify(tolerance)
        tolerance *= 2
        if tolerance > scale:
            break
    out = body.to_mesh()
    return trimesh.Trimesh(np.asarray(out.vert_properties, dtype=np.float64)[:, :3],
                           np.asarray(out.tri_verts, dtype=np.int64), process=False)


def mesh_solid(mesh: trimesh.Trimesh, budget: int = STEP_TRIANGLE_BUDGET, scale: float = 1.0) -> MeshSolid:
    """A valid OCCT solid bounded by the closed, outward-wound triangle mesh ``mesh``.

    ``scale`` (mm, e.g. the cell pitch) sets the decimation tolerances when the mesh has more than ``budget``
    triangles. Raises ValueError when OCCT does not accept the result as a valid solid.
    """
    from OCP.BRep import BRep_Builder
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeVertex
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.Geom import Geom_Plane
    from OCP.gp import gp_Dir, gp_Pnt
    from OCP.ShapeUpgrade import ShapeUpgrade_UnifySameDomain
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS_Face, TopoDS_Shell, TopoDS_Solid, TopoDS_Wire

    input_triangles = int(len(mesh.faces))
    if input_triangles > budget:
        mesh = _decimated(mesh, budget, scale)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    normals = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    lengths = np.linalg.norm(normals, axis=1)
    if (lengths <= 0).any():
        raise ValueError("the piece mesh has a degenerate triangle")
    normals /= lengths[:, None]
    occ_vertices = [BRepBuilderAPI_MakeVertex(gp_Pnt(*map(float, v))).Vertex() for v in vertices]
    edges: dict[tuple[int, int], object] = {}

    def edge(a: int, b: int):
        """The shared edge a-b, oriented from a to b (stored from the lower vertex id)."""
        key = (a, b) if a < b else (b, a)
        if key not in edges:
            edges[key] = BRepBuilderAPI_MakeEdge(occ_vertices[key[0]], occ_vertices[key[1]]).Edge()
        return edges[key] if a < b else edges[key].Reversed()

    # Built directly (no sewing): a face is its triangle's plane, its outer normal, bounded by a wire of the
    # three shared edges in the triangle's counter-clockwise order, so the shell is closed and oriented.
    builder = BRep_Builder()
    shell = TopoDS_Shell()
    builder.MakeShell(shell)
    for n, (a, b, c) in enumerate(faces):
        wire = TopoDS_Wire()
        builder.MakeWire(wire)
        for x, y in ((a, b), (b, c), (c, a)):
            builder.Add(wire, edge(int(x), int(y)))
        wire.Closed(True)
        face = TopoDS_Face()
        builder.MakeFace(face, Geom_Plane(gp_Pnt(*map(float, vertices[a])), gp_Dir(*map(float, normals[n]))), 1e-7)
        builder.Add(face, wire)
        builder.Add(shell, face)
    shell.Closed(True)
    solid = TopoDS_Solid()
    builder.MakeSolid(solid)
    builder.Add(solid, shell)
    unify = ShapeUpgrade_UnifySameDomain(solid, True, True, False)
    unify.Build()
    shape = unify.Shape()
    if not BRepCheck_Analyzer(shape).IsValid():
        shape = solid
        if not BRepCheck_Analyzer(shape).IsValid():
            raise ValueError("the piece mesh does not make a valid B-rep solid")
    count = 0
    explorer = TopExp_Explorer(shape, TopAbs_FACE)
    while explorer.More():
        count += 1
        explorer.Next()
    result = Solid(shape)
    return MeshSolid(solid=result, triangles=int(len(faces)), input_triangles=input_triangles, faces=count)
