"""Piece identity (issue 20): colours neighbours can tell apart, the key tag on the key, labels that do not
overlap, piece numbers and a refitting camera in the viewer, axis triads.

Colour distances are checked with CIEDE2000 (CIE 2000 colour difference, computed here from CIELAB, not with
the palette's own OKLab code): about 1 is a just-noticeable difference, above 10 colours read as different.
"""

from __future__ import annotations

import io
from itertools import combinations

import numpy as np
import pytest
from identity_fixtures import voronoi_labels, voronoi_puzzle
from PIL import Image

from interlock.show.palette import assign_colors, contact_pairs, piece_colors, puzzle_colors

#: Face-neighbours must differ by at least this CIEDE2000 (measured: 17.5 to 20 on the partitions below,
#: where the palette in piece order gives 8 to 11).
NEIGHBOUR_DE2000 = 15.0
#: Any two pieces must differ by at least this much (measured: 7.7 at 70 pieces).
ANY_PAIR_DE2000 = 6.0


def cielab(rgb) -> np.ndarray:
    """sRGB (gamma-encoded, 0..1) -> CIELAB under D65."""
    rgb = np.asarray(rgb, dtype=float).reshape(-1, 3)
    linear = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    to_xyz = np.array([[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750],
                       [0.0193339, 0.1191920, 0.9503041]])
    xyz = linear @ to_xyz.T / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[:, 1] - 16, 500 * (f[:, 0] - f[:, 1]), 200 * (f[:, 1] - f[:, 2])], axis=1)


def ciede2000(lab1: np.ndarray, lab2: np.ndarray) -> np.ndarray:
    """CIEDE2000 between rows of two (n, 3) CIELAB arrays (Sharma, Wu, Dalal 2005)."""
    l1, a1, b1 = np.asarray(lab1, dtype=float).T
    l2, a2, b2 = np.asarray(lab2, dtype=float).T
    c_mean = (np.hypot(a1, b1) + np.hypot(a2, b2)) / 2
    g = 0.5 * (1 - np.sqrt(c_mean**7 / (c_mean**7 + 25.0**7)))
    a1p, a2p = (1 + g) * a1, (1 + g) * a2
    c1p, c2p = np.hypot(a1p, b1), np.hypot(a2p, b2)
    h1 = np.degrees(np.arctan2(b1, a1p)) % 360
    h2 = np.degrees(np.arctan2(b2, a2p)) % 360
    dh = h2 - h1
    dh = np.where(dh > 180, dh - 360, np.where(dh < -180, dh + 360, dh))
    dh = np.where(c1p * c2p == 0, 0.0, dh)
    d_l, d_c = l2 - l1, c2p - c1p
    d_h = 2 * np.sqrt(c1p * c2p) * np.sin(np.radians(dh / 2))
    l_mean, cp_mean = (l1 + l2) / 2, (c1p + c2p) / 2
    h_sum = h1 + h2
    h_mean = np.where(np.abs(h1 - h2) > 180, np.where(h_sum < 360, (h_sum + 360) / 2, (h_sum - 360) / 2), h_sum / 2)
    h_mean = np.where(c1p * c2p == 0, h_sum, h_mean)
    t = (1 - 0.17 * np.cos(np.radians(h_mean - 30)) + 0.24 * np.cos(np.radians(2 * h_mean))
         + 0.32 * np.cos(np.radians(3 * h_mean + 6)) - 0.20 * np.cos(np.radians(4 * h_mean - 63)))
    rotation = 30 * np.exp(-(((h_mean - 275) / 25) ** 2))
    r_c = 2 * np.sqrt(cp_mean**7 / (cp_mean**7 + 25.0**7))
    s_l = 1 + 0.015 * (l_mean - 50) ** 2 / np.sqrt(20 + (l_mean - 50) ** 2)
    s_c, s_h = 1 + 0.045 * cp_mean, 1 + 0.015 * cp_mean * t
    r_t = -np.sin(np.radians(2 * rotation)) * r_c
    return np.sqrt((d_l / s_l) ** 2 + (d_c / s_c) ** 2 + (d_h / s_h) ** 2 + r_t * (d_c / s_c) * (d_h / s_h))


