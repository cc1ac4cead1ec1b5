"""Loading and checking meshes: every bad input gives one clear line, every safe repair is reported."""

from __future__ import annotations

import csv
import hashlib

import numpy as np
import pytest
import trimesh
from conftest import SHARED_MODELS, shared_model, shared_models

from interlock.core.load import load_mesh, prepare_mesh, winding_number
from interlock.core.voxelize import voxelize
from interlock.errors import BadInputError

HOLE_HINT = ("(use repair=True to close them with MeshFix, or close the holes in a mesh editor, e.g. Meshmixer or "
             "Blender's 3D-Print toolbox)")
MANIFOLD_HINT = ("(use repair=True to repair it with MeshFix, or repair it in a mesh editor, e.g. Blender's 3D-Print "
                 "toolbox (Make Manifold) or Meshmixer)")


def unit_box() -> trimesh.Trimesh:
    return trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]])


def bad(path_or_mesh, **kwargs) -> str:
    """The one-line message of the BadInputError raised for an input."""
    with pytest.raises(BadInputError) as info:
        if isinstance(path_or_mesh, trimesh.Trimesh):
            prepare_mesh(path_or_mesh, "t", **kwargs)
        else:
            load_mesh(path_or_mesh, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    return message


def ascii_stl_with(tmp_path, value: str):
    lines = trimesh.exchange.stl.export_stl_ascii(unit_box()).splitlines()
    first = next(n for n, line in enumerate(lines) if line.strip().startswith("vertex"))
    lines[first] = f"vertex {value} 0 0"
    path = tmp_path / f"{value}.stl"
    path.write_text("\n".join(lines))
    return path


# --------------------------------------------------------------------------------------------- file errors


def test_missing_file(tmp_path):
    assert bad(tmp_path / "nope.stl") == f"nope.stl: file not found (check the path: {tmp_path / 'nope.stl'})"


def test_directory(tmp_path):
    folder = tmp_path / "models.stl"
    folder.mkdir()
    assert bad(folder) == "models.stl: is a directory, not a mesh file (give the path of one model file)"


def test_empty_file(tmp_path):
    (tmp_path / "e.obj").write_bytes(b"")
    assert bad(tmp_path / "e.obj") == "e.obj: file is empty (0 bytes); export the model again"


def test_unknown_extension(tmp_path):
    (tmp_path / "m.xyz").write_text("1 2 3\n")
    assert bad(tmp_path / "m.xyz") == ("m.xyz: unsupported file type ('.xyz'); use one of STL, OBJ, PLY, OFF, "
                                       "GLB, glTF or 3MF")
    (tmp_path / "noext").write_text("1 2 3\n")
    assert "unsupported file type (no extension)" in bad(tmp_path / "noext")


@pytest.mark.parametrize("ext, expected", [
    ("stl", "truncated or corrupt binary STL: the header announces"),
    ("obj", "no triangles found in the file (is it a valid OBJ file?"),
    ("ply", "cannot read the file as PLY:"),
    ("off", "cannot read the file as OFF:"),
    ("glb", "cannot read the file as GLB:"),
    ("3mf", "cannot read the file as 3MF:"),
])
def test_random_bytes(tmp_path, ext, expected):
    path = tmp_path / f"noise.{ext}"
    path.write_bytes(np.random.default_rng(7).integers(0, 256, 3000, dtype=np.uint8).tobytes())
    message = bad(path)
    assert message.startswith(f"noise.{ext}: {expected}"), message


def test_truncated_binary_stl(tmp_path):
    data = trimesh.exchange.stl.export_stl(unit_box())
    assert len(data) == 84 + 50 * 12
    (tmp_path / "cut.stl").write_bytes(data[:400])
    assert bad(tmp_path / "cut.stl") == ("cut.stl: truncated or corrupt binary STL: the header announces "
                                         "12 triangles (684 bytes) but the file has 400 bytes; "
                                         "export the model again")


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_ascii_stl_non_finite(tmp_path, value):
    message = bad(ascii_stl_with(tmp_path, value))
    assert message == (f"{value}.stl: 1 vertex has NaN or infinite coordinates (export the model again, "
                       f"or repair it in a mesh editor)")


def test_bad_face_indices():
    mesh = trimesh.Trimesh(unit_box().vertices, np.vstack([unit_box().faces, [[0, 1, 99]]]), process=False)
    assert bad(mesh) == "t: faces refer to vertices that do not exist (export the model again)"


# ------------------------------------------------------------------------------------------- shape errors


def test_flat_mesh():
    square = trimesh.Trimesh([[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False)
    assert bad(square) == ("t: the mesh is flat (extents 2 x 1 x 0), so it encloses no volume (give it "
                           "thickness, e.g. with Blender's Solidify modifier)")


def test_zero_volume_closed_surface():
    # a closed tetrahedron whose fourth corner lies (almost) in the plane of the other three, tilted so
    # that the bounding box is not flat
    sliver = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 1], [1, 1, 1 + 1e-14]],
                             [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], process=False)
    assert sliver.is_watertight and tuple(sliver.extents) == pytest.approx((1, 1, 1))
    message = bad(sliver)
    assert message.startswith("t: the mesh encloses no volume (")
    assert message.endswith(" mm^3 in a 1 x 1 x 1 box); give it thickness in a mesh editor")


