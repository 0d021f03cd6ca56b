"""Make docs/images/studio.png: the studio page in headless Chromium after a real edit and follow.

The same gestures as ``bench_studio.py``, with the mouse: drag a box around the
puppet's arm on the image's right, drag the rotation handle 45° about the
pivot the page proposes, press Follow with the page's defaults, and take the
screenshot once the run is done. Needs Chromium, chromedriver and selenium
(see tests/test_studio_browser.py, whose helpers it uses).

Run: ``python benchmarks/studio_screenshot.py [--out docs/images/studio.png]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from test_studio_browser import drag, start_chromium, wait_for  # noqa: E402

from benchmarks.bench_studio import ANGLE, RES, arm_box  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "images" / "studio.png"))
    args = parser.parse_args()

    from selenium.webdriver.common.by import By

    from otsil import data, normalize
    from otsil.studio import make_server
    from otsil.studio.client import running

    mesh = normalize(data.load("puppet"))
    with tempfile.TemporaryDirectory() as tmp:
        browser = start_chromium(tmp, size=(1260, 1160))
        try:
            with running(make_server(mesh, RES, name="puppet")) as server:
                browser.get(server.url)
                wait_for(browser, "window.studio && window.studio.ready", 30)
                browser.find_element(By.CSS_SELECTOR, "input[value=rotate]").click()
                editor = browser.find_element(By.ID, "editor")
                s = editor.size["width"] / RES
                (session,) = server.sessions.values()
                x0, y0, x1, y1 = arm_box(session.original)
                drag(browser, editor, (x0 * s, y0 * s), (x1 * s, y1 * s))
                wait_for(browser, "window.studio.selection && window.studio.selection.arm")
                sel = browser.execute_script("return window.studio.selection;")
                (px, py), (ax, ay) = sel["pivot"], sel["arm"]
                steps = 9  # along the arc, as a hand would
                path = []
                for k in range(steps + 1):
                    a = -math.radians(ANGLE) * k / steps  # counter-clockwise on a y-down screen
                    path.append(((px + ax * math.cos(a) - ay * math.sin(a)) * s,
                                 (py + ax * math.sin(a) + ay * math.cos(a)) * s))  # fmt: skip
                from selenium.webdriver.common.action_chains import ActionChains

                w, h = editor.size["width"], editor.size["height"]
                chain = ActionChains(browser).move_to_element_with_offset(
                    editor, round(path[0][0] - w / 2), round(path[0][1] - h / 2)
                )
                chain = chain.click_and_hold()
                for (xa, ya), (xb, yb) in zip(path, path[1:], strict=False):
                    chain = chain.move_by_offset(round(xb - xa), round(yb - ya)).pause(0.15)
                chain.release().perform()
                wait_for(browser, "window.studio.changed > 0", 30)
                changed = int((session.edited ^ session.original).sum())
                print(f"edit: {session.n_edits} edit(s), {changed} pixels changed", flush=True)
                t0 = time.perf_counter()
                browser.find_element(By.ID, "follow").click()
                wait_for(browser, "window.studio.frames > 0", 30)
                print(f"first frame shown after {time.perf_counter() - t0:.2f} s", flush=True)
                done = wait_for(browser, "window.studio.done", 600)
                print(f"done: {done}", flush=True)
                browser.execute_script("window.scrollTo(0, 0);")
                Path(args.out).parent.mkdir(parents=True, exist_ok=True)
                browser.save_screenshot(args.out)
                print(f"wrote {args.out}")
        finally:
            browser.quit()


if __name__ == "__main__":
    main()