def test_ciede2000_matches_published_pairs():
    # Sharma, Wu, Dalal (2005), table 1, pairs 1, 2, 7, 8 and 18
    first = np.array([[50, 2.6772, -79.7751], [50, 3.1571, -77.2803], [50, 0, 0], [50, -1, 2],
                      [60.2574, -34.0099, 36.2677]])
    second = np.array([[50, 0, -82.7485], [50, 0, -82.7485], [50, -1, 2], [50, 0, 0], [60.4626, -34.1751, 39.4387]])
    assert ciede2000(first, second) == pytest.approx([2.0425, 2.8615, 2.3669, 2.3669, 1.2644], abs=1e-4)


def neighbour_differences(labels: np.ndarray, colors) -> np.ndarray:
    pairs = contact_pairs(labels)
    lab = cielab(colors)
    return ciede2000(lab[pairs[:, 0] - 1], lab[pairs[:, 1] - 1])


def test_contact_pairs_are_the_face_neighbours():
    labels = np.zeros((3, 2, 1), dtype=np.int32)
    labels[0, 0, 0], labels[1, 0, 0], labels[2, 0, 0] = 1, 2, 3  # a row 1-2-3
    labels[0, 1, 0], labels[2, 1, 0] = 4, 4  # 4 under 1 and under 3, an empty cell under 2
    labels[1, 1, 0] = 0
    assert contact_pairs(labels).tolist() == [[1, 2], [1, 4], [2, 3], [3, 4]]
    diagonal = np.array([[[1], [0]], [[0], [2]]], dtype=np.int32)  # touching along an edge only
    assert contact_pairs(diagonal).tolist() == []


@pytest.mark.parametrize("size, count, seed", [(10, 40, 1), (12, 45, 7), (13, 60, 3), (14, 70, 2)])
def test_face_neighbours_get_far_apart_colours(size, count, seed):
    labels = voronoi_labels(size, count, seed)
    colors = puzzle_colors(labels, key=1)
    assert len(colors) == count and len(set(colors)) == count  # every piece its own colour
    assert sorted(colors) == sorted(piece_colors(count))  # a permutation of the palette
    assert colors[0] == piece_colors(count)[0]  # the key keeps the red
    assert neighbour_differences(labels, colors).min() > NEIGHBOUR_DE2000
    # the palette in piece order does not manage it: the threshold tests the assignment
    assert neighbour_differences(labels, piece_colors(count)).min() < NEIGHBOUR_DE2000
    lab = cielab(colors)
    pairs = np.array(list(combinations(range(count), 2)))
    assert ciede2000(lab[pairs[:, 0]], lab[pairs[:, 1]]).min() > ANY_PAIR_DE2000


def test_many_pieces_keep_neighbours_apart():
    labels = voronoi_labels(20, 200, 1)  # measured: CIEDE2000 18.7 for the closest neighbours (piece order: 5)
    colors = puzzle_colors(labels, key=1)
    assert len(set(colors)) == 200
    assert neighbour_differences(labels, colors).min() > NEIGHBOUR_DE2000


def test_colouring_is_deterministic_and_keeps_the_key_red():
    labels = voronoi_labels(12, 45, 7)
    assert puzzle_colors(labels, key=1) == puzzle_colors(labels.copy(), key=1)
    # the key is whichever piece the puzzle names
    colors = puzzle_colors(labels, key=5)
    assert colors[4] == piece_colors(45)[0] and len(set(colors)) == 45
    assert neighbour_differences(labels, colors).min() > NEIGHBOUR_DE2000