def test_open_surface_counts_edges():
    box = unit_box()
    top = np.flatnonzero(box.face_normals[:, 2] > 0.5)
    assert len(top) == 2
    open_box = trimesh.Trimesh(box.vertices, np.delete(box.faces, top, axis=0), process=False)
    assert bad(open_box) == f"t: the mesh is not watertight: 4 open edges around 1 hole {HOLE_HINT}"


def test_several_open_holes_counted():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    # remove the whole upper cap, the lowest face and one face on the equator: 3 holes
    z = sphere.triangles_center[:, 2]
    cap = np.flatnonzero(z > 0.8)
    low = [int(np.argmin(z))]
    side = [int(np.argmin(np.abs(z)))]
    faces = np.delete(sphere.faces, np.r_[cap, low, side], axis=0)
    holed = trimesh.Trimesh(sphere.vertices, faces, process=False)
    edges = trimesh.grouping.group_rows(holed.edges_sorted, require_count=1)
    message = bad(holed)
    assert message == f"t: the mesh is not watertight: {len(edges)} open edges around 3 holes {HOLE_HINT}"


def test_non_manifold_edge_counted():
    # two closed boxes sharing exactly one edge: that edge belongs to four faces
    a = trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]])
    b = trimesh.creation.box(bounds=[[1, 1, 0], [2, 2, 1]])
    message = bad(trimesh.util.concatenate([a, b]))
    assert message == f"t: the mesh is not manifold: 1 edge is shared by more than two faces {MANIFOLD_HINT}"


def test_non_orientable_surface_is_refused():
    # the 6-vertex triangulation of the projective plane: closed, every edge in two faces, one-sided
    faces = [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5], [0, 5, 1],
             [1, 2, 4], [2, 3, 5], [3, 4, 1], [4, 5, 2], [5, 1, 3]]
    vertices = np.random.default_rng(3).normal(size=(6, 3))
    surface = trimesh.Trimesh(vertices, faces, process=False)
    assert surface.is_watertight
    assert bad(surface) == ("t: the faces cannot be oriented consistently (the surface is one-sided, like a "
                            f"Moebius strip); {MANIFOLD_HINT[1:-1]}")


# ----------------------------------------------------------------------------------------------- repairs


