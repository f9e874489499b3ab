"""A streaming tab draws the surface in every render: headless Chromium (software WebGL) on the
real app, growing.

The viewer drops a GLB's old mesh as soon as a new one arrives and shows the new one once
three.js has parsed it; a part that three.js loads asynchronously (a texture's image) left the
surface out of every render until it had decoded -- with software WebGL most renders of a
streaming tab were empty and most frames were never drawn.  The page counts, per WebGL render,
the largest ``drawElements`` it made: the surface's are thousands of indices, viser's
background plane is 6.
"""

from __future__ import annotations

import time

import pytest
from cabbage.app.view import BACKGROUND_INDICES as BACKGROUND
from cabbage.app.view import RENDER_PROBE_JS
from test_app_browser import VIEWPORT, _wait

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def app():
    from cabbage.app.main import App

    a = App(host="127.0.0.1", port=0, playing=False, max_vertices=6000).start()
    yield a
    a.stop()


def test_renders_of_a_streaming_tab_show_the_surface(app, browser):
    page = browser.new_page(viewport=VIEWPORT)
    try:
        page.add_init_script(RENDER_PROBE_JS)
        page.goto(app.url)
        _wait(lambda: page.evaluate(f"window.__renders.some(r => r[1] > {BACKGROUND})"), 120,
              "the first render of the surface")
        _wait(lambda: app.tabs, 30, "the tab")
        tab = app.tabs[0]
        time.sleep(1.0)
        start = page.evaluate("window.__renders.length")
        taken = len(tab.ack_times)
        app.controller.play()
        _wait(lambda: len(tab.ack_times) >= taken + 40 or not app.controller.playing, 300,
              "40 frames taken in by the tab")
        app.controller.pause()
        renders = page.evaluate("window.__renders")[start:]
    finally:
        page.close()
    frames = len(tab.ack_times) - taken
    empty = sum(1 for _, c in renders if c <= BACKGROUND)
    assert frames >= 20 and len(renders) >= 10, "too few frames or renders to tell"
    # the viewer may catch a render between React's commit of a new GLB and the end of its
    # parse; with a part loaded asynchronously nine renders in ten were empty
    assert empty <= len(renders) // 5, (
        f"{empty} of {len(renders)} renders while {frames} frames streamed drew no surface")