def test_palette_stays_spread_for_many_pieces():
    # closest pair measured: 7.9 at 60 colours, 3.7 at 120 (golden-angle hues gave 4.0 and 2.6)
    pairs = np.array(list(combinations(range(60), 2)))
    lab = cielab(piece_colors(60))
    assert ciede2000(lab[pairs[:, 0]], lab[pairs[:, 1]]).min() > 6.0
    lab = cielab(piece_colors(120))
    pairs = np.array(list(combinations(range(120), 2)))
    assert ciede2000(lab[pairs[:, 0]], lab[pairs[:, 1]]).min() > 3.0
    white, black = cielab([(1.0, 1.0, 1.0)]), cielab([(0.0, 0.0, 0.0)])
    assert ciede2000(lab, np.repeat(white, 120, axis=0)).min() > 8.0  # never lost on the background
    assert ciede2000(lab, np.repeat(black, 120, axis=0)).min() > 8.0  # nor on the outlines


def test_assign_colors_checks_its_input():
    assert assign_colors(0, []) == ()
    assert assign_colors(1, []) == (piece_colors(1)[0],)
    with pytest.raises(ValueError, match="outside"):
        assign_colors(3, [(1, 4)])
    with pytest.raises(ValueError, match="key"):
        assign_colors(3, [(1, 2)], key=4)


# --------------------------------------------------------------------------------------------
# Pictures: the key tag, the exploded labels, the axis triad


@pytest.fixture(scope="module")
def notched():
    """A 9^3 block with a notch towards the camera, in 40 pieces, its meshes and one still scene."""
    from _render_helpers import toy_meshes

    from interlock.show import render

    puzzle = voronoi_puzzle(9, 40, seed=2, pitch=4.0, notch=True)
    meshes = toy_meshes(puzzle, inset=0.1)
    pieces = render._pieces(meshes, puzzle)
    scene = render._Scene(render.STILL_SIZE, pieces, key=puzzle.key)
    scene.configure(render.STILL_SIZE, antialias=True)
    yield puzzle, meshes, pieces, scene
    scene.close()


def pixel_ray(scene, xy) -> tuple[np.ndarray, np.ndarray]:
    """The camera ray through pixel ``xy`` of the scene's picture (parallel projection): origin, direction."""
    w, h = scene.size
    per_mm = h / 2 / scene.scale
    point = scene.focal + scene.right * (xy[0] - w / 2) / per_mm + scene.up * (h / 2 - xy[1]) / per_mm
    return point + scene.back * 1e4, -scene.back


def seen_piece(meshes, offsets, xy, scene) -> int | None:
    """The piece a ray through pixel ``xy`` meets first (meshes moved by ``offsets``), by ray casting."""
    origin, direction = pixel_ray(scene, xy)
    best = None
    for pid, mesh in meshes.items():
        hits, _, _ = mesh.ray.intersects_location([origin - offsets.get(pid, 0.0)], [direction])
        for hit in hits:
            depth = float((origin - offsets.get(pid, 0.0) - hit) @ scene.back)
            if best is None or depth < best[0]:
                best = (depth, pid)
    return None if best is None else best[1]


def in_projection(mesh, offset, xy, scene) -> bool:
    """Whether pixel ``xy`` lies inside (or on) the projected silhouette of ``mesh`` moved by ``offset``."""
    corners = np.array([scene.project(v) for v in np.asarray(mesh.vertices) + offset])[np.asarray(mesh.faces)]
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    p = np.asarray(xy, dtype=float)

    def cross(u, v, q):
        return (v[:, 0] - u[:, 0]) * (q[1] - u[:, 1]) - (v[:, 1] - u[:, 1]) * (q[0] - u[:, 0])

    d1, d2, d3 = cross(a, b, p), cross(b, c, p), cross(c, a, p)
    inside = ((d1 >= 0) & (d2 >= 0) & (d3 >= 0)) | ((d1 <= 0) & (d2 <= 0) & (d3 <= 0))
    return bool(inside.any())


def test_every_seen_piece_gets_an_anchor_on_itself(notched):
    from interlock.show import render

    puzzle, meshes, pieces, scene = notched
    scene.set_state()
    scene.fit(render._points(pieces))
    ids = scene.piece_ids()
    seen = [pid for pid in meshes if (ids == pid).any()]
    assert 15 <= len(seen) < len(meshes)  # the inner pieces are hidden; the notch hides parts of others
    for pid in seen:
        anchor, room = render.visible_anchor(ids, pid)
        assert room >= 1
        assert seen_piece(meshes, {}, anchor, scene) == pid, pid
    hidden = next(pid for pid in meshes if pid not in seen)
    assert render.visible_anchor(ids, hidden) is None