def test_inconsistent_winding_is_fixed_and_reported():
    sphere = trimesh.creation.icosphere(subdivisions=3)
    faces = sphere.faces.copy()
    faces[[10, 200, 500]] = faces[[10, 200, 500], ::-1]
    loaded = prepare_mesh(trimesh.Trimesh(sphere.vertices, faces, process=False), "t")
    assert loaded.repairs == ("fixed winding of 3 faces",)
    assert loaded.mesh.is_volume
    assert loaded.mesh.volume == pytest.approx(sphere.volume, rel=1e-12)


def test_inside_out_is_flipped_and_reported():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    inside_out = sphere.copy()
    inside_out.invert()
    assert inside_out.volume < 0
    loaded = prepare_mesh(inside_out, "t")
    assert loaded.repairs == ("mesh was inside out (negative volume): flipped all its faces",)
    assert loaded.mesh.volume == pytest.approx(sphere.volume, rel=1e-12)


def test_tiny_hole_is_filled_and_reported():
    sphere = trimesh.creation.icosphere(subdivisions=3)
    holed = trimesh.Trimesh(sphere.vertices, sphere.faces[1:], process=False)
    assert not holed.is_watertight
    loaded = prepare_mesh(holed, "t")
    assert loaded.repairs == ("filled 1 small hole (3 open edges)",)
    assert loaded.mesh.is_volume
    assert loaded.mesh.volume == pytest.approx(sphere.volume, rel=1e-12)


def test_overlapping_bodies_are_united():
    a = unit_box()
    b = trimesh.creation.box(bounds=[[0.5, 0.25, 0.25], [1.5, 1.25, 1.25]])
    loaded = prepare_mesh(trimesh.util.concatenate([a, b]), "t")
    assert loaded.repairs == ("2 overlapping bodies united",)
    assert loaded.mesh.is_volume
    assert loaded.mesh.volume == pytest.approx(2 - 0.5 * 0.75 * 0.75, rel=1e-9)


def test_touching_bodies_with_a_shared_face_are_joined():
    a = unit_box()
    mirror = np.eye(4)
    mirror[0, 0], mirror[0, 3] = -1, 2  # reflect across x = 1: same triangles on the shared face
    b = a.copy()
    b.apply_transform(mirror)
    loaded = prepare_mesh(trimesh.util.concatenate([a, b]), "t")
    assert loaded.repairs == ("merged 4 duplicate vertices",
                              "joined touching bodies: removed 2 pairs of back-to-back faces")
    assert loaded.mesh.is_volume
    assert loaded.mesh.volume == pytest.approx(2.0)
    assert tuple(loaded.mesh.extents) == pytest.approx((2, 1, 1))


def test_separate_bodies_keep_the_largest():
    small = unit_box()
    large = trimesh.creation.box(bounds=[[3, 0, 0], [5, 2, 2]])
    loaded = prepare_mesh(trimesh.util.concatenate([small, large]), "t")
    assert loaded.repairs == ("2 separate bodies: kept the largest (8 mm^3), dropped 1 with 11.1% of the volume",)
    assert loaded.mesh.volume == pytest.approx(8.0)
    assert loaded.mesh.bounds.tolist() == [[3, 0, 0], [5, 2, 2]]


def test_separate_bodies_message_uses_scaled_volume():
    small = unit_box()
    large = trimesh.creation.box(bounds=[[3, 0, 0], [5, 2, 2]])
    loaded = prepare_mesh(trimesh.util.concatenate([small, large]), "t", size=20)
    assert loaded.scale == pytest.approx(10.0)
    assert loaded.repairs == ("2 separate bodies: kept the largest (8000 mm^3), dropped 1 with 11.1% of the volume",)


def test_overlapping_pair_united_then_largest_kept():
    a = unit_box()
    b = trimesh.creation.box(bounds=[[0.5, 0.5, 0.5], [1.5, 1.5, 1.5]])
    far = trimesh.creation.box(bounds=[[5, 5, 5], [6, 6, 6]])
    loaded = prepare_mesh(trimesh.util.concatenate([far, a, b]), "t")
    assert loaded.repairs == ("2 overlapping bodies united",
                              "2 separate bodies: kept the largest (1.875 mm^3), dropped 1 with 34.8% of the volume")
    assert loaded.mesh.volume == pytest.approx(1.875)


