"""The clearance coupon: exact joint geometry per clearance, labels, files, the CLI and PrusaSlicer."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
import trimesh
from conftest import one_line, run_cli
from export_fixtures import prusa_slice

from interlock.errors import BadInputError
from interlock.export.coupon import DEFAULT_CLEARANCES, EMBOSS, coupon_parts, label_text, write_coupon
from interlock.solids.erosion import eroded_volume
from interlock.solids.labels import GLYPHS

PITCH = 6.0
CHANNEL = np.array([(x, y, z) for x in range(2) for y in range(3) for z in range(2) if not (y == 1 and z == 1)])
BAR = np.array([(0, 0, 0), (1, 0, 0)])


@pytest.fixture(scope="module")
def parts():
    return coupon_parts(DEFAULT_CLEARANCES, PITCH)


def label_volume(text: str, face_width: float, face_depth: float) -> float:
    """Raised volume of a label: its pixel count times pixel^2 times the emboss height."""
    columns = 4 * len(text) - 1
    pixel = min(face_width / (columns + 1), face_depth / 6.0)
    pixels = sum(row.count("#") for char in text for row in GLYPHS[char])
    return pixels * pixel * pixel * EMBOSS


def test_labels_are_hundredths():
    assert [label_text(c) for c in DEFAULT_CLEARANCES] == ["05", "10", "15", "20", "25", "30"]
    with pytest.raises(BadInputError):
        label_text(0.125)


def test_parts_are_the_eroded_joint_plus_their_label(parts):
    assert [p.name for p in parts] == [f"c{c:g} {kind}" for c in DEFAULT_CLEARANCES for kind in ("channel", "bar")]
    for part in parts:
        c = part.clearance
        cells, top_width, top_depth = (CHANNEL, 2 * PITCH - 2 * c, PITCH - 2 * c) if part.name.endswith("channel") \
            else (BAR, 2 * PITCH - 2 * c, PITCH - 2 * c)
        assert part.mesh.is_watertight and part.mesh.is_volume
        expected = eroded_volume(cells, PITCH, c) + label_volume(label_text(c), top_width, top_depth)
        assert part.mesh.volume == pytest.approx(expected, rel=1e-9), part.name
        assert part.mesh.bounds[0][2] == pytest.approx(0.0, abs=1e-9)  # on the bed


def test_bar_in_its_channel_has_a_2c_gap_on_three_sides(parts):
    for channel, bar in zip(parts[0::2], parts[1::2]):
        c = channel.clearance
        lo_c, hi_c = channel.mesh.bounds
        lo_b, hi_b = bar.mesh.bounds
        # the slot: the channel's middle row, between the walls, above the floor
        x_mid = (lo_c[0] + hi_c[0]) / 2
        y_mid = lo_c[1] - c + 1.5 * PITCH
        z_mid = 1.5 * PITCH - c
        ray = trimesh.ray.ray_triangle.RayMeshIntersector(channel.mesh)
        hits_y = ray.intersects_location([[x_mid, y_mid, z_mid]] * 2, [[0, 1, 0], [0, -1, 0]])[0][:, 1]
        slot_width = hits_y[hits_y > y_mid].min() - hits_y[hits_y < y_mid].max()  # the nearest wall faces
        hits_z = ray.intersects_location([[x_mid, y_mid, z_mid]], [[0, 0, -1]])[0]
        floor = hits_z[hits_z[:, 2] < z_mid, 2].max()
        bar_width = hi_b[1] - lo_b[1]
        assert slot_width - bar_width == pytest.approx(4 * c, abs=1e-9)  # 2c each side
        # in place, the bar's eroded bottom is at p + c in the grid, p on the coupon (shifted down by c)
        assert PITCH - floor == pytest.approx(2 * c, abs=1e-9)


def test_written_files(tmp_path):
    paths = write_coupon(tmp_path, (0.1, 0.2), PITCH)
    assert [p.name for p in paths] == ["coupon.stl", "coupon.3mf"]
    stl = trimesh.load_mesh(paths[0])
    assert len(stl.split(only_watertight=True)) == 4
    with zipfile.ZipFile(paths[1]) as archive:
        model = archive.read("3D/3dmodel.model").decode()
    assert model.count("<object ") == 4 and 'name="c0.1 channel"' in model and 'name="c0.2 bar"' in model
    again = write_coupon(tmp_path / "again", (0.1, 0.2), PITCH)
    assert again[1].read_bytes() == paths[1].read_bytes()


def test_bad_coupon_input_is_one_line(capsys, tmp_path):
    code, _, err = run_cli(capsys, "coupon", "--out", tmp_path / "c", "--clearances", "0.1,0.1")
    assert code == 2 and "differ" in one_line(err)
    code, _, err = run_cli(capsys, "coupon", "--out", tmp_path / "c", "--pitch", "40")
    assert code == 2 and "does not fit" in one_line(err)
    code, _, err = run_cli(capsys, "coupon", "--out", tmp_path / "c", "--clearances", "2")
    assert code == 2 and "pitch/4" in one_line(err)


@pytest.mark.external
def test_cli_coupon_slices_in_prusa_slicer(capsys, tmp_path):
    code, out, _ = run_cli(capsys, "coupon", "--out", tmp_path / "coupon")
    assert code == 0 and "labels 05 = 0.05 mm" in out
    _, (x0, x1, y0, y1) = prusa_slice(tmp_path / "coupon" / "coupon.3mf", (220.0, 220.0), tmp_path)
    assert x0 >= 0 and x1 <= 220 and y0 >= 0 and y1 <= 220