def covered_top(meshes, pid, scene) -> bool:
    """Whether the vertex of a piece nearest the camera (where the tag used to go) is covered by another."""
    vertices = np.asarray(meshes[pid].vertices)
    top = vertices[int(np.argmax(vertices @ scene.back))]
    top = top + (np.asarray(meshes[pid].centroid) - top) * 0.02  # just inside, off the edges
    return seen_piece(meshes, {}, scene.project(top), scene) not in (pid, None)


def test_key_tag_sits_on_the_key(notched):
    from interlock.show import render

    puzzle, meshes, pieces, scene = notched
    scene.set_state()
    scene.fit(render._points(pieces))
    ids = scene.piece_ids()
    # the key itself, and keys whose nearest corner is covered by another piece (the hard case)
    hard = [pid for pid in sorted(meshes) if (ids == pid).sum() > 200 and covered_top(meshes, pid, scene)]
    assert len(hard) >= 2
    for key in [puzzle.key] + hard[:2]:
        image = render.render_assembled(scene, pieces, key)
        assert len(scene.labels) == 1
        tag = scene.labels[0]
        assert tag.piece == key and tag.text == f"{key} key"
        assert in_projection(meshes[key], np.zeros(3), tag.anchor, scene), key
        assert seen_piece(meshes, {}, tag.anchor, scene) == key, key  # no other piece in front of it
        left, top, right, bottom = tag.box
        assert 0 <= left < right <= scene.size[0] and 0 <= top < bottom <= scene.size[1]
        if not tag.leader:
            assert left <= tag.anchor[0] <= right and top <= tag.anchor[1] <= bottom
        # the tag is drawn: its outline has the key's colour
        color = np.array([int(round(c * 255)) for c in pieces[key - 1].color])
        edge = np.asarray(image)[int(round(top + 1)), int(left + 6):int(right - 6)]
        assert (np.abs(edge.astype(int) - color).max(axis=1) < 40).mean() > 0.5


