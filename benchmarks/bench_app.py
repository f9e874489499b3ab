"""Streaming cost of the web app: frames per second that reach real browser tabs, bytes on
the wire, the engine's step rate against its rate alone, and how far each tab lags.

For each size N (default 3k, 30k, 100k vertices) the app grows its default form (the canonical
disk at the paper's parameters) to 0.8 N with no tab open.  Then 1 (or 3) headless Chromium
tabs connect through a counting TCP proxy, and the app grows the form on from 0.8 N to 1.25 N
-- real growth, with splits every step -- again and again: after each pass the History
rewinds to the 0.8 N state and plays on from it (a new branch each time), until ``--seconds``
of growth were measured.  The engine alone grows the same steps from the same state (the same
checkpoint, so the same work bit for bit) before the app runs, in this process.

Each configuration runs with real Chromium tabs and again with "protocol" tabs: a websocket
client in this process that speaks viser's protocol (it decompresses and decodes every message
and answers the app's frame acknowledgements) but draws nothing.  Headless Chromium draws with
software WebGL on the same two cores -- on this machine a single render of the 30k form costs
it about a second of CPU time -- so the Chromium rows show what a browser without a GPU on the
same machine gets, and the protocol rows what the app itself streams.

Printed per size, client and tab count:

* ``alone``    -- engine steps/s alone, over the same steps (the mean of a run just before
  and one just after the app's, as other users' load on the machine drifts);
* ``steps/s``  -- engine steps/s while the tabs watch (from the engine's publish times);
* ``ratio``    -- the two divided (the issue asks >= 0.70 with one tab);
* ``fps``      -- frames per second each tab took in (acknowledged after its message queue
  applied them), the slowest tab (the issue asks >= 10 at 30k);
* ``drawn``    -- frames per second the slowest Chromium tab drew: WebGL renders that drew the
  surface with another triangle count than the render of it before (the form grows every
  step, and viser's viewer renders one frame several times), counted in the page;
* ``B/vtx``    -- bytes the server sent the slowest tab per frame and per vertex, counted on
  the TCP connection by the proxy (everything: mesh, markers, status, panel; the issue asks
  < 25);
* ``lag``      -- worst and 95th-percentile age, over the passes, of the state a tab showed:
  the time since the engine published it, until the tab took in a newer one (the issue asks
  every tab within 1 s);
* ``dom lag``  -- the same read independently from each tab's status line (page text polled
  twice a second);
* ``build``    -- building one frame (orientation, quantisation, GLB) in the server, ms;
* ``browser``  -- Chromium's CPU time per frame taken in, ms (renderer, GPU process with its
  software WebGL, browser process);
* ``cpu``      -- cores used during the passes by the engine, the server process, Chromium and
  everything else on the machine (other users).

Run: ``python benchmarks/bench_app.py [--sizes 3000 30000 100000] [--tabs 1 3]
[--seconds 12]``.  Needs the system's Chromium (``/usr/bin/chromium``).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import re
import shutil
import socket
import threading
import time
from typing import Any

import numpy as np
from cabbage.app.main import App
from cabbage.app.view import BACKGROUND_INDICES, RENDER_PROBE_JS, build_frame

from cabbage.scene import Scene
from cabbage.simulation import Simulation

CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run",
]
VIEWPORT = {"width": 1000, "height": 700}
STATUS = re.compile(r"step ([\d,]+) · ([\d,]+) vertices")
CLK = os.sysconf("SC_CLK_TCK")


# ---------------------------------------------------------------- CPU accounting


def _procs() -> dict[int, tuple[int, float, str]]:
    out = {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat") as f:
                st = f.read()
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        fields = st[st.rindex(")") + 2 :].split()
        out[int(pid)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / CLK, cmd)
    return out


def cpu_seconds() -> dict[str, float]:
    """CPU seconds so far: this process, its engine child, its Chromium, the whole machine."""
    procs = _procs()
    kids: dict[int, list[int]] = {}
    for pid, (ppid, _, _) in procs.items():
        kids.setdefault(ppid, []).append(pid)
    me = os.getpid()
    out = {"server": 0.0, "engine": 0.0, "chromium": 0.0}
    stack = [me]
    while stack:
        pid = stack.pop()
        stack.extend(kids.get(pid, []))
        if pid not in procs:
            continue
        _, t, cmd = procs[pid]
        if pid == me:
            out["server"] += t
        elif "chrom" in cmd or "headless" in cmd:
            out["chromium"] += t
        elif "python" in cmd:
            out["engine"] += t
    with open("/proc/stat") as f:
        v = list(map(int, f.readline().split()[1:]))
    out["machine"] = (v[0] + v[1] + v[2] + v[5] + v[6]) / CLK
    return out


# ---------------------------------------------------------------- a counting TCP proxy


class CountingProxy:
    """Forwards TCP connections to ``target_port`` and counts the bytes the server sends on
    each one (what really crosses the wire: viser's framing, zstd, websocket headers)."""

    def __init__(self, target_port: int) -> None:
        self.target = target_port
        self.down: dict[int, int] = {}  # connection number -> bytes server -> browser
        self._n = 0
        self._lock = threading.Lock()
        sock = socket.socket()
        sock.bind(("127.0.0.1", 0))
        self.port = sock.getsockname()[1]
        sock.close()
        self._loop = asyncio.new_event_loop()
        ready = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(ready,), daemon=True)
        self._thread.start()
        ready.wait(10)

    def _run(self, ready: threading.Event) -> None:
        asyncio.set_event_loop(self._loop)

        async def pipe(reader, writer, key=None):
            try:
                while data := await reader.read(1 << 16):
                    if key is not None:
                        with self._lock:
                            self.down[key] += len(data)
                    writer.write(data)
                    await writer.drain()
            except (ConnectionError, asyncio.CancelledError):
                pass
            finally:
                writer.close()

        async def handle(client_r, client_w):
            server_r, server_w = await asyncio.open_connection("127.0.0.1", self.target)
            with self._lock:
                key = self._n
                self._n += 1
                self.down[key] = 0
            await asyncio.gather(pipe(client_r, server_w), pipe(server_r, client_w, key))

        async def main():
            self._server = await asyncio.start_server(handle, "127.0.0.1", self.port)
            ready.set()
            await self._closed.wait()
            self._server.close()
            tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

        self._closed = asyncio.Event()
        self._loop.run_until_complete(main())
        self._loop.close()

    def total(self) -> dict[int, int]:
        with self._lock:
            return dict(self.down)

    def stop(self) -> None:
        self._loop.call_soon_threadsafe(self._closed.set)
        self._thread.join(10)


