"""viewer.html: one self-contained file; in a real headless browser it draws, explodes, steps, picks."""

from __future__ import annotations

import base64
import io
import json
import shutil
import webbrowser
from pathlib import Path

import numpy as np
import pytest
from _render_helpers import palette_hits, toy_colors, toy_meshes, toy_puzzle, write_puzzle_dir
from lxml import html as lxml_html
from PIL import Image

from interlock.errors import BadInputError
from interlock.show import viewer

CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run",
                 # WebGL without a GPU: SwiftShader through ANGLE (newer Chromium wants the opt-in flag)
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


@pytest.fixture(scope="module")
def page_file(tmp_path_factory) -> Path:
    puzzle = toy_puzzle()
    return viewer.write_viewer(toy_meshes(puzzle), puzzle, tmp_path_factory.mktemp("viewer"))


def test_page_is_self_contained_and_deterministic(page_file, tmp_path):
    text = page_file.read_text(encoding="utf-8")
    tree = lxml_html.fromstring(text)
    assert not tree.xpath("//script[@src]")
    assert not tree.xpath("//iframe | //img | //object | //embed")
    assert all(h.startswith("data:") for h in tree.xpath("//link/@href"))
    scripts = [s.text or "" for s in tree.xpath("//script[not(@type)]")]
    assert len(scripts) == 3 and 'REVISION' in scripts[0] and "OrbitControls" in scripts[1]
    puzzle = toy_puzzle()
    again = viewer.write_viewer(toy_meshes(puzzle), puzzle, tmp_path / "again.html")
    assert again.read_bytes() == page_file.read_bytes()


def test_embedded_geometry_matches_the_meshes(page_file):
    tree = lxml_html.fromstring(page_file.read_text(encoding="utf-8"))
    data = json.loads(tree.xpath("//script[@id='puzzle-data']")[0].text)
    puzzle = toy_puzzle()
    meshes = toy_meshes(puzzle)
    assert [p["id"] for p in data["pieces"]] == [1, 2, 3, 4]
    assert data["key"] == 1 and [s["piece"] for s in data["steps"]] == [1, 2, 3]
    for piece in data["pieces"]:
        vertices = np.frombuffer(base64.b64decode(piece["positions"]), dtype="<f4").reshape(-1, 3)
        faces = np.frombuffer(base64.b64decode(piece["index"]), dtype="<u4").reshape(-1, 3)
        mesh = meshes[piece["id"]]
        assert len(faces) == len(mesh.faces)
        assert np.allclose(vertices.min(axis=0), mesh.bounds[0]) and np.allclose(vertices.max(axis=0), mesh.bounds[1])
        assert piece["voxels"] == int((puzzle.labels == piece["id"]).sum())
        assert piece["direction"] == puzzle.direction_of(piece["id"])
    assert data["pieces"][3]["explode"] == [0, 0, 0] and data["pieces"][3]["slide"] == [0, 0, 0]


def test_open_viewer_without_browser_returns_the_address(page_file, monkeypatch):
    def no_browser(*args, **kwargs):
        raise webbrowser.Error("none")

    monkeypatch.setattr(webbrowser, "get", no_browser)
    message = viewer.open_viewer(page_file.parent)
    assert page_file.resolve().as_uri() in message and message.startswith("no graphical browser")
    with pytest.raises(BadInputError):
        viewer.open_viewer(page_file.parent / "missing")


def test_open_viewer_uses_a_graphical_browser(page_file, monkeypatch):
    opened = []

    class FakeBrowser(webbrowser.BackgroundBrowser):
        def open(self, url, new=0, autoraise=True):
            opened.append(url)
            return True

    monkeypatch.setattr(webbrowser, "get", lambda *a, **k: FakeBrowser("fake"))
    assert viewer.open_viewer(page_file) == f"opened {page_file.resolve().as_uri()}"
    assert opened == [page_file.resolve().as_uri()]
    # a console browser (lynx, w3m) cannot show WebGL: only the address is returned
    monkeypatch.setattr(webbrowser, "get", lambda *a, **k: webbrowser.GenericBrowser("lynx"))
    assert viewer.open_viewer(page_file).startswith("no graphical browser")
    assert len(opened) == 1


