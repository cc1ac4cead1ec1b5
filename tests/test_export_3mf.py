"""Plate 3MF files: named objects laid out on the plate, reproducible bytes, and what slicers make of them."""

from __future__ import annotations

import re
import subprocess
import zipfile

import numpy as np
import pytest
import trimesh
from export_fixtures import cup_and_plug, prusa_slice, require_program, three_piece_cube
from lxml import etree

from interlock.export.threemf import plate_paths, write_plate_3mf
from interlock.solids.erosion import eroded_volume, piece_mesh
from interlock.solids.plate import layout_plates

CLEARANCE = 0.1
NS = {"m": "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"}


def meshes_of(puzzle):
    return {p: piece_mesh(puzzle.piece_voxels(p), puzzle.pitch, CLEARANCE, puzzle.origin)
            for p in range(1, puzzle.piece_count + 1)}


def read_objects(path):
    """(name, trimesh) per object of a 3MF, read straight from its XML."""
    with zipfile.ZipFile(path) as archive:
        assert set(archive.namelist()) == {"[Content_Types].xml", "_rels/.rels", "3D/3dmodel.model"}
        root = etree.fromstring(archive.read("3D/3dmodel.model"))
    out = []
    for obj in root.findall("m:resources/m:object", NS):
        v = np.array([[float(e.get(k)) for k in "xyz"] for e in obj.findall("m:mesh/m:vertices/m:vertex", NS)])
        f = np.array([[int(e.get(k)) for k in ("v1", "v2", "v3")]
                      for e in obj.findall("m:mesh/m:triangles/m:triangle", NS)])
        out.append((obj.get("name"), trimesh.Trimesh(v, f, process=False)))
    items = root.findall("m:build/m:item", NS)
    assert len(items) == len(out)
    return out


def test_one_plate_with_named_pieces_on_the_plate(tmp_path):
    puzzle = three_piece_cube()
    meshes = meshes_of(puzzle)
    layout = layout_plates(meshes)
    paths = write_plate_3mf(meshes, layout, tmp_path / "plate.3mf")
    assert paths == [tmp_path / "plate-1.3mf"]
    objects = read_objects(paths[0])
    assert [name for name, _ in objects] == ["piece-01 (key)", "piece-02", "piece-03"]
    for piece, (name, mesh) in enumerate(objects, start=1):
        assert mesh.is_watertight
        assert mesh.volume == pytest.approx(eroded_volume(puzzle.piece_voxels(piece), puzzle.pitch, CLEARANCE),
                                            rel=1e-7)
        assert mesh.bounds[0][2] == pytest.approx(0.0, abs=1e-7)
        assert np.all(mesh.bounds[0][:2] >= -1e-7) and np.all(mesh.bounds[1][:2] <= 220 + 1e-7)
    # an independent reader agrees on the geometry
    scene = trimesh.load(paths[0])
    assert len(scene.geometry) == 3
    assert sum(g.volume for g in scene.geometry.values()) == pytest.approx(sum(m.volume for _, m in objects))


def test_bytes_are_reproducible(tmp_path):
    puzzle = cup_and_plug()
    meshes = meshes_of(puzzle)
    layout = layout_plates(meshes)
    a = write_plate_3mf(meshes, layout, tmp_path / "a" / "plate.3mf")[0].read_bytes()
    b = write_plate_3mf(meshes, layout, tmp_path / "b" / "plate.3mf")[0].read_bytes()
    assert a == b
    with zipfile.ZipFile(tmp_path / "a" / "plate-1.3mf") as archive:
        assert {info.date_time for info in archive.infolist()} == {(1980, 1, 1, 0, 0, 0)}


def test_several_plates_give_several_files(tmp_path):
    puzzle = three_piece_cube()
    meshes = meshes_of(puzzle)
    layout = layout_plates(meshes, plate=(32.0, 32.0), margin=0.0)
    paths = write_plate_3mf(meshes, layout, tmp_path / "plate.3mf")
    assert paths == plate_paths(tmp_path / "plate.3mf", 3)
    assert [p.name for p in paths] == ["plate-1.3mf", "plate-2.3mf", "plate-3.3mf"]
    names = sorted(name for p in paths for name, _ in read_objects(p))
    assert names == ["piece-01 (key)", "piece-02", "piece-03"]


@pytest.mark.external
def test_prusa_slicer_slices_every_plate_with_the_skirt_on_the_bed(tmp_path):
    """Default PrusaSlicer settings (1 skirt loop 6 mm out) on a small bed: with the default margin every
    extruded move of every plate stays on the bed; without a margin the skirt leaves it (the check bites)."""
    require_program("prusa-slicer")
    puzzle = three_piece_cube()
    meshes = meshes_of(puzzle)
    bed = (70.0, 40.0)
    layout = layout_plates(meshes, plate=bed, gap=2.0)
    assert layout.warnings == ()
    paths = write_plate_3mf(meshes, layout, tmp_path / "plate.3mf")
    assert [p.name for p in paths] == [f"plate-{i}.3mf" for i in range(1, layout.plate_count + 1)]
    for path in paths:
        _, (x0, x1, y0, y1) = prusa_slice(path, bed, tmp_path)
        assert x0 >= 0.0 and x1 <= bed[0] and y0 >= 0.0 and y1 <= bed[1], (path.name, x0, x1, y0, y1)
    tight = layout_plates(meshes, plate=bed, gap=2.0, margin=0.0)
    path = write_plate_3mf(meshes, tight, tmp_path / "tight" / "plate.3mf")[0]
    _, (x0, x1, y0, y1) = prusa_slice(path, bed, tmp_path / "tight")
    assert x0 < 0.0 or y0 < 0.0 or x1 > bed[0] or y1 > bed[1]


@pytest.mark.external
def test_admesh_finds_no_disconnected_facets(tmp_path):
    admesh = require_program("admesh")
    puzzle = cup_and_plug()
    meshes = meshes_of(puzzle)
    layout = layout_plates(meshes)
    path = write_plate_3mf(meshes, layout, tmp_path / "plate.3mf")[0]
    for name, mesh in read_objects(path):
        stl = tmp_path / (name.split(" ")[0] + ".stl")
        mesh.export(stl, file_type="stl")
        proc = subprocess.run([admesh, "-e", str(stl)], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        match = re.search(r"Total disconnected facets\s*:\s*(\d+)\s+(\d+)", proc.stdout)
        assert match, proc.stdout
        assert match.groups() == ("0", "0"), f"{name}: {match.group(0)}"
