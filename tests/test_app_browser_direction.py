"""Art direction end to end in headless Chromium, in two tabs on one app: rewind with the
history slider, grow on from the earlier state, box-pick a region, undo a slider, start a scene
from the library.  Both tabs must agree after every stage."""

from __future__ import annotations

import numpy as np
import pytest
from test_app_browser import (
    VIEWPORT,
    _click_button,
    _focus_slider,
    _status,
    _wait,
)

pytestmark = pytest.mark.browser

STOP_AT = 6000


@pytest.fixture(scope="module")
def app():
    from cabbage.app.main import App

    a = App(host="127.0.0.1", port=0, max_vertices=STOP_AT).start()  # engine in a process
    yield a
    a.stop()


_CLICK_PREFIX = """prefix => {
    const b = [...document.querySelectorAll('button')]
        .find(e => e.textContent.trim().startsWith(prefix));
    if (!b || b.disabled) return null;
    b.click();
    return b.textContent.trim();
}"""


def _agree(app, page, other, what: str) -> tuple[int, int, int, int]:
    """Both tabs show the engine's state on show (the same status line)."""
    def same():
        a, b = _status(page), _status(other)
        step = app.controller.shown.step
        return a is not None and a == b and a[0] == step and a
    return _wait(same, 60, f"both tabs to show the same state ({what})")


def test_rewind_grow_on_box_pick_undo_and_a_library_scene_in_two_tabs(app, browser):
    page = browser.new_page(viewport=VIEWPORT)
    other = browser.new_page(viewport=VIEWPORT)
    try:
        page.goto(app.url)
        other.goto(app.url)
        c = app.controller

        # the default form grows to the stop-at count and pauses there
        _wait(lambda: not c.playing and c.snapshot.n_vertices >= STOP_AT, 120,
              "the growth to pause at the stop-at count")
        tip = _agree(app, page, other, "the grown form")
        first_branch = c.shown.branch

        # rewind: the history slider shows an earlier step with fewer vertices, in both tabs
        assert _focus_slider(page, "history") == str(tip[0])
        page.keyboard.press("Home")
        for _ in range(40):
            page.keyboard.press("ArrowRight")
        _wait(lambda: c.shown.step == 40 and not c.shown.live, 30, "step 40 on show")
        earlier = _agree(app, page, other, "the rewound state")
        assert earlier[0] == 40 and earlier[1] < tip[1]
        assert "earlier state" in page.evaluate("() => document.body.innerText")

        # Play grows on from step 40 (a new branch); the old states stay in their branch
        _click_button(page, "Play")
        _wait(lambda: c.shown.live and c.shown.branch != first_branch and c.shown.step > 41,
              60, "growth on a new branch from step 40")
        info = c.history_info()
        assert len(info["branches"]) == 2 and info["lo"] == 0
        _wait(lambda: not c.playing, 120, "the branch to reach the stop-at count")
        _agree(app, page, other, "the new branch's newest state")

        # a box dragged over the middle of the canvas picks several visible vertices
        before = _status(page)
        _click_button(page, "Box pick")
        # the tab's notification comes after the box gesture was switched on for it
        _wait(lambda: "Drag a box over the mesh" in page.evaluate(
            "() => document.body.innerText"), 20, "the box selection to be armed")
        cx, cy = VIEWPORT["width"] // 2 - 150, VIEWPORT["height"] // 2  # the mesh's centre
        page.mouse.move(cx - 40, cy - 30)
        page.mouse.down()
        page.mouse.move(cx, cy, steps=4)
        page.mouse.move(cx + 40, cy + 30, steps=4)
        page.mouse.up()
        boxed = _wait(lambda: (s := _status(page)) and s[3] > before[3] + 3 and s, 30,
                      "several vertices picked by the box")
        _agree(app, page, other, "the box pick")
        picked = c.snapshot.picked
        assert picked.sum() == boxed[3] and c.engine_params.sources == "both"
        # a click in the middle of the box toggles the vertex it lands on: one the box picked
        # is unpicked.  (The click takes the nearest vertex of the face it hits; on a ruffled
        # form that vertex can lie behind another ruffle at its own pixel, so the box, which
        # takes only what is visible at each vertex, may have left it out: then it is picked.)
        boxed_ids = set(c.snapshot.ids[c.snapshot.picked].tolist())
        page.mouse.click(cx, cy)
        clicked = _wait(lambda: (s := _status(page)) and abs(s[3] - boxed[3]) == 1 and s, 30,
                        "the click to toggle one vertex")
        _agree(app, page, other, "the click")
        toggled = boxed_ids ^ set(c.snapshot.ids[c.snapshot.picked].tolist())
        assert len(toggled) == 1
        assert (toggled <= boxed_ids) == (clicked[3] == boxed[3] - 1)
        page.mouse.click(cx, cy)  # the same place again toggles it back
        _wait(lambda: (s := _status(page)) and s[3] == boxed[3], 30, "the click to toggle back")
        _agree(app, page, other, "the second click")

        # undo restores a slider's value, in the engine and in both tabs' sliders
        assert _focus_slider(other, "cutoff") == "0.5"
        other.keyboard.press("End")
        _wait(lambda: c.engine_params.cutoff == 0.99, 20, "cutoff = 0.99 in the engine")
        _wait(lambda: _focus_slider(page, "cutoff") == "0.99", 20, "the first tab's slider")
        label = _wait(lambda: page.evaluate(_CLICK_PREFIX, "Undo cutoff"), 20,
                      "an enabled 'Undo cutoff' button")
        assert label == "Undo cutoff"
        _wait(lambda: c.engine_params.cutoff == 0.5, 20, "cutoff back to 0.5 in the engine")
        for tab in (page, other):
            _wait(lambda t=tab: _focus_slider(t, "cutoff") == "0.5", 20, "the sliders to follow")

        # a scene from the library starts a new run at once, with its limits
        box = other.get_by_label("scene", exact=True).first
        box.click()
        other.get_by_role("option", name="petal").click()
        _wait(lambda: c.label == "petal.toml" and c.max_vertices == 8000, 30, "petal.toml")
        assert c.engine_params.bending_stiffness == 0.03 and c.engine_params.gravity == 0.05
        start = c.snapshot.step
        _wait(lambda: c.playing and c.snapshot.step > start + 5, 60, "petal to grow")
        c.pause()
        _wait(lambda: not c.playing, 20, "pause")
        final = _agree(app, page, other, "the petal run")
        assert final[2] > 0 and np.isfinite(c.snapshot.V).all()
        assert len(c.history_info()["branches"]) == 3  # the earlier run is still there
    finally:
        other.close()
        page.close()
