"""The HTML page, opened in a real headless browser (Debian's chromium, driven by
selenium): no console errors, a drawn canvas, a slider and buttons that change it."""

from __future__ import annotations

import io
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

import gcode_dem as gd

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")


@pytest.fixture(scope="module")
def page(sliced_result, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("page") / "part.html"
    r = run_cli("view", str(sliced_result), "-o", str(out))
    assert r.returncode == 0, r.stderr
    return out


def test_page_is_self_contained(page):
    html = page.read_text()
    assert "plotly.js" in html or "Plotly" in html
    scripts = re.findall(r"<script[^>]*\bsrc=[\"']([^\"']+)", html)
    assert scripts == []  # nothing fetched: plotly.js is in the page
    assert re.findall(r"<link[^>]*\bhref=", html) == []


def test_decimation_shown_on_the_page(sliced_result, tmp_path):
    shown = gd.view(sliced_result, tmp_path / "small.html", gd_budget(max_points=400))
    assert shown["every"] == 5 and shown["elements_shown"] == len(range(0, 1656, 5))
    assert shown["frames_shown"] <= 150
    html = (tmp_path / "small.html").read_text()
    assert "332 of 1,656 elements (every 5th)" in html


def gd_budget(**kw):
    from gcode_dem.view import Budget

    return Budget(**kw)


@pytest.fixture(scope="module")
def browser():
    if not (CHROMIUM and CHROMEDRIVER):
        if os.environ.get("CI"):
            pytest.fail("CI needs chromium and chromedriver (.ci/run installs them)")
        pytest.skip("no chromium/chromedriver here: apt-get install chromium chromium-driver")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--use-angle=swiftshader",  # WebGL in software
        "--enable-unsafe-swiftshader",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1400,900",
    ):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
    yield driver
    driver.quit()


def _screenshot(driver) -> np.ndarray:
    from PIL import Image

    return np.array(Image.open(io.BytesIO(driver.get_screenshot_as_png())).convert("RGB"))


def _scene(driver, image: np.ndarray) -> np.ndarray:
    """The part of the screenshot the 3D scene covers."""
    rect = driver.execute_script(
        "var r = document.querySelector('#gcode-dem #scene').getBoundingClientRect();"
        "return {x: r.left, y: r.top, width: r.width, height: r.height};"
    )
    assert rect["width"] > 100 and rect["height"] > 100, rect
    ratio = image.shape[1] / driver.execute_script("return window.innerWidth")
    x0, y0 = int(rect["x"] * ratio), int(rect["y"] * ratio)
    return image[y0 : y0 + int(rect["height"] * ratio), x0 : x0 + int(rect["width"] * ratio)]


def _wait_drawn(driver, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if driver.execute_script(
            "var g = document.getElementById('gcode-dem');"
            "return !!(g && g._fullLayout && document.querySelector('canvas'));"
        ):
            time.sleep(1.0)  # (the WebGL scene draws after the layout)
            return
        time.sleep(0.2)
    raise AssertionError("the page did not draw its figure")


def test_page_in_a_browser(page, browser):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    browser.get(page.as_uri())
    _wait_drawn(browser)
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert errors == []
    before = _scene(browser, _screenshot(browser))
    colours = np.unique(before.reshape(-1, 3), axis=0)
    assert before.std() > 5 and len(colours) > 50  # drawn, not blank, many colours
    active = "return document.getElementById('gcode-dem')._fullLayout.sliders[0].active"
    start = browser.execute_script(active)

    # the slider: a click near its left end goes back to the first frames
    rail = browser.find_element(By.CSS_SELECTOR, "rect.slider-rail-rect")
    width = rail.rect["width"]
    ActionChains(browser).move_to_element_with_offset(rail, int(-width * 0.45), 0).click().perform()
    time.sleep(1.5)
    assert browser.execute_script(active) < start
    after = _scene(browser, _screenshot(browser))
    changed = (np.abs(after.astype(int) - before.astype(int)).sum(axis=2) > 30).mean()
    assert changed > 0.002, f"the slider changed {changed:.4%} of the scene"

    # a button switches to per-contact healing
    button = browser.find_element(By.XPATH, "//*[name()='text' and contains(., 'healing')]")
    ActionChains(browser).click(button).perform()
    time.sleep(1.5)
    visible = browser.execute_script(
        "return document.getElementById('gcode-dem').data"
        ".filter(t => t.visible !== false && t.type === 'scatter3d').map(t => t.name)"
    )
    assert any("healing" in name for name in visible)
    assert not any(name == "temperature" for name in visible)
    healed = _scene(browser, _screenshot(browser))
    assert (np.abs(healed.astype(int) - after.astype(int)).sum(axis=2) > 30).mean() > 0.002
    assert [e for e in browser.get_log("browser") if e["level"] == "SEVERE"] == []