def test_inner_shell_wound_inward_is_a_cavity():
    outer = trimesh.creation.box(bounds=[[0, 0, 0], [3, 3, 3]])
    inner = trimesh.creation.box(bounds=[[1, 1, 1], [2, 2, 2]])
    inner.invert()
    loaded = prepare_mesh(trimesh.util.concatenate([outer, inner]), "t")
    assert loaded.repairs == ("filled 1 enclosed cavity (removed the inner shell)",)
    assert loaded.mesh.volume == pytest.approx(27.0)


def test_inside_out_body_beside_another_is_flipped():
    a = unit_box()
    b = trimesh.creation.box(bounds=[[3, 0, 0], [5, 2, 2]])
    b.invert()
    loaded = prepare_mesh(trimesh.util.concatenate([a, b]), "t")
    assert loaded.repairs == ("turned 1 inside-out body right side out",
                              "2 separate bodies: kept the largest (8 mm^3), dropped 1 with 11.1% of the volume")
    assert loaded.mesh.volume == pytest.approx(8.0)


def test_winding_number():
    box = unit_box()
    w = winding_number(box, [[0.5, 0.5, 0.5], [2, 2, 2], [0.1, 0.9, 0.2]])
    assert w == pytest.approx([1, 0, 1], abs=1e-9)
    box.invert()
    assert winding_number(box, [[0.5, 0.5, 0.5]]) == pytest.approx([-1], abs=1e-9)


# ------------------------------------------------------------------------------------------ formats, size


@pytest.mark.parametrize("ext", ["stl", "obj", "ply", "off", "glb", "gltf", "3mf"])
def test_formats_round_trip(tmp_path, ext):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=3)
    path = tmp_path / f"ball.{ext}"
    sphere.export(path)
    loaded = load_mesh(path)
    assert loaded.mesh.is_volume
    assert loaded.mesh.volume == pytest.approx(sphere.volume, rel=1e-6)
    assert len(loaded.mesh.faces) == 320
    assert loaded.repairs == ()
    assert loaded.name == "ball"
    assert loaded.source_file == f"ball.{ext}"
    assert loaded.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()


def test_ascii_stl_and_upper_case_extension(tmp_path):
    path = tmp_path / "Box.STL"
    path.write_text(trimesh.exchange.stl.export_stl_ascii(unit_box()))
    loaded = load_mesh(path)
    assert loaded.mesh.is_volume and loaded.mesh.volume == pytest.approx(1.0)
    assert loaded.name == "Box"


def test_size_scales_longest_side(tmp_path):
    box = trimesh.creation.box(bounds=[[1, 2, 3], [3, 3, 4]])
    loaded = prepare_mesh(box, "b", size=50)
    assert loaded.scale == pytest.approx(25.0)
    assert loaded.original_extents == pytest.approx((2, 1, 1))
    assert tuple(loaded.mesh.extents) == pytest.approx((50, 25, 25))
    assert box.extents.tolist() == [2, 1, 1]  # the input mesh is not modified
    unscaled = prepare_mesh(box, "b")
    assert unscaled.scale == 1.0 and tuple(unscaled.mesh.extents) == pytest.approx((2, 1, 1))


@pytest.mark.parametrize("size", [0, -5, float("nan"), float("inf")])
def test_bad_size(tmp_path, size):
    assert bad(unit_box(), size=size) == f"size must be a positive number of millimetres, got {size}"


def test_bad_size_checked_before_reading(tmp_path):
    assert bad(tmp_path / "nope.stl", size=-1) == "size must be a positive number of millimetres, got -1"


# ------------------------------------------------------------------------------------------- real models


