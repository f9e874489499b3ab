"""Screenshots of the web app for docs/app.md, taken in headless Chromium (playwright).

Runs the app on its default form (the canonical disk, 30,000 vertices) and photographs:
the grown form, a rewound earlier state with the History folder, a box drag and its picks,
the branch list after growing on from an earlier state, and the scene library.

Run: ``python docs/make_app_screenshots.py`` (writes ``docs/img/app_*.png``; needs the
system's Chromium).
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from cabbage.app.main import App

OUT = Path(__file__).resolve().parent / "img"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
VIEWPORT = {"width": 1280, "height": 800}


def _wait(cond, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.1)
    raise RuntimeError(f"timed out waiting for {what}")


def _settle(app: App, seconds: float = 2.0) -> None:
    """Wait until every tab shows the state on show, then a little for the render."""
    c = app.controller
    _wait(lambda: all(t.shown is not None and t.shown.step == c.shown.step
                      and t.shown.branch == c.shown.branch for t in app.tabs), 120, "the tab")
    time.sleep(seconds)


def _scroll_to(page, label: str) -> None:
    page.evaluate("""label => {
        const l = [...document.querySelectorAll('label, span, p')]
            .find(e => e.textContent.trim() === label);
        if (l) l.scrollIntoView({block: 'center'});
    }""", label)


def _close_notifications(page) -> None:
    """Close the notifications and wait until they have slid away (a screenshot taken at once
    caught one half out of the window)."""
    page.evaluate("""() => document.querySelectorAll('.mantine-Notification-closeButton, '
        + 'button[aria-label=\"Close\"]').forEach(b => b.click())""")
    _wait(lambda: not page.evaluate(
        "() => document.querySelectorAll('.mantine-Notification-root').length"), 10,
        "the notifications to close")
    time.sleep(0.3)


def main() -> None:
    from playwright.sync_api import sync_playwright

    OUT.mkdir(exist_ok=True)
    app = App(port=0).start()
    c = app.controller
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=shutil.which("chromium"), args=ARGS)
            page = browser.new_page(viewport=VIEWPORT)
            page.goto(app.url)
            _wait(lambda: not c.playing and c.snapshot.n_vertices >= 30_000, 600, "30k")
            _settle(app, 4.0)
            _close_notifications(page)
            page.screenshot(path=str(OUT / "app_grown.png"))

            # a setting changed, then back in time: the History folder says what differs
            c.set_params(undo_label="cutoff", cutoff=0.4)
            time.sleep(0.5)
            c.show_state(c.shown.step - 60)
            _wait(lambda: not c.shown.live, 30, "the rewind")
            _settle(app)
            _scroll_to(page, "History")
            time.sleep(1.0)
            page.screenshot(path=str(OUT / "app_history.png"))

            # grow on from there: a second branch; the first keeps its later states
            c.play()
            _wait(lambda: c.shown.live and c.shown.step > c.history_info()["lo"] + 5
                  and len(c.history_info()["branches"]) == 2, 60, "the branch")
            _wait(lambda: not c.playing, 600, "the branch to reach 30k")
            _settle(app)
            box = page.get_by_label("branch", exact=True).first
            box.scroll_into_view_if_needed()
            box.click()
            time.sleep(1.0)
            page.screenshot(path=str(OUT / "app_branches.png"))
            page.keyboard.press("Escape")

            # a box drag over the middle of the form, then its picks
            page.evaluate("""() => {
                const b = [...document.querySelectorAll('button')]
                    .find(e => e.textContent.trim() === 'Box pick');
                b.scrollIntoView({block: 'center'}); b.click(); }""")
            _wait(lambda: "Drag a box over the mesh" in page.evaluate(
                "() => document.body.innerText"), 20, "box mode")
            cx, cy = VIEWPORT["width"] // 2, VIEWPORT["height"] // 2
            page.mouse.move(cx - 90, cy - 60)
            page.mouse.down()
            page.mouse.move(cx + 20, cy, steps=5)
            page.mouse.move(cx + 90, cy + 60, steps=5)
            time.sleep(0.5)
            page.screenshot(path=str(OUT / "app_box_drag.png"))
            page.mouse.up()
            _wait(lambda: c.snapshot.picked.sum() > 3, 30, "the box picks")
            _settle(app)
            _close_notifications(page)
            page.screenshot(path=str(OUT / "app_box_picked.png"))

            # the scene library
            box = page.get_by_label("scene", exact=True).first
            box.scroll_into_view_if_needed()
            box.click()
            time.sleep(1.0)
            page.screenshot(path=str(OUT / "app_library.png"))
            page.keyboard.press("Escape")
            browser.close()
    finally:
        app.stop()
    print("wrote", ", ".join(sorted(p.name for p in OUT.glob("app_*.png"))))


if __name__ == "__main__":
    main()