def boxes_overlap(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def test_exploded_labels_never_overlap(notched):
    from interlock.show import render

    puzzle, meshes, pieces, scene = notched
    render.render_exploded(scene, pieces, puzzle)
    labels = scene.labels
    assert sorted(label.piece for label in labels) == sorted(meshes)
    assert all(label.text == str(label.piece) for label in labels)
    w, h = scene.size
    triad = render.axes_box(scene.size)
    for n, label in enumerate(labels):
        left, top, right, bottom = label.box
        assert 0 <= left < right <= w and 0 <= top < bottom <= h
        assert not boxes_overlap(label.box, triad)
        for other in labels[n + 1:]:
            assert not boxes_overlap(label.box, other.box), (label.piece, other.piece)
        # the label names a point on its own piece, seen from the camera
        assert seen_piece(meshes, scene.offsets, label.anchor, scene) == label.piece, label.piece
        for other in labels:  # no box hides another label's anchor dot
            if other is not label:
                ox, oy = other.anchor
                assert not (left <= ox <= right and top <= oy <= bottom), (label.piece, other.piece)


def test_place_labels_in_a_crowd():
    from interlock.show.render import LabelRequest, place_labels

    requests = [LabelRequest(n, str(n), (200.0 + (n % 3), 150.0), (30.0, 20.0), fits=True) for n in range(1, 41)]
    placed = place_labels(requests, (400, 300))
    assert len(placed) == 40
    for n, label in enumerate(placed):
        assert label.box[0] >= 0 and label.box[2] <= 400 and label.box[1] >= 0 and label.box[3] <= 300
        for other in placed[n + 1:]:
            assert not boxes_overlap(label.box, other.box)
        for other in placed:  # the anchors are a few pixels apart: every box moves off them, with a leader
            if other is not label:
                assert not (label.box[0] <= other.anchor[0] <= label.box[2]
                            and label.box[1] <= other.anchor[1] <= label.box[3])
    assert all(label.leader for label in placed)
    alone = place_labels([LabelRequest(1, "1", (100.0, 100.0), (30.0, 20.0), fits=True)], (400, 300))[0]
    assert not alone.leader and alone.box == (85.0, 90.0, 115.0, 110.0)  # centred on its anchor
    # a label that does not fit its piece never covers its own anchor
    off = place_labels([LabelRequest(1, "1", (100.0, 100.0), (30.0, 20.0), fits=False)], (400, 300))[0]
    assert off.leader and not (off.box[0] <= 100 <= off.box[2] and off.box[1] <= 100 <= off.box[3])


def axis_pixels(image, color, box) -> np.ndarray:
    """(n, 2) x, y of the pixels within ``box`` close to ``color`` (0..1 RGB)."""
    left, top, right, bottom = (int(round(v)) for v in box)
    rgb = np.asarray(image.convert("RGB"), dtype=int)[top:bottom, left:right]
    target = np.array([int(round(c * 255)) for c in color])
    ys, xs = np.nonzero(np.abs(rgb - target).max(axis=2) <= 24)
    return np.stack([xs + left, ys + top], axis=1)


def test_axis_triad_points_along_the_puzzle_axes():
    from PIL import Image

    from interlock.show import render

    _, right, up = render._camera_frame(render.VIEW_DIRECTION)
    image = render.draw_axes(Image.new("RGB", (480, 420), (255, 255, 255)), right, up)
    box = render.axes_box(image.size)
    origin = np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])
    for axis, color in enumerate(render.AXIS_COLORS):
        found = axis_pixels(image, color, box)
        assert len(found) > 30, "xyz"[axis]
        unit = np.zeros(3)
        unit[axis] = 1
        expected = np.array([unit @ right, -(unit @ up)])
        mean = found.mean(axis=0) - origin
        cos = mean @ expected / np.linalg.norm(mean) / np.linalg.norm(expected)
        assert cos > 0.97, "xyz"[axis]
    z = axis_pixels(image, render.AXIS_COLORS[2], box)
    assert z[:, 1].mean() < origin[1] and abs(z[:, 0].mean() - origin[0]) < 4  # z points straight up


def test_every_picture_shows_the_axis_triad(tmp_path):
    from _render_helpers import toy_meshes, toy_puzzle
    from PIL import Image

    from interlock.show import render

    puzzle = toy_puzzle()
    folder = tmp_path / "pictures"
    render.render_all(toy_meshes(puzzle), puzzle, folder, jobs=1)
    gif = Image.open(folder / "disassembly.gif")
    gif.seek(0)
    pictures = {
        "assembled": Image.open(folder / "assembled.png").crop((0, 0, *render.STILL_SIZE)),
        "exploded": Image.open(folder / "exploded.png").crop((0, 0, *render.STILL_SIZE)),
        "pieces (first tile)": Image.open(folder / "pieces.png").crop((0, 0, *render.TILE_SIZE)),
        "disassembly.gif": gif.convert("RGB"),
        "disassembly.png (first tile)": Image.open(folder / "disassembly.png").crop((0, 0, *render.TILE_SIZE)),
    }
    source = Image.open(folder / "source.png")
    panel = (source.width // 2, source.height)  # the source has two panels (mesh, voxels) or one
    pictures["source"] = source.crop((0, 0, *panel)) if source.width > 1.5 * source.height else source
    for name, image in pictures.items():
        box = render.axes_box(image.size)
        for axis, color in enumerate(render.AXIS_COLORS):
            assert len(axis_pixels(image, color, box)) > 8, f"{name}: no {'xyz'[axis]} arrow"


# --------------------------------------------------------------------------------------------
# Viewer: piece numbers in the scene, refit when exploded, axis triad (headless Chromium)


@pytest.fixture(scope="module")
def many_piece_page(tmp_path_factory):
    """The viewer of a 20-piece block in headless Chromium (playwright), loaded and drawn."""
    from _render_helpers import toy_meshes
    from test_viewer import CHROMIUM_ARGS, _chromium

    from interlock.show import viewer

    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright Python package is not installed")
    executable = _chromium()
    puzzle = voronoi_puzzle(6, 20, seed=4, pitch=5.0)
    meshes = toy_meshes(puzzle, inset=0.1)
    page_file = viewer.write_viewer(meshes, puzzle, tmp_path_factory.mktemp("viewer20"))
    data = viewer.viewer_data(meshes, puzzle)
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS, headless=True)
        page = browser.new_page(viewport={"width": 1000, "height": 700})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(page_file.resolve().as_uri())
        page.wait_for_function("window.interlock !== undefined", timeout=15000)
        page.wait_for_timeout(500)
        yield page, puzzle, meshes, data, errors
        browser.close()