def test_open_viewer_writes_a_missing_page_from_puzzle_json(tmp_path, monkeypatch):
    puzzle = toy_puzzle()
    folder = write_puzzle_dir(tmp_path / "out", toy_meshes(puzzle), puzzle)
    monkeypatch.setattr(webbrowser, "get", lambda *a, **k: (_ for _ in ()).throw(webbrowser.Error("none")))
    message = viewer.open_viewer(folder)
    assert (folder / "viewer.html").is_file() and (folder / "viewer.html").resolve().as_uri() in message
    assert '"voxels":8' in (folder / "viewer.html").read_text()  # piece 4, from puzzle.json


def _chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.skip("chromium is not installed (Debian package chromium)")
    return path


@pytest.fixture(scope="module")
def browser_page(page_file):
    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright Python package is not installed")
    executable = _chromium()
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS, headless=True)
        page = browser.new_page(viewport={"width": 1000, "height": 700})
        events = {"errors": [], "requests": []}
        page.on("console", lambda m: events["errors"].append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: events["errors"].append(str(e)))
        page.on("request", lambda r: events["requests"].append(r.url))
        page.goto(page_file.resolve().as_uri())
        page.wait_for_function("window.interlock !== undefined", timeout=15000)
        page.wait_for_timeout(500)
        yield page, events, page_file.resolve().as_uri()
        browser.close()


def _canvas(page) -> Image.Image:
    return Image.open(io.BytesIO(page.locator("#view").screenshot()))


def _wait_state(page, condition: str) -> dict:
    page.wait_for_function(f"(() => {{ const s = window.interlock.state(); return {condition}; }})()", timeout=15000)
    return page.evaluate("window.interlock.state()")


@pytest.mark.external
def test_loads_offline_without_errors_and_draws_every_piece(browser_page):
    page, events, url = browser_page
    assert events["errors"] == []
    assert events["requests"] == [url]  # the page itself and nothing else
    assert palette_hits(_canvas(page), toy_colors(), min_pixels=500) == {1, 2, 3, 4}


@pytest.mark.external
def test_explode_slider_moves_pieces(browser_page):
    page, _, _ = browser_page
    before = np.asarray(_canvas(page))
    page.locator("#explode").fill("1000")
    state = _wait_state(page, "s.explode === 1")
    page.wait_for_timeout(200)
    after = np.asarray(_canvas(page))
    assert state["explode"] == 1
    assert (np.abs(before.astype(int) - after.astype(int)).sum(axis=2) > 30).mean() > 0.01
    page.locator("#explode").fill("0")
    _wait_state(page, "s.explode === 0")


@pytest.mark.external
def test_step_buttons_play_the_disassembly(browser_page):
    page, _, _ = browser_page
    before = np.asarray(_canvas(page))
    page.click("#next")
    state = _wait_state(page, "s.position === 1")
    assert state["visible"] == [2, 3, 4]  # the key slid out and left
    assert "piece 1 slides +x" in page.inner_text("#stepinfo")
    assert not np.array_equal(before, np.asarray(_canvas(page)))
    page.click("#back")
    assert _wait_state(page, "s.position === 0")["visible"] == [1, 2, 3, 4]
    page.click("#play")
    state = _wait_state(page, "s.position === 3")
    assert state["visible"] == [4]
    assert palette_hits(_canvas(page), toy_colors(), min_pixels=500) == {4}
    for _ in range(3):
        page.click("#back")
    assert _wait_state(page, "s.position === 0")["visible"] == [1, 2, 3, 4]


@pytest.mark.external
def test_click_shows_piece_info_and_checkbox_hides_it(browser_page):
    page, _, _ = browser_page
    point = page.evaluate("window.interlock.pickablePoint(1)")
    assert point is not None
    page.mouse.click(point[0], point[1])
    assert _wait_state(page, "s.selected === 1")["selected"] == 1
    info = page.inner_text("#info")
    assert "Piece 1 (key)" in info and "6 voxels" in info and "slides +x" in info
    box = page.locator("#view").bounding_box()
    page.mouse.click(box["x"] + 5, box["y"] + 5)  # empty background: nothing selected
    assert _wait_state(page, "s.selected === null")["selected"] is None
    assert page.inner_text("#info").startswith("Click a piece")
    page.locator("input[data-piece='2']").uncheck()
    state = _wait_state(page, "!s.visible.includes(2)")
    assert state["visible"] == [1, 3, 4]
    page.wait_for_timeout(200)
    assert palette_hits(_canvas(page), toy_colors(), min_pixels=500) == {1, 3, 4}
    page.locator("input[data-piece='2']").check()
    _wait_state(page, "s.visible.includes(2)")