# ---------------------------------------------------------------- a tab that draws nothing


class ProtocolTab:
    """A viser client without a renderer: receives and decodes every message (zstd + msgpack,
    as the browser's worker does) and answers the app's ``localStorage`` reads, which is how
    the app learns that a tab took a frame in."""

    def __init__(self, port: int) -> None:
        import viser
        from websockets.sync.client import connect

        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                          max_size=None, compression=None)
        self.messages = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _send(self, message: dict[str, Any]) -> None:
        import msgspec

        self.ws.send(msgspec.msgpack.encode(message))

    def _run(self) -> None:
        import msgspec
        import zstandard

        dctx = zstandard.ZstdDecompressor()
        self._send({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
                    "position": [0.0, 0.0, -10.0], "fov": 1.3, "near": 0.01, "far": 1000.0,
                    "image_height": VIEWPORT["height"], "image_width": VIEWPORT["width"],
                    "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, -1.0, 0.0]})
        try:
            while not self._stop.is_set():
                raw = self.ws.recv()
                n_inner = int.from_bytes(raw[:8], "little")
                n_comp = int.from_bytes(raw[8:16], "little")
                inner = dctx.decompress(raw[16 : 16 + n_comp], max_output_size=n_inner)
                batch = msgspec.msgpack.decode(inner)
                for m in batch["messages"]:
                    self.messages += 1
                    if m.get("type") == "LocalStorageGetItemRequestMessage":
                        self._send({"type": "LocalStorageGetItemResponseMessage", "value": None,
                                    "error": None, "request_uuid": m["request_uuid"]})
        except Exception:
            pass

    def close(self) -> None:
        self._stop.set()
        self.ws.close()


class _ProtocolBrowser:
    """Stands in for playwright's browser: ``new_page`` opens a :class:`ProtocolTab`."""

    def new_page(self, viewport=None):
        return _ProtocolPage()


class _ProtocolPage:
    def __init__(self) -> None:
        self.tab: ProtocolTab | None = None

    def goto(self, url: str) -> None:
        self.tab = ProtocolTab(int(url.rsplit(":", 1)[1]))

    def evaluate(self, script: str) -> str:
        return ""  # no page text: the status line is read from the real browser only

    def add_init_script(self, script: str) -> None:
        pass  # draws nothing

    def close(self) -> None:
        if self.tab is not None:
            self.tab.close()


# ---------------------------------------------------------------- the measurement


def grown_checkpoint(n: int):
    """The default form grown alone to ``n`` vertices, as a checkpoint."""
    sim = Scene().build()
    while sim.n_vertices < n:
        sim.step()
    return sim.checkpoint()


def engine_alone(cp, until: int, seconds: float) -> tuple[float, int]:
    """Steps/s of the engine alone growing from ``cp`` to ``until`` vertices, repeated."""
    sim = Simulation.from_checkpoint(cp)
    steps = 0
    elapsed = 0.0
    while elapsed < seconds or steps == 0:
        sim.restore(cp)
        t0 = time.perf_counter()
        while sim.n_vertices < until:
            sim.step()
        elapsed += time.perf_counter() - t0
        steps += sim.step_count - cp.step
    return steps / elapsed, sim.step_count - cp.step


def _wait(cond, timeout: float, what: str, poll: float = 0.05):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(poll)
    raise RuntimeError(f"timed out waiting for {what}")


def _drawn_times(page) -> list[float]:
    """Monotonic times at which a Chromium page drew a new frame of the surface (a render
    whose surface differs in triangle count from the surface render before it)."""
    clock = page.evaluate("() => performance.now()")
    offset = time.monotonic() - 1e-3 * clock if clock else 0.0
    renders = page.evaluate("() => window.__renders") or []
    out, last = [], None
    for t, count in renders:
        if count > BACKGROUND_INDICES and count != last:
            out.append(offset + 1e-3 * t)
            last = count
    return out


def _dom_step(page) -> int | None:
    m = STATUS.search(page.evaluate("() => document.body.innerText"))
    return int(m.group(1).replace(",", "")) if m else None


def measure(app: App, browser, n: int, n_tabs: int, seconds: float) -> dict[str, Any]:
    c = app.controller
    lo, hi = int(0.8 * n), int(1.25 * n)
    # grow to 0.8 N with no tab open, then open the tabs on the paused form
    c.set_max_vertices(lo)
    c.play()
    _wait(lambda: not c.playing and c.snapshot.n_vertices >= lo, 3600, f"growth to {lo}")
    start_branch, start_step = c.shown.branch, c.shown.step
    proxy = CountingProxy(app.port)
    pages = []
    try:
        for _ in range(n_tabs):
            page = browser.new_page(viewport=VIEWPORT)
            page.add_init_script(RENDER_PROBE_JS)
            page.goto(f"http://127.0.0.1:{proxy.port}")
            pages.append(page)
        _wait(lambda: len(app.tabs) == n_tabs and all(t.snapshot is not None
                                                      for t in app.tabs), 120, "tabs")
        if n_tabs == 0:
            time.sleep(0.5)
        time.sleep(2.0)
        c.set_max_vertices(hi)
        tabs = app.tabs
        bytes0 = proxy.total()
        cpu0 = cpu_seconds()
        t_cpu0 = time.monotonic()
        windows = []  # (t_play, t_end, steps, vertex counts seen)
        timelines: list[dict[int, float]] = []  # per pass: step -> publish time (monotonic)
        dom: list[list[tuple[int, float, int]]] = [[] for _ in pages]  # (pass, time, step)
        grown = 0.0
        while grown < seconds:
            # rewind to the 0.8 N state and let every tab show it
            c.show_state(start_step, start_branch)
            _wait(lambda: c.shown.step == start_step and not c.playing, 60, "the rewind")
            _wait(lambda: all(t.shown is not None and t.shown.step == start_step for t in tabs),
                  60, "the tabs to show the rewound state")
            time.sleep(0.2)
            t_play = time.monotonic()
            c.play()
            sizes = []
            timeline: dict[int, float] = {}
            timelines.append(timeline)
            last_dom = 0.0
            while c.playing or c.shown.step == start_step:
                snap, _, shown = c.latest()
                if shown.live and shown.step > start_step:
                    timeline.setdefault(shown.step, shown.time)
                    sizes.append(snap.n_vertices)
                now = time.monotonic()
                if now - last_dom > 0.5:
                    last_dom = now
                    for i, page in enumerate(pages):
                        step = _dom_step(page)
                        if step is not None:
                            dom[i].append((len(timelines) - 1, time.monotonic(), step))
                time.sleep(0.01)
                if now - t_play > 600:
                    raise RuntimeError("a pass took more than 10 minutes")
            snap, _, shown = c.latest()
            timeline.setdefault(shown.step, shown.time)
            t_end = shown.time
            windows.append((t_play, t_end, shown.step - start_step, sizes))
            grown += t_end - t_play
            time.sleep(0.5)  # the tabs take in the last state
        cpu1 = cpu_seconds()
        t_cpu1 = time.monotonic()
        bytes1 = proxy.total()
        drawn_times = [_drawn_times(page) for page in pages]
    finally:
        for page in pages:
            page.close()
        _wait(lambda: not app.tabs, 30, "the tabs to disconnect")
        proxy.stop()
    duration = sum(t1 - t0 for t0, t1, _, _ in windows)
    steps = sum(s for _, _, s, _ in windows)
    sizes = [v for *_, vs in windows for v in vs] or [n]
    per_tab = []
    for tab in tabs:
        acks = [(s, p, a) for s, p, a in tab.acks if any(t0 <= a <= t1 + 0.5
                                                        for t0, t1, _, _ in windows)]
        frames = [a for s, p, a in acks if any(t0 <= a <= t1 for t0, t1, _, _ in windows)]
        # the age of what the tab showed: from the engine's publish of the state it showed
        # until the tab took in a newer one (while the engine grew)
        ages = [a1 - p0 for (s0, p0, a0), (s1, p1, a1) in zip(acks, acks[1:], strict=False)
                if p1 > p0 and any(t0 <= p0 and a1 <= t1 + 0.5 for t0, t1, _, _ in windows)]
        taken = sum(1 for _, _, a in tab.acks if t_cpu0 <= a <= t_cpu1)
        per_tab.append({"fps": len(frames) / duration, "frames": len(frames), "ages": ages,
                        "taken": taken})
    # the tabs' websocket connections are the ones that carried the most bytes
    sent = sorted((bytes1.get(k, 0) - bytes0.get(k, 0) for k in bytes1), reverse=True)[:n_tabs]
    dom_ages = []
    for series in dom:
        for k, t, step in series:
            timeline = timelines[k]
            newer = [timeline[s] for s in timeline if s > step]
            if step in timeline and newer and min(newer) < t:
                dom_ages.append(t - timeline[step])
    slowest = int(np.argmin([p["fps"] for p in per_tab])) if per_tab else 0
    drawn = [sum(1 for t in ts if any(t0 <= t <= t1 for t0, t1, _, _ in windows)) / duration
             for ts in drawn_times if ts]
    all_ages = [a for p in per_tab for a in p["ages"]]
    frames = sum(p["frames"] for p in per_tab)
    taken = sum(p["taken"] for p in per_tab)
    wall = t_cpu1 - t_cpu0
    cpu = {k: (cpu1[k] - cpu0[k]) / wall for k in cpu0}
    ours = cpu["server"] + cpu["engine"] + cpu["chromium"]
    return {
        "steps/s": steps / duration,
        "fps": per_tab[slowest]["fps"] if per_tab else float("nan"),
        "browser_ms": 1e3 * cpu["chromium"] * wall / taken if taken else float("nan"),
        "fps_all": [p["fps"] for p in per_tab],
        "drawn": min(drawn) if drawn else float("nan"),
        "bytes_frame": sum(sent) / taken if taken else float("nan"),
        "vertices": float(np.mean(sizes)),
        "lag_max": max(all_ages) if all_ages else float("nan"),
        "lag_p95": float(np.percentile(all_ages, 95)) if all_ages else float("nan"),
        "dom_lag_max": max(dom_ages) if dom_ages else float("nan"),
        "passes": len(windows),
        "steps": steps,
        "cpu": {**{k: cpu[k] for k in ("engine", "server", "chromium")},
                "others": max(cpu["machine"] - ours, 0.0)},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[3000, 30000, 100000])
    ap.add_argument("--tabs", type=int, nargs="+", default=[1, 3],
                    help="tab counts to measure (0: the app with no tab open)")
    ap.add_argument("--clients", nargs="+", default=["chromium", "protocol"],
                    choices=["chromium", "protocol"],
                    help="real headless Chromium tabs, and/or protocol tabs that draw nothing")
    ap.add_argument("--view-fps", type=float, default=30.0,
                    help="the app's 'view frames/s' setting (most frames per second per tab)")
    ap.add_argument("--seconds", type=float, default=12.0,
                    help="seconds of growth measured per size and tab count")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    print(f"cpus {os.cpu_count()}, load average {os.getloadavg()[0]:.1f} "
          f"{os.getloadavg()[1]:.1f} {os.getloadavg()[2]:.1f}; headless Chromium "
          f"{VIEWPORT['width']}x{VIEWPORT['height']} (software WebGL); view frames/s "
          f"{args.view_fps:g}")
    print(f"{'vertices':>9} {'client':>8} {'tabs':>4} | {'alone':>6} {'steps/s':>7} {'ratio':>5} | "
          f"{'fps':>5} {'drawn':>5} {'B/frame':>9} {'B/vtx':>6} | {'lag max':>7} {'p95':>5} "
          f"{'dom':>5} | "
          f"{'build':>6} {'browser':>7} | cpu: engine server chromium others")
    warm = Scene().build()  # compile (or load) every kernel before timing anything
    for _ in range(3):
        warm.step()
    build_frame(warm.snapshot())
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=shutil.which("chromium"),
                                     args=CHROMIUM_ARGS)
        try:
            for n in args.sizes:
                cp = grown_checkpoint(int(0.8 * n))
                snap = cp.snapshot()
                build = []
                for _ in range(5):
                    t0 = time.perf_counter()
                    build_frame(snap)
                    build.append(time.perf_counter() - t0)
                configs = [(client, t) for client in args.clients for t in args.tabs
                           if t > 0 or client == args.clients[0]]
                for client, n_tabs in configs:
                    before, _ = engine_alone(cp, int(1.25 * n), 0.5 * args.seconds)
                    app = App(port=0, playing=False, max_vertices=int(0.8 * n))
                    app.view_fps = args.view_fps
                    app.start()
                    try:
                        r = measure(app, browser if client == "chromium" else _ProtocolBrowser(),
                                    n, n_tabs, args.seconds)
                    finally:
                        app.stop()
                    after, _ = engine_alone(cp, int(1.25 * n), 0.5 * args.seconds)
                    alone = 0.5 * (before + after)  # the machine's load drifts: both sides
                    cpu = r["cpu"]
                    label = client if n_tabs else "none"
                    print(f"{r['vertices']:>9,.0f} {label:>8} {n_tabs:>4} | {alone:>6.1f} "
                          f"{r['steps/s']:>7.1f} {r['steps/s'] / alone:>5.2f} | "
                          f"{r['fps']:>5.1f} {r['drawn']:>5.1f} {r['bytes_frame']:>9,.0f} "
                          f"{r['bytes_frame'] / r['vertices']:>6.1f} | {r['lag_max']:>7.2f} "
                          f"{r['lag_p95']:>5.2f} {r['dom_lag_max']:>5.2f} | "
                          f"{1e3 * float(np.median(build)):>6.1f} {r['browser_ms']:>7.0f} | "
                          f"{cpu['engine']:.2f} "
                          f"{cpu['server']:.2f} {cpu['chromium']:.2f} {cpu['others']:.2f}"
                          f"  ({r['passes']} passes, {r['steps']} steps, fps per tab "
                          f"{', '.join(f'{f:.1f}' for f in r['fps_all'])})", flush=True)
        finally:
            browser.close()
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
