"""otsil studio end to end in a real headless Chromium (Selenium).

Loads the page, drags a control point of the outline with the mouse, runs a
short follow, and checks that the mask changed, frames arrived, and the
downloaded OBJ is a valid mesh. Needs Debian's ``chromium`` and
``chromium-driver`` (``.ci/run`` installs them) and ``selenium`` (the test
extra); skips with the reason when any is missing.
"""

from __future__ import annotations

import os
import shutil
import time

import numpy as np
import pytest
from test_studio import right_arm_box

from otsil import data, normalize
from otsil.io import load_mesh
from otsil.studio import make_server
from otsil.studio.client import running

RES = 96


def _browser() -> tuple[str, str]:
    chrome = next(
        (p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p),
        None,
    )
    driver = shutil.which("chromedriver")
    if chrome is None or driver is None:
        pytest.skip(
            "no Chromium and chromedriver on PATH "
            "(Debian: apt-get install chromium chromium-driver)"
        )
    return chrome, driver


def start_chromium(download_dir, size=(1400, 1000)):
    """A headless Chromium under Selenium that saves downloads into ``download_dir``."""
    pytest.importorskip("selenium", reason="selenium is not installed (pip install -e '.[test]')")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chrome, driver = _browser()
    options = webdriver.ChromeOptions()
    options.binary_location = chrome
    for arg in ("--headless=new", "--disable-gpu", "--disable-dev-shm-usage",
                f"--window-size={size[0]},{size[1]}"):  # fmt: skip
        options.add_argument(arg)
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        options.add_argument("--no-sandbox")  # Chromium refuses to run as root with its sandbox
    options.add_experimental_option(
        "prefs",
        {"download.default_directory": str(download_dir), "download.prompt_for_download": False},
    )
    return webdriver.Chrome(options=options, service=Service(driver))


def wait_for(browser, script: str, timeout: float = 60.0):
    """Poll a JavaScript expression until it is truthy; its value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = browser.execute_script(f"return {script};")
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {script}; page says: {page_text(browser)}")


def page_text(browser) -> str:
    return browser.execute_script(
        "return ['message', 'edit-status', 'run-status']"
        ".map((id) => document.getElementById(id).textContent).join(' | ');"
    )


def drag(browser, element, start, end, steps: int = 4):
    """Press at ``start`` and move to ``end`` (pixels of the element, from its top-left corner)."""
    from selenium.webdriver.common.action_chains import ActionChains

    w, h = element.size["width"], element.size["height"]
    offset = (round(start[0] - w / 2), round(start[1] - h / 2))  # Selenium 4: from the centre
    chain = ActionChains(browser).move_to_element_with_offset(element, *offset).click_and_hold()
    dx, dy = (end[0] - start[0]) / steps, (end[1] - start[1]) / steps
    for _ in range(steps):
        chain = chain.move_by_offset(round(dx), round(dy)).pause(0.1)
    chain.release().perform()


def test_drag_follow_download_in_chromium(tmp_path):
    from selenium.webdriver.common.by import By

    puppet = normalize(data.load("puppet"))
    browser = start_chromium(tmp_path)
    try:
        with running(make_server(puppet, RES, name="puppet")) as server:
            browser.get(server.url)
            wait_for(browser, "window.studio && window.studio.ready", 30)
            handles = browser.execute_script("return window.studio.handles;")
            assert len(handles) == 16
            editor = browser.find_element(By.ID, "editor")
            scale = editor.size["width"] / RES  # CSS pixels per mask pixel
            k = int(np.argmax([x for x, _ in handles]))  # the right hand
            x, y = handles[k][0] * scale, handles[k][1] * scale
            drag(browser, editor, (x, y), (x, y - 12 * scale))
            wait_for(browser, "window.studio.changed > 0", 30)
            (session,) = server.sessions.values()
            changed = session.edited ^ session.original
            assert changed.sum() > 20 and session.n_edits == 1
            rows = np.flatnonzero(changed.any(axis=1))
            assert rows.min() < handles[k][1] - 6  # the outline went up where it was dragged

            # rotate a part: box the left arm, then turn the handle about the proposed pivot
            browser.find_element(By.CSS_SELECTOR, "input[value=rotate]").click()
            before = session.edited
            x0, y0, x1, y1 = right_arm_box(before[:, ::-1])  # the arm on the image's left
            x0, x1 = RES - x1, RES - x0
            drag(browser, editor, (x0 * scale, y0 * scale), (x1 * scale, y1 * scale))
            wait_for(browser, "window.studio.selection && window.studio.selection.arm", 30)
            sel = browser.execute_script("return window.studio.selection;")
            (px, py), (ax, ay) = sel["pivot"], sel["arm"]
            assert x1 - 3 <= px <= x1 and y0 <= py <= y1  # the seam: the box's edge at the shoulder
            # drag the handle a quarter turn clockwise on screen: the left arm goes up
            hx, hy = px + ax, py + ay
            drag(browser, editor, (hx * scale, hy * scale), ((px - ay) * scale, (py + ax) * scale))
            wait_for(browser, "window.studio.selection === null", 30)  # committed
            assert session.n_edits == 2
            turned = session.edited ^ before
            assert turned[: int(py) - 5, : int(px)].sum() > 20  # foreground above the shoulder

            iterations = browser.find_element(By.ID, "iterations")
            iterations.clear()
            iterations.send_keys("4")
            browser.find_element(By.ID, "follow").click()
            done = wait_for(browser, "window.studio.done", 90)
            assert done["stopped"] == "iterations" and done["iteration"] == 4
            assert browser.execute_script("return window.studio.frames;") == 4
            src = browser.find_element(By.ID, "frame").get_attribute("src")
            assert src.startswith("data:image/png;base64,")
            curve = browser.execute_script("return window.studio.iou.length;")
            assert curve == 5  # iterations 0 to 4 on the IoU curve

            browser.find_element(By.ID, "download-obj").click()
            path = tmp_path / "puppet-final.obj"
            end = time.monotonic() + 30
            while not path.exists() and time.monotonic() < end:
                time.sleep(0.1)
            assert path.exists(), f"no download; folder holds {sorted(os.listdir(tmp_path))}"
            mesh = load_mesh(path)
            assert np.array_equal(mesh.faces, puppet.faces)
            assert np.abs(mesh.vertices - puppet.vertices).max() > 0
            assert np.allclose(mesh.vertices, session.run.final.vertices)
            # a bad upload: the server's message shows on the page, the mask stays
            from PIL import Image

            Image.new("L", (RES + 1, RES), 255).save(tmp_path / "wrong.png")
            browser.find_element(By.ID, "upload").send_keys(str(tmp_path / "wrong.png"))
            shown = wait_for(browser, "document.getElementById('message').textContent", 30)
            assert f"{RES + 1}x{RES} pixels" in shown and "wrong.png" in shown
            assert session.n_edits == 2
            browser.save_screenshot(str(tmp_path / "studio.png"))
            assert (tmp_path / "studio.png").stat().st_size > 10_000
    finally:
        browser.quit()