def _overlap(a: dict, b: dict) -> bool:
    return abs(a["x"] - b["x"]) * 2 < a["width"] + b["width"] and abs(a["y"] - b["y"]) * 2 < a["height"] + b["height"]


def _inside(rect: dict, x: float, y: float) -> bool:
    return rect["x"] <= x <= rect["x"] + rect["width"] and rect["y"] <= y <= rect["y"] + rect["height"]


@pytest.mark.external
def test_viewer_shows_piece_numbers_in_the_scene(many_piece_page):
    page, puzzle, meshes, data, errors = many_piece_page
    assert errors == []
    view = page.locator("#view").bounding_box()
    labels = page.evaluate("window.interlock.labels()")
    assert [label["id"] for label in labels] == list(range(1, 21))
    assert [label["text"] for label in labels] == ["1 key"] + [str(n) for n in range(2, 21)]
    shown = [label for label in labels if label["shown"]]
    front = [label for label in shown if not label["behind"]]
    # every piece's number is in the scene, faded when its point is behind other pieces; a faded one
    # gives way where it would cover one in front
    assert len(front) >= 5 and len(shown) >= 15
    for label in labels:
        if not label["shown"]:
            assert label["gaveWay"] and label["behind"] and any(_overlap(label, other) for other in front), label
    for label in shown:
        assert _inside(view, label["x"], label["y"]), label
    # a number in front of the scene names the piece under it: a click there picks that piece
    for label in front[:3]:
        point = page.evaluate(f"window.interlock.pickablePoint({label['id']})")
        assert point is not None
    # the anchors lie inside their pieces
    for piece in data["pieces"]:
        anchor = np.array(piece["anchor"])
        cell = np.floor((anchor - puzzle.origin) / puzzle.pitch).astype(int)
        assert puzzle.labels[tuple(cell)] == piece["id"]
    # the numbers follow the checkbox
    page.locator("#numbers").uncheck()
    page.wait_for_function("window.interlock.labels().every(l => !l.shown)", timeout=15000)
    page.locator("#numbers").check()
    page.wait_for_function("window.interlock.labels().some(l => l.shown)", timeout=15000)


@pytest.mark.external
def test_viewer_refits_when_exploded(many_piece_page):
    page, puzzle, meshes, data, errors = many_piece_page
    home = page.evaluate("window.interlock.framing()")
    # fully exploded, the layout is far larger than the assembly the home camera frames
    corners = np.array([np.asarray(meshes[p["id"]].bounds) + np.array(p["explode"]) for p in data["pieces"]])
    exploded_radius = np.linalg.norm(corners[:, 1].max(axis=0) - corners[:, 0].min(axis=0)) / 2
    assert exploded_radius > 1.6 * data["radius"]
    page.locator("#explode").fill("1000")
    page.wait_for_function("window.interlock.state().explode === 1", timeout=15000)
    page.wait_for_timeout(300)
    framing = page.evaluate("window.interlock.framing()")
    assert framing["distance"] > 1.3 * home["distance"]  # the camera stepped back
    assert min(framing["lo"]) >= -1.0 and max(framing["hi"]) <= 1.0  # every piece inside the frame
    assert max(framing["hi"][0], -framing["lo"][0], framing["hi"][1], -framing["lo"][1]) > 0.7  # and it is used
    view = page.locator("#view").bounding_box()
    labels = [label for label in page.evaluate("window.interlock.labels()") if label["shown"]]
    assert len(labels) >= 15 and all(_inside(view, label["x"], label["y"]) for label in labels)
    page.locator("#explode").fill("0")
    page.wait_for_function("window.interlock.state().explode === 0", timeout=15000)
    page.wait_for_timeout(300)
    back = page.evaluate("window.interlock.framing()")
    assert back["distance"] < framing["distance"]
    assert min(back["lo"]) >= -1.0 and max(back["hi"]) <= 1.0