NWT_EXPECTED = {
    "nwt_box_not_manifold.obj": f"nwt_box_not_manifold.obj: the mesh is not watertight: 4 open edges around "
                                f"1 hole {HOLE_HINT}",
    "nwt_open_bunny_scan.ply": f"nwt_open_bunny_scan.ply: the mesh is not manifold: 150 edges are shared by "
                               f"more than two faces and 123 open edges {MANIFOLD_HINT}",
    "nwt_open_teapot.obj": f"nwt_open_teapot.obj: the mesh is not watertight: 160 open edges around 6 holes "
                           f"{HOLE_HINT}",
    "nwt_triangle_soup.stl": f"nwt_triangle_soup.stl: the mesh is not watertight: 300 open edges around "
                             f"100 holes {HOLE_HINT}",
}


@pytest.mark.shared
@pytest.mark.parametrize("name", sorted(NWT_EXPECTED))
def test_real_bad_models_are_refused(name):
    assert bad(shared_model(name)) == NWT_EXPECTED[name]


@pytest.mark.shared
def test_real_bad_winding_multibody_is_repaired():
    """Two closed bodies with inconsistent winding: orientation of a closed manifold is fixed up to a flip,
    which the volume sign settles, so fixing it is safe; the bodies are apart, so the larger is kept."""
    path = shared_model("nwt_bad_winding_multibody.stl")
    raw = trimesh.load(path, force="mesh")
    raw.merge_vertices()
    assert raw.is_watertight and not raw.is_winding_consistent
    bodies = raw.split(only_watertight=False)
    for body in bodies:
        trimesh.repair.fix_winding(body)
        trimesh.repair.fix_inversion(body)
    largest = max(bodies, key=lambda b: b.volume)

    loaded = load_mesh(path)
    assert loaded.repairs == ("fixed winding of 6 faces",
                              "mesh was inside out (negative volume): flipped all its faces",
                              f"2 separate bodies: kept the largest ({largest.volume:.4g} mm^3), dropped 1 with "
                              f"{100 * (1 - largest.volume / sum(b.volume for b in bodies)):.3g}% of the volume")
    assert loaded.mesh.is_volume
    assert loaded.mesh.volume == pytest.approx(largest.volume, rel=1e-9)
    assert len(loaded.mesh.faces) == len(largest.faces) == 20


def _manifest_volumes() -> dict[str, float]:
    with open(SHARED_MODELS / "MANIFEST.tsv", newline="") as handle:
        return {row["file"]: float(row["volume"]) for row in csv.DictReader(handle, delimiter="\t")}


@pytest.mark.shared
@pytest.mark.parametrize("path", shared_models("wt_"), ids=lambda p: p.name)
def test_real_good_models_load_as_volumes(path):
    loaded = load_mesh(path)
    assert loaded.mesh.is_volume
    assert loaded.repairs == ()
    assert loaded.mesh.volume == pytest.approx(_manifest_volumes()[path.name], rel=1e-3)
    sized = load_mesh(path, size=60)
    assert max(sized.mesh.extents) == pytest.approx(60)
    assert sized.mesh.volume == pytest.approx(loaded.mesh.volume * sized.scale**3, rel=1e-9)


def test_shared_corpus_lists_good_models():
    if not SHARED_MODELS.is_dir():
        pytest.skip(f"{SHARED_MODELS} is absent")
    assert len(shared_models("wt_")) == 13


# ------------------------------------------------------------------------------------------------ scale


@pytest.mark.slow
def test_huge_mesh_loads_and_voxelizes(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=8, radius=30.0)
    assert len(sphere.faces) == 1_310_720
    path = tmp_path / "huge.stl"
    sphere.export(path)
    loaded = load_mesh(path)
    assert loaded.repairs == ()
    assert len(loaded.mesh.faces) == 1_310_720
    assert loaded.mesh.is_volume
    grid = voxelize(loaded.mesh, voxels=60)
    assert grid.count == pytest.approx(sphere.volume / grid.pitch**3, rel=0.01)



