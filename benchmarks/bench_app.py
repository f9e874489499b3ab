"""Frame rate, step rate and message sizes of the web app at 3k, 30k and 100k vertices.

For each size a refined disk (``make_shape("disk", vertices=N)``) is grown in the real
:class:`cabbage.app.main.App` (simulation thread + display thread + viser server) for a fixed time,
optionally with a headless Chromium tab connected so that every frame really crosses a
websocket and is rendered.  ``k_split`` is raised to its maximum so that the refined input
does not first split about sevenfold (SPEC section 1, stage 3): the numbers then describe a
mesh of about N vertices.

Printed per size:

* ``steps/s``   -- simulation steps per second while the view is being fed;
* ``frames/s``  -- frames the display thread built and pushed per second (at most 30);
* ``build ms``  -- building one frame (colours, orientation, normals, GLB) alone;
* ``push ms``   -- assigning it to the scene nodes (viser serialisation) alone;
* ``GLB kB``    -- the mesh message (positions, normals, colours, indices);
* ``wire kB``   -- the same after the zstd level-1 compression viser applies to it;
* ``markers kB``-- boundary segments and source points;
* ``stall ms``  -- worst delay seen by a thread of the server process that wakes every 10 ms:
  how long something held the interpreter, so how late a panel callback or a frame could start.
  With ``--engine thread`` the simulation runs in the server process and its long steps (the
  heat-method factorisation) show up here; with the default child process they do not.

Run: ``python benchmarks/bench_app.py [--sizes 3000 30000 100000] [--seconds 20] [--browser]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import threading
import time

import numpy as np
import zstandard
from cabbage.app.main import App
from cabbage.app.view import MeshView, build_frame

from cabbage.mesh.shapes import make_shape
from cabbage.params import Params
from cabbage.scene import Scene


def _stall_probe(stop: threading.Event, out: list[float]) -> None:
    worst = 0.0
    while not stop.is_set():
        t0 = time.perf_counter()
        time.sleep(0.01)
        worst = max(worst, time.perf_counter() - t0 - 0.01)
    out.append(worst)


def bench_size(n: int, seconds: float, browser, engine: str) -> dict[str, float]:
    V, F = make_shape("disk", vertices=n)
    params = Params(k_split=4.0)
    scene = Scene(shape=None, mesh_data=(V, F), params=params)
    app = App(scene, port=0, playing=False, max_vertices=1_000_000, engine=engine)
    page = None
    try:
        snap = app.controller.snapshot
        # the display pipeline alone, on the initial snapshot
        build = []
        for _ in range(5):
            t0 = time.perf_counter()
            frame = build_frame(snap)
            build.append(time.perf_counter() - t0)
        view: MeshView = app.view
        push = []
        for _ in range(5):
            t0 = time.perf_counter()
            view.show(frame)
            push.append(time.perf_counter() - t0)
        markers = frame.boundary.nbytes + frame.sources.nbytes + frame.picked.nbytes
        app.start()
        if browser is not None:
            page = browser.new_page(viewport={"width": 1000, "height": 700})
            page.goto(app.url)
            time.sleep(3.0)
        stop, stall = threading.Event(), []
        probe = threading.Thread(target=_stall_probe, args=(stop, stall))
        frames0, steps0 = app._shown.frames, app.controller.snapshot.step
        t0 = time.perf_counter()
        app.controller.play()
        probe.start()
        time.sleep(seconds)
        app.controller.pause()
        elapsed = time.perf_counter() - t0
        stop.set()
        probe.join()
        return {
            "vertices": float(frame.n_vertices),
            "vertices_end": float(app.controller.snapshot.n_vertices),
            "steps/s": (app.controller.snapshot.step - steps0) / elapsed,
            "frames/s": (app._shown.frames - frames0) / elapsed,
            "build ms": 1e3 * float(np.median(build)),
            "push ms": 1e3 * float(np.median(push)),
            "GLB kB": len(frame.glb) / 1e3,
            "wire kB": len(zstandard.ZstdCompressor(level=1).compress(frame.glb)) / 1e3,
            "markers kB": markers / 1e3,
            "stall ms": 1e3 * stall[0],
        }
    finally:
        if page is not None:
            page.close()
        app.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[3000, 30000, 100000])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--browser", action="store_true", help="connect a headless Chromium tab")
    ap.add_argument("--engine", choices=("process", "thread"), default="process",
                    help="where the simulation runs (the app's default: a child process)")
    args = ap.parse_args()
    print(f"cpus {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}, engine {args.engine}, "
          f"browser {'headless chromium' if args.browser else 'none'}, {args.seconds:.0f} s each")
    cols = ["vertices", "steps/s", "frames/s", "build ms", "push ms", "GLB kB", "wire kB",
            "markers kB", "stall ms"]
    print(" | ".join(f"{c:>12}" for c in cols))
    pw = browser = None
    if args.browser:
        from playwright.sync_api import sync_playwright

        pw = sync_playwright().start()
        browser = pw.chromium.launch(
            executable_path=shutil.which("chromium"),
            args=["--headless", "--no-sandbox", "--disable-gpu"],
        )
    warm = Scene().build()  # compile (or load) every kernel before timing anything
    for _ in range(3):
        warm.step()
    build_frame(warm.snapshot())
    try:
        for n in args.sizes:
            r = bench_size(n, args.seconds, browser, args.engine)
            print(" | ".join(f"{r[c]:>12,.1f}" for c in cols), flush=True)
    finally:
        if browser is not None:
            browser.close()
            pw.stop()


if __name__ == "__main__":
    main()
