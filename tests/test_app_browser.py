"""End to end: the real app in headless Chromium (playwright), on the real Simulation.

The page must render the coloured mesh, the status line must show the vertex count growing,
moving the bending-stiffness slider must change the engine's parameter, a click on the mesh
must add a picked source, a download must give a mesh file that loads back, and a second tab
must show and steer the same state.  Chromium comes from the system (``apt-get install -y
chromium``); without it this test fails rather than skips.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.browser

STATUS = re.compile(r"step ([\d,]+) · ([\d,]+) vertices · ([\d,]+) sources · ([\d,]+) picked")
VIEWPORT = {"width": 1000, "height": 700}


def _wait(cond: Callable[[], object], timeout: float, what: str, poll: float = 0.25):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = cond()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def _status(page) -> tuple[int, int, int, int] | None:
    """The numbers of the status line, read from the page text (one round trip)."""
    m = STATUS.search(page.evaluate("() => document.body.innerText"))
    return tuple(int(g.replace(",", "")) for g in m.groups()) if m else None


_FOCUS_SLIDER = """label => {
    const l = [...document.querySelectorAll('label')].find(e => e.textContent.trim() === label);
    const thumb = l && document.getElementById(l.htmlFor)?.querySelector('[role=slider]');
    if (!thumb) return null;
    thumb.focus();
    return thumb.getAttribute('aria-valuenow');
}"""


def _focus_slider(page, label: str) -> str | None:
    """Focus the slider labelled ``label``; returns its value as shown, None if there is none."""
    return page.evaluate(_FOCUS_SLIDER, label)


@pytest.fixture(scope="module")
def app():
    from cabbage.app.main import App

    a = App(host="127.0.0.1", port=0).start()  # what `cabbage app` runs: engine in a process
    yield a
    a.stop()


_CLICK_BUTTON = """text => {
    const b = [...document.querySelectorAll('button')].find(e => e.textContent.trim() === text);
    if (!b || b.disabled) return false;
    b.click();
    return true;
}"""


def _settled(app, page, quiet: float = 1.5) -> Callable[[], object]:
    """A condition for ``_wait``: the engine's step has not changed for ``quiet`` seconds and
    the page's status line shows it; its value is the status."""
    last = [None, time.monotonic()]

    def cond():
        step = app.controller.snapshot.step
        if step != last[0]:
            last[0], last[1] = step, time.monotonic()
            return None
        s = _status(page)
        return time.monotonic() - last[1] >= quiet and s and s[0] == step and s

    return cond


def _click_button(page, text: str, timeout: float = 20.0) -> None:
    """Click the panel button labelled ``text`` as soon as it is enabled (the panel's enabled
    state follows the engine a moment later, longer on a loaded machine)."""
    _wait(lambda: page.evaluate(_CLICK_BUTTON, text), timeout, f"an enabled button {text!r}")


def test_grow_slide_pick_download_in_two_tabs(app, browser, tmp_path):
    page = browser.new_page(viewport=VIEWPORT, accept_downloads=True)
    other = browser.new_page(viewport=VIEWPORT)  # a second tab on the same simulation
    try:
        page.goto(app.url)
        other.goto(app.url, wait_until="commit")  # let it load while the first tab works
        _check_first_tab(app, page, tmp_path)
        _check_second_tab(app, page, other)
    finally:
        other.close()
        page.close()