@pytest.mark.external
def test_viewer_shows_the_axis_triad(many_piece_page):
    page, *_ = many_piece_page
    view = page.locator("#view").bounding_box()
    axes = {a["axis"]: a for a in page.evaluate("window.interlock.axes()")}
    assert sorted(axes) == ["x", "y", "z"]
    for label in axes.values():  # in the lower left corner of the view
        assert _inside(view, label["x"], label["y"])
        assert label["x"] < view["x"] + 130 and label["y"] > view["y"] + view["height"] - 130
    assert axes["z"]["y"] < axes["x"]["y"] and axes["z"]["y"] < axes["y"]["y"]  # z points up on screen
    assert axes["x"]["x"] > axes["z"]["x"]  # +x to the right, as in the pictures' view
    image = Image.open(io.BytesIO(page.locator("#view").screenshot()))
    corner = np.asarray(image.convert("RGB"), dtype=int)[-100:, :100]
    for color in ((0xC7, 0x1F, 0x1F), (0x1A, 0x85, 0x1A), (0x1F, 0x47, 0xCC)):
        assert (np.abs(corner - np.array(color)).max(axis=2) < 40).sum() > 20, color


def test_make_writes_one_colouring_everywhere(tmp_path):
    """Through ``interlock.make`` and ``Result.write``: the SCAD file, the 3MF plate, the viewer and the pictures'
    legend carry the puzzle's colouring (neighbour-aware), the same per piece."""
    import ast
    import json
    import re
    import zipfile

    from lxml import html as lxml_html

    import interlock
    from interlock.show.palette import hex_to_rgb, rgb_uint8

    result = interlock.make(pieces=6, voxels=8, seed=1)
    folder = result.write(tmp_path / "out", formats=("scad", "3mf"))
    puzzle = result.puzzle
    expected = [tuple(int(v) for v in row) for row in rgb_uint8(puzzle_colors(puzzle.labels, puzzle.key))]

    def as_bytes(rgb):
        return tuple(int(round(float(c) * 255)) for c in rgb[:3])

    scad = (folder / "puzzle.scad").read_text()
    block = re.search(r"^piece_colors = (\[.*?\]);", scad, re.MULTILINE | re.DOTALL).group(1)
    assert [as_bytes(rgb) for rgb in ast.literal_eval(block)] == expected
    model = zipfile.ZipFile(folder / "plate-1.3mf").read("3D/3dmodel.model").decode()
    plate = {int(n): as_bytes(hex_to_rgb(h))
             for n, h in re.findall(r'<base name="piece-(\d+)[^"]*" displaycolor="(#[0-9A-F]{6})FF"', model)}
    assert plate == {p: expected[p - 1] for p in plate} and plate
    tree = lxml_html.fromstring((folder / "viewer.html").read_text())
    data = json.loads(tree.xpath("//script[@id='puzzle-data']")[0].text)
    assert [as_bytes(hex_to_rgb(p["color"])) for p in data["pieces"]] == expected
    legend = np.asarray(Image.open(folder / "assembled.png").convert("RGB"))
    for n, rgb in enumerate(expected):  # the legend's swatches: column at STILL_SIZE[0] + 8, rows 22 px apart
        from interlock.show.render import STILL_SIZE

        assert tuple(int(v) for v in legend[30 + 22 * n + 8, STILL_SIZE[0] + 8]) == rgb, n + 1