# ------------------------------------------------------------------------------------- --up and --repair


@pytest.mark.parametrize("up", ["+x", "-x", "+y", "-y", "+z", "-z"])
def test_up_rotation_is_proper_and_takes_the_axis_to_z(up):
    from interlock.core.load import up_rotation
    from interlock.puzzle import direction_vector

    rotation = up_rotation(up)
    assert rotation.dtype.kind == "i"
    assert (rotation @ rotation.T == np.eye(3)).all()
    assert round(np.linalg.det(rotation)) == 1  # a rotation, never a mirror
    assert (rotation @ direction_vector(up) == [0, 0, 1]).all()


def _y_up_figure() -> trimesh.Trimesh:
    """A figure modelled y-up: a 60 mm tall post (along y) on a wide 40 x 10 x 40 foot at y = 0..10."""
    foot = trimesh.creation.box(bounds=[[-20, 0, -20], [20, 10, 20]])
    post = trimesh.creation.box(bounds=[[-5, 10, -5], [5, 60, 5]])
    return trimesh.util.concatenate([foot, post])


def test_up_y_stands_a_y_up_model_on_its_foot():
    loaded = prepare_mesh(_y_up_figure(), "figure", up="+y")
    assert loaded.up == "+y"
    assert loaded.mesh.extents == pytest.approx([40, 40, 60])  # the height is now along z
    low = loaded.mesh.vertices[:, 2] < loaded.mesh.bounds[0][2] + 1e-9
    assert np.ptp(loaded.mesh.vertices[low][:, :2], axis=0) == pytest.approx([40, 40])  # the foot is at the bottom
    assert loaded.mesh.volume == pytest.approx(40 * 10 * 40 + 10 * 50 * 10)
    assert "turned the model so that its +y axis points up (+z)" in loaded.repairs
    # the whole pipeline: the grid's z extent is the figure's height
    import interlock

    result = interlock.make(_y_up_figure(), up="+y", voxels=12, pieces=3, clearance=0.1)
    grid = result.summary["grid"]
    assert grid["shape"][2] * grid["pitch"] == pytest.approx(60)
    assert result.summary["input"]["up"] == "+y"
    labels = result.puzzle.labels
    assert np.count_nonzero(labels[:, :, 0]) == 8 * 8  # the 40 x 40 foot at 5 mm cells, on the bottom layer
    assert np.count_nonzero(labels[:, :, -1]) == 2 * 2  # the post's top


def test_up_minus_y_stands_the_model_on_its_head():
    loaded = prepare_mesh(_y_up_figure(), "figure", up="-y")
    high = loaded.mesh.vertices[:, 2] > loaded.mesh.bounds[1][2] - 1e-9
    assert np.ptp(loaded.mesh.vertices[high][:, :2], axis=0) == pytest.approx([40, 40])  # the foot is on top


def test_bad_up_is_refused():
    assert bad(unit_box(), up="y") == "up='y': use one of +x -x +y -y +z -z (the model axis that points up)"