def _check_first_tab(app, page, tmp_path: Path) -> None:
    # The default scene starts growing at once and the status line counts vertices up.
    first = _wait(lambda: _status(page), 60, "the status line")
    # (to 3,000 vertices, so that the colours below have room; on a cold numba cache the
    # first steps compile for a minute)
    _wait(lambda: (s := _status(page)) and s[1] >= max(3000, first[1] + 1) and s[0] > first[0],
          150, "the vertex count to grow to 3,000")

    # Pause from the page (the growth is fast; what follows wants a still mesh), then one step.
    _click_button(page, "Pause")
    _wait(lambda: not app.controller.playing, 15, "the simulation to pause")
    # a step that was running when Pause arrived still lands (on a cold numba cache the first
    # steps take seconds): wait until the engine's step stays put and the page shows it
    paused_at = _wait(_settled(app, page), 60, "the status line to show the paused step")
    _click_button(page, "Step")  # the button reads "Play" now; Step is enabled
    _wait(lambda: _status(page)[0] == paused_at[0] + 1, 30, "one step from the Step button")

    # The three paper sliders are there under their names; moving one by keyboard changes the
    # engine's parameter (End: to the top of the paper's range), without a restart.
    for label in ("steepness", "cutoff", "bending stiffness"):  # the last one keeps the focus
        assert _focus_slider(page, label) is not None, f"no slider labelled {label!r}"
    step_before = app.controller.snapshot.step
    page.keyboard.press("End")
    _wait(lambda: app.controller.engine_params.bending_stiffness == 0.03, 20,
          "bending_stiffness = 0.03 in the engine")
    assert app.controller.snapshot.step == step_before  # the same run, not a restart

    # The canvas shows the mesh in the growth colormap: yellow sources at the rim, a dark
    # purple interior and blue-green in between.
    shot = tmp_path / "page.png"
    page.screenshot(path=str(shot), timeout=60_000)
    _assert_coloured_mesh(shot)

    # A real click on the middle of the canvas lands on the mesh and picks a source.
    before = _status(page)
    page.mouse.click(VIEWPORT["width"] // 2, VIEWPORT["height"] // 2)
    after = _wait(lambda: (s := _status(page)) and s[3] == before[3] + 1 and s, 20,
                  "'1 picked' in the status line")
    assert app.controller.snapshot.picked.sum() == 1
    assert after[2] == before[2] + 1  # the picked vertex counts among the sources

    # Download the PLY: it loads back with the vertex count of the status line and with the
    # growth factors, the picked vertex flagged.
    with page.expect_download(timeout=30_000) as info:
        _click_button(page, "PLY")
    path = tmp_path / info.value.suggested_filename
    info.value.save_as(path)
    assert path.suffix == ".ply"
    _assert_ply(path, n_vertices=after[1])


def _check_second_tab(app, page, other) -> None:
    # The second tab shows the same state, and steering it moves the first tab's controls.
    _wait(lambda: _status(other) == _status(page), 60, "the same status in both tabs")
    assert _focus_slider(other, "bending stiffness") == "0.03"
    assert _focus_slider(other, "cutoff") == "0.5"
    other.keyboard.press("ArrowLeft")
    _wait(lambda: abs(app.controller.engine_params.cutoff - 0.49) < 1e-9, 20,
          "cutoff = 0.49 in the engine")
    _wait(lambda: _focus_slider(page, "cutoff") == "0.49", 20,
          "the first tab's cutoff slider to follow")

    # The quality dropdown switches the engine to the strict "final" preset.
    box = other.get_by_label("quality", exact=True).first
    assert box.input_value() == "standard"
    box.click()
    other.get_by_role("option", name="final").click()
    _wait(lambda: app.controller.engine_params.strict
          and app.controller.engine_params.geodesic_refresh == 5, 20,
          "the final preset (strict mode) in the engine")
    _wait(lambda: page.get_by_label("quality", exact=True).first.input_value() == "final", 20,
          "the first tab's quality dropdown to follow")

    # The method dropdown switches the engine to Cabbage-Collision and shows its sliders.
    assert _focus_slider(other, "repulsion stiffness") is None  # hidden with the shell method
    box = other.get_by_label("method", exact=True).first
    assert box.input_value() == "shell"
    box.click()
    other.get_by_role("option", name="collision").click()
    _wait(lambda: app.controller.engine_params.method == "collision", 20,
          "the collision method in the engine")
    _wait(lambda: page.get_by_label("method", exact=True).first.input_value() == "collision",
          20, "the first tab's method dropdown to follow")
    _wait(lambda: _focus_slider(page, "repulsion stiffness") is not None
          and _focus_slider(page, "bending stiffness") is None, 20,
          "the collision method's sliders in place of the shell method's")


def _assert_coloured_mesh(path: Path) -> None:
    from PIL import Image

    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    h, w, _ = img.shape
    canvas = img[: int(0.9 * h), : int(0.7 * w)]  # leave out the panel on the right
    r, g, b = canvas[..., 0], canvas[..., 1], canvas[..., 2]
    total = r.size
    yellow = (r > 150) & (g > 130) & (b < 110)
    purple = (b > g + 25) & (r > g) & (r < 140)
    teal = (g > r + 40) & (b > r + 25)
    for name, mask in (("yellow", yellow), ("purple", purple), ("blue-green", teal)):
        assert mask.sum() > 0.003 * total, f"no {name} mesh pixels in the screenshot"


def _assert_ply(path: Path, n_vertices: int) -> None:
    import trimesh

    mesh = trimesh.load(path, process=False)
    assert len(mesh.vertices) == n_vertices and len(mesh.faces) > n_vertices
    assert np.isfinite(mesh.vertices).all()
    raw = mesh.metadata["_ply_raw"]["vertex"]["data"]
    assert raw["picked"].sum() == 1
    assert 0.0 <= raw["growth"].min() and raw["growth"].max() <= 1.0
    assert raw["source"][raw["picked"] == 1][0] == 1  # the picked vertex is a growth source
