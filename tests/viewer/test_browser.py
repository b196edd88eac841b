"""`datagen view` in a real browser: headless Chromium (the system's, driven by its chromedriver
through selenium) loads the page of a server the test started on a free port, and the scene it
draws holds the item's nodes; the item picker and its search change the scene."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from datagen.tools.show import read_item
from datagen.viewer import open_source
from tests.conftest import DATAGEN

CHROMIUM, CHROMEDRIVER = shutil.which("chromium"), shutil.which("chromedriver")
pytestmark = [
    pytest.mark.skipif(
        CHROMIUM is None or CHROMEDRIVER is None,
        reason="needs the system's Chromium and its driver (apt-get install chromium chromium-driver)",
    ),
]
webdriver = pytest.importorskip("selenium.webdriver", reason="needs selenium (the dev extra)")
pytest.importorskip("viser", reason="needs viser (the view extra)")
# The machine may have no network: nothing of Chromium's own may try to reach one.
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=1200,750",
]
# Screenshots land in the test's folder, and also here when set (to look at them, or keep them in CI).
SHOTS = os.environ.get("DATAGEN_VIEW_SCREENSHOTS")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def page(quickstart):
    """(url, process) of `datagen view` on the quickstart dataset, stopped after the module."""
    out, _, _ = quickstart
    port = _free_port()
    process = subprocess.Popen(
        [*DATAGEN, "view", str(out), "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        line = ""
        deadline = time.monotonic() + 120
        while "datagen view:" not in line and time.monotonic() < deadline and process.poll() is None:
            line = process.stdout.readline()
        assert "datagen view:" in line, f"the server did not start: {line!r}"
        assert f"http://localhost:{port}" in line
        yield f"http://127.0.0.1:{port}", out
        process.send_signal(signal.SIGINT)  # Ctrl-C: the server stops and the command exits 0
        # within 1 s on an idle 2-core machine; once, in a clean-clone CI run there, not within 30 s
        assert process.wait(timeout=120) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=30)


@pytest.fixture
def browser():
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in FLAGS:
        options.add_argument(flag)
    profile = tempfile.mkdtemp(prefix="datagen-chromium-")
    options.add_argument(f"--user-data-dir={profile}")
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_script_timeout(120)  # a page drawing in software on a loaded machine answers late
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _nodes(driver) -> set[str]:
    """The names of the nodes in the page's scene tree (viser's client keeps them by name)."""
    from selenium.common.exceptions import TimeoutException

    try:
        names = driver.execute_script(
            "return window.__viserSceneTree ? Object.keys(window.__viserSceneTree.getState()) : [];"
        )
    except TimeoutException:  # the page is busy drawing (software WebGL on a loaded machine): not yet
        return set()
    return set(names)


def _wait(driver, condition, what: str, timeout: float = 240.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.25)
    pytest.fail(f"the page never showed {what}; nodes: {sorted(_nodes(driver))[:20]}")


def _screenshot(driver, path: Path) -> np.ndarray:
    """Save a screenshot; its pixels [H,W,3] in [0, 1]."""
    import matplotlib.image

    path.parent.mkdir(parents=True, exist_ok=True)
    driver.save_screenshot(str(path))
    if SHOTS:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(SHOTS) / path.name)
    return matplotlib.image.imread(str(path))[..., :3]


def _canvas_pixels(image: np.ndarray) -> np.ndarray:
    """The pixels of the 3D canvas (the whole window) where neither the side panel (right) nor the
    renderer's notice (top left) covers it: the lower three quarters of its left 60 %."""
    height, width = image.shape[:2]
    return image[height // 4 :, : int(0.6 * width)]


def _drawn_canvas(driver, path: Path, timeout: float = 240.0) -> np.ndarray:
    """The canvas's pixels once it shows the scene (meshes fade in, and a loaded machine draws
    slowly): screenshots until at least 5 % of it differs from the background with some contrast,
    or the time is up (the last one, which the caller's assertions then refuse)."""
    deadline = time.monotonic() + timeout
    while True:
        canvas = _canvas_pixels(_screenshot(driver, path))
        if (_drawn_share(canvas) > 0.05 and canvas.std() > 0.05) or time.monotonic() > deadline:
            return canvas
        time.sleep(1.0)


def _drawn_share(pixels: np.ndarray) -> float:
    """The share of pixels that differ from the background (the most common colour)."""
    flat = np.round(pixels.reshape(-1, 3) * 255).astype(np.int64)
    codes = flat[:, 0] * 65536 + flat[:, 1] * 256 + flat[:, 2]
    values, counts = np.unique(codes, return_counts=True)
    background = values[np.argmax(counts)]
    return float((codes != background).mean())


def _scene_nodes(out: Path, key: str) -> set[str]:
    """The nodes the viewer names for scene `key`: the item, each object by key, surface, pairs, tray."""
    ds = read_item(open_source(out).record, "scenes", key)["datasets"]
    keys = [k.decode() for k in ds["object_ids"]]
    return {f"/{key}", f"/{key}/tray", f"/{key}/tsdf_surface", f"/{key}/pairs"} | {
        f"/{key}/objects/{k}" for k in keys
    }


def test_the_page_draws_the_first_scene_with_its_nodes_named_by_key(page, browser, tmp_path):
    url, out = page
    browser.get(url)
    _wait(
        browser,
        lambda: browser.execute_script("return document.querySelector('canvas') !== null"),
        "a canvas",
    )
    first = open_source(out).keys["scenes"][0]
    expected = _scene_nodes(out, first)
    _wait(browser, lambda: expected <= _nodes(browser), f"the nodes of {first}")
    canvas = _drawn_canvas(browser, tmp_path / "view-first-scene.png")
    assert canvas.size > 0
    assert _drawn_share(canvas) > 0.05, "the 3D canvas is (nearly) blank"
    assert canvas.std() > 0.05
    # the panel says what is shown and the dataset's counts
    text = browser.find_element("tag name", "body").text
    assert f"scene {first}" in text and "objects: 18 ok" in text


def _input_after(driver, label: str):
    """The input of the panel's control labelled `label`."""
    return driver.find_element("xpath", f"//*[normalize-space(text())='{label}']/following::input[1]")


def test_the_item_picker_and_its_search_change_the_scene(page, browser, tmp_path):
    url, out = page
    keys = open_source(out).keys["scenes"]
    browser.get(url)
    first, second, third = keys[0], keys[1], keys[3]
    _wait(browser, lambda: _scene_nodes(out, first) <= _nodes(browser), f"the nodes of {first}")
    before = _drawn_canvas(browser, tmp_path / "view-picker-before.png")
    # the item picker: open it, choose the second scene
    _input_after(browser, "item").click()
    option = _wait(
        browser,
        lambda: [
            e for e in browser.find_elements("css selector", "[role='option']") if e.text.strip() == second
        ],
        f"the option {second}",
    )
    option[0].click()
    _wait(browser, lambda: _scene_nodes(out, second) <= _nodes(browser), f"the nodes of {second}")
    _wait(browser, lambda: f"/{first}" not in _nodes(browser), f"{first} removed")
    time.sleep(2)  # the new meshes fade in
    after = _drawn_canvas(browser, tmp_path / "view-picker-after.png")
    assert before.shape == after.shape and np.abs(before - after).mean() > 0.002
    # the search narrows the picker to the keys holding its words, and the first match is drawn
    search = _input_after(browser, "search")
    search.send_keys(third.rsplit("_", 1)[1])
    _wait(browser, lambda: _scene_nodes(out, third) <= _nodes(browser), f"the nodes of {third}")
    assert f"/{second}" not in _nodes(browser)
    assert "1 of " in browser.find_element("tag name", "body").text
    _screenshot(browser, tmp_path / "view-search.png")