def _holed_sphere(holes: int) -> tuple[trimesh.Trimesh, float]:
    """An icosphere of radius 10 mm with ``holes`` separate fans of faces removed (each a big hole)."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    drop: set[int] = set()
    centres = trimesh.creation.icosphere(subdivisions=0).vertices[:holes]  # well apart
    for centre in centres:
        near = np.argsort(np.linalg.norm(sphere.triangles_center - centre * 10.0, axis=1))[:12]
        drop.update(int(f) for f in near)
    keep = np.setdiff1d(np.arange(len(sphere.faces)), sorted(drop))
    removed_area = float(sphere.area_faces[sorted(drop)].sum())
    return trimesh.Trimesh(sphere.vertices, sphere.faces[keep], process=False), removed_area


def test_repair_closes_holes_and_reports_them():
    holed, removed_area = _holed_sphere(3)
    assert "not watertight" in bad(holed)  # the holes are far above 1 % of the surface: refused without repair
    loaded = prepare_mesh(holed, "scan", repair=True)
    report = loaded.repair
    assert report is not None and report.repaired
    assert report.holes_closed == 3
    assert report.non_manifold_edges == 0
    assert loaded.mesh.is_watertight and loaded.mesh.is_winding_consistent
    assert report.area_added == pytest.approx(removed_area, rel=0.35)  # patches roughly replace what was cut
    assert report.volume_after == pytest.approx(loaded.mesh.volume, rel=1e-9)
    assert 0.9 * 4 / 3 * np.pi * 1000 < loaded.mesh.volume < 4 / 3 * np.pi * 1000
    assert loaded.repairs[0].startswith("MeshFix repair: closed 3 holes")
    # and it gives a verified puzzle
    import interlock

    result = interlock.make(holed, repair=True, voxels=8, pieces=4)
    assert all(check.ok for check in result.checks)
    assert result.summary["input"]["repair"]["holes_closed"] == 3


def test_repair_scales_its_report_with_size():
    holed, _ = _holed_sphere(1)
    plain = prepare_mesh(holed, "scan", repair=True).repair
    doubled = prepare_mesh(holed, "scan", repair=True, size=40.0).repair
    assert doubled.area_added == pytest.approx(4 * plain.area_added)
    assert doubled.volume_after == pytest.approx(8 * plain.volume_after)


def test_repair_leaves_a_closed_mesh_alone():
    box = trimesh.creation.box(extents=[10, 20, 30])
    loaded = prepare_mesh(box, "box", repair=True)
    assert loaded.repair is not None and not loaded.repair.repaired
    assert loaded.mesh.volume == pytest.approx(6000)
    assert len(loaded.mesh.faces) == 12


def test_repair_refuses_loose_triangles_with_the_reason():
    rng = np.random.default_rng(1)
    soup = trimesh.Trimesh(rng.random((60, 3)) * 10, np.arange(60).reshape(-1, 3), process=False)
    message = bad(soup, repair=True)
    assert message.startswith("t: repair=True could not turn the surface into one closed solid (MeshFix kept ")


@pytest.mark.shared
def test_real_cow_stands_on_its_four_feet_with_up_y():
    """spot the cow is modelled y-up (feet at -y): with up=+y the lowest layer of cells is four hooves."""
    from scipy import ndimage

    path = shared_model("wt_organic_spot_cow.obj")
    for up, feet in (("+y", 4), ("+z", 1)):
        loaded = load_mesh(path, size=100, up=up)
        grid = voxelize(loaded.mesh, voxels=30)
        bottom = np.flatnonzero(grid.filled.any(axis=(0, 1)))[0]
        assert ndimage.label(grid.filled[:, :, bottom])[1] == feet, up
    upright = load_mesh(path, size=100, up="+y")
    raw = trimesh.load(path, force="mesh")
    assert upright.mesh.extents[2] == pytest.approx(raw.extents[1] * upright.scale)  # z extent = its height


@pytest.mark.shared
def test_real_open_bunny_scan_is_repaired():
    loaded = load_mesh(shared_model("nwt_open_bunny_scan.ply"), size=120, repair=True)
    report = loaded.repair
    assert report.repaired and report.holes_closed >= 1 and report.non_manifold_edges == 150
    assert loaded.mesh.is_watertight and loaded.mesh.is_winding_consistent


@pytest.mark.shared
def test_real_triangle_soup_is_refused_even_with_repair():
    message = bad(shared_model("nwt_triangle_soup.stl"), repair=True)
    assert message == ("nwt_triangle_soup.stl: repair=True could not turn the surface into one closed solid "
                       "(MeshFix kept 1 of 100 triangles: the file is loose triangles rather than a surface "
                       "around a volume); model it as a closed solid in a mesh editor")
