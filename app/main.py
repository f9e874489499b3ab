"""The Cabbage web app: a viser server, a simulation thread and a display thread.

* The **simulation thread** loops over :meth:`Controller.advance`: apply the commands the panel
  recorded, step while playing, publish a snapshot.
* The **display thread** takes the newest snapshot (skipping any it had no time for), builds a
  :class:`~cabbage.app.view.Frame` and assigns it to the persistent scene nodes, then updates the
  status line, rates and plots.  viser itself drops stale updates for a slow browser, so a slow
  tab gets the latest frame, not a backlog.
* Panel callbacks (viser's thread pool) only talk to the controller, which never blocks them on
  a step.

Every control lives on the server-wide GUI, so several tabs watch and steer one simulation.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser
from cabbage.app.controller import Controller, Event, status_line
from cabbage.app.engine import EngineProcess
from cabbage.app.export import (
    cad_3dm_bytes,
    default_thickness,
    glb_bytes,
    obj_bytes,
    ply_bytes,
    png_bytes,
)
from cabbage.app.gui import GuiHandles, build_gui, quality_changes, quality_of
from cabbage.app.view import Frame, MeshView, build_frame

from cabbage.errors import CabbageError, MeshError
from cabbage.scene import Scene
from cabbage.simulation import Snapshot

__all__ = ["App", "History", "read_uploaded_mesh"]

#: Longest a display update waits before re-checking (seconds); also the idle poll period.
_POLL = 0.25
#: The display thread pushes at most this many frames per second.
MAX_FPS = 30.0
#: Recording: seconds of playback per recorded frame, and a cap on the recorded bytes.
RECORD_FRAME_SECONDS = 1.0 / 15.0
RECORD_MAX_BYTES = 400_000_000
#: Upper bound of an uploaded file.
UPLOAD_MAX_BYTES = 200_000_000


def read_uploaded_mesh(name: str, content: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Parse and check an uploaded mesh file.

    Parameters
    ----------
    name : str
        File name; its extension (see :data:`cabbage.mesh.io.READ_FORMATS`) selects the reader.
    content : bytes
        The file.

    Returns
    -------
    V : (n, 3) float64, F : (m, 3) int64

    Raises
    ------
    MeshError
        Empty, too large, of an unsupported format, unreadable, or not a single manifold
        triangle surface (:func:`cabbage.mesh.check.check_mesh` names the first problem).
    """
    import os
    import tempfile

    from cabbage.mesh.check import check_mesh
    from cabbage.mesh.io import READ_FORMATS, read_mesh

    suffix = os.path.splitext(name)[1].lower()
    if suffix not in READ_FORMATS:
        raise MeshError(f"{name!r}: unsupported format {suffix or '(none)'}; "
                        f"allowed: {', '.join(READ_FORMATS)}")
    if not content:
        raise MeshError(f"{name!r} is empty")
    if len(content) > UPLOAD_MAX_BYTES:
        raise MeshError(f"{name!r} is larger than {UPLOAD_MAX_BYTES // 1_000_000} MB")
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "upload" + suffix)
        with open(path, "wb") as fh:
            fh.write(content)
        try:
            V, F = read_mesh(path)
        except MeshError as err:
            raise MeshError(str(err).replace("'upload" + suffix + "'", repr(name))) from None
    check_mesh(V, F)
    return np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)


class History:
    """Per-frame series for the plots: step, vertex count, face quality, mean θ²."""

    def __init__(self, max_points: int = 600) -> None:
        self.max_points = max_points
        self._rows: list[tuple[float, float, float, float]] = []

    def clear(self) -> None:
        """Forget every point (after a reset)."""
        self._rows = []

    def add(self, frame: Frame) -> None:
        """Append a frame's numbers (a repeated step replaces the last point)."""
        row = (float(frame.step), float(frame.n_vertices), frame.mean_face_quality,
               frame.mean_dihedral_sq)
        if self._rows and self._rows[-1][0] == row[0]:
            self._rows[-1] = row
        else:
            self._rows.append(row)
        if len(self._rows) > self.max_points:
            self._rows = self._rows[::2]  # keep the whole run, at half the resolution

    def arrays(self) -> tuple[np.ndarray, ...]:
        """``(steps, vertices, face quality, mean θ²)`` as float64 arrays."""
        if not self._rows:
            return tuple(np.zeros(1) for _ in range(4))
        return tuple(np.asarray(col, dtype=np.float64) for col in zip(*self._rows, strict=True))


@dataclasses.dataclass
class _Shown:
    """What the display thread pushed last."""

    snapshot: Snapshot | None = None
    frame: Frame | None = None
    version: int = 0
    frames: int = 0
    frame_times: list[float] = dataclasses.field(default_factory=list)


class App:
    """The running app: server, controller, view, panel and the two worker threads.

    Parameters
    ----------
    scene : Scene, optional
        What to grow first (default: the canonical disk at the paper's parameters).
    host : str
        Interface to bind; ``127.0.0.1`` unless told otherwise.
    port : int
        TCP port; 0 picks a free one (see :attr:`port`).
    playing : bool
        Start growing at once.
    steps_per_frame, max_vertices : int
        Initial values of the Run controls.
    engine : {"process", "thread"}
        Run the simulation in a child process (the default: the engine cannot stall the web
        server) or in a thread of this process (tests that call the controller directly).
    """

    def __init__(
        self,
        scene: Scene | None = None,
        host: str = "127.0.0.1",
        port: int = 8080,
        playing: bool = True,
        steps_per_frame: int = 1,
        max_vertices: int = 30_000,
        verbose: bool = False,
        engine: str = "process",
    ) -> None:
        scene = scene or Scene()
        if engine not in ("process", "thread"):
            raise ValueError(f"engine must be 'process' or 'thread', got {engine!r}")
        self.engine = engine
        if engine == "process":
            self.controller: Controller | EngineProcess = EngineProcess(
                scene, steps_per_frame=steps_per_frame, max_vertices=max_vertices,
                playing=playing)
        else:
            self.controller = Controller(scene, steps_per_frame=steps_per_frame,
                                         max_vertices=max_vertices, playing=playing)
        self.server = viser.ViserServer(host=host, port=port, label="Cabbage", verbose=verbose)
        self.view = MeshView(self.server)
        p = self.controller.params
        self.gui: GuiHandles = build_gui(
            self.server, p, steps_per_frame=steps_per_frame, max_vertices=max_vertices,
            shape=scene.shape or "disk", seed=scene.shape_seed, sources=p.sources,
        )
        self.history = History()
        self._shown = _Shown()
        self._colouring = "growth factor"
        self._redraw = threading.Event()
        self._reframe = True
        self._framed_radius = np.inf
        self._recorder: Any = None
        self._cad_pool: Any = None
        self._recorded_bytes = 0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._message_text = ""
        #: the panel's shape and seed when the current run started
        self._panel_start = (self.gui.shape.value, scene.shape_seed)
        self.controller.subscribe(self._on_event)
        self._wire()
        self._sync_play()

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int:
        """The TCP port the server listens on."""
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        """The address to open in a browser."""
        host = self.server.get_host()
        host = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{host}:{self.port}"

    def start(self) -> App:
        """Start the simulation and display threads (returns ``self``)."""
        loops = [("cabbage-view", self._view_loop)]
        if self.engine == "thread":
            loops.append(("cabbage-sim", self._sim_loop))
        for name, target in loops:
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def stop(self) -> None:
        """Stop both threads and the server."""
        self._stop.set()
        self.controller.close()
        self._redraw.set()
        for t in self._threads:
            t.join(timeout=30)
        if self._cad_pool is not None:
            self._cad_pool.shutdown(wait=False, cancel_futures=True)
        self.server.stop()

    def serve_forever(self) -> None:
        """Start, block until interrupted (Ctrl-C), then stop."""
        self.start()
        try:
            while not self._stop.is_set():
                time.sleep(0.5)
        finally:
            self.stop()

    # ------------------------------------------------------------------ worker threads
    def _sim_loop(self) -> None:
        c = self.controller
        assert isinstance(c, Controller)
        while not self._stop.is_set():
            c.wait_for_work(_POLL)
            if self._stop.is_set():
                break
            try:
                c.advance()
            except Exception as err:  # an engine bug must not kill the app silently
                c.pause()
                self._show_message("error", f"simulation stopped: {type(err).__name__}: {err}")

    def _view_loop(self) -> None:
        c = self.controller
        while not self._stop.is_set():
            got = c.wait_for_snapshot(self._shown.version, _POLL)
            redraw = self._redraw.is_set()
            if got is None and not redraw:
                self._update_rates()
                continue
            self._redraw.clear()
            if got is not None:
                snap, version = got
            else:
                snap, version = c.snapshot, c.version
            t0 = time.perf_counter()
            try:
                self._display(snap, version)
            except Exception as err:
                self._show_message("error", f"display failed: {type(err).__name__}: {err}")
            spare = 1.0 / MAX_FPS - (time.perf_counter() - t0)
            if spare > 0:
                time.sleep(spare)

    def _display(self, snap: Snapshot, version: int) -> None:
        frame = build_frame(snap, self._colouring)
        self.view.show(frame)
        s = self._shown
        s.snapshot, s.frame, s.version = snap, frame, version
        s.frames += 1
        s.frame_times = [t for t in s.frame_times if time.perf_counter() - t < 3.0]
        s.frame_times.append(time.perf_counter())
        self.gui.status.content = status_line(snap)
        self.gui.legend.content = frame.legend
        self.history.add(frame)
        x, nv, q, th = self.history.arrays()
        self.gui.plot_vertices.data = (x, nv)
        self.gui.plot_quality.data = (x, q, th)
        self._update_rates()
        if self._reframe:
            self._reframe = False
            self.frame_camera(frame)
        else:
            self._follow(frame)
        if self._recorder is not None:
            self._recorder.insert_sleep(RECORD_FRAME_SECONDS)
            self._recorded_bytes += len(frame.glb)
            if self._recorded_bytes > RECORD_MAX_BYTES:
                self.gui.record.value = False
                self._show_message("warning", "recording stopped at its size limit")

    def _update_rates(self) -> None:
        s = self._shown
        now = time.perf_counter()
        recent = [t for t in s.frame_times if now - t < 3.0]
        fps = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 2 else 0.0
        f = s.frame
        text = f"{self.controller.steps_per_second:.1f} steps/s · {fps:.1f} frames/s"
        if f is not None:
            text += (
                f" · {len(f.glb) / 1e3:,.0f} kB/frame  \n"
                f"face quality {f.mean_face_quality:.3f} · mean θ² {f.mean_dihedral_sq:.3g} rad²"
                f" · valence {f.mean_valence:.2f}"
            )
        if text != self.gui.rates.content:
            self.gui.rates.content = text

    # ------------------------------------------------------------------ camera
    def frame_camera(self, frame: Frame | None = None, keep_direction: bool = False) -> None:
        """Point the initial camera and every connected tab's camera at the whole mesh.

        With ``keep_direction`` each tab keeps the direction it looks from and only moves
        back (or closer) and re-centres, so following the growth does not undo an orbit.
        """
        frame = frame or self._shown.frame
        if frame is None:
            return
        lo, hi = frame.bbox
        centre = 0.5 * (lo + hi)
        radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-6)
        self._framed_radius = radius
        default = np.array([0.4, -0.9, 0.75])
        default /= np.linalg.norm(default)
        distance = 1.7 * radius
        self.server.initial_camera.position = tuple(centre + distance * default)
        self.server.initial_camera.look_at = tuple(centre)
        for client in self.server.get_clients().values():
            direction = default
            if keep_direction:
                d = np.asarray(client.camera.position) - np.asarray(client.camera.look_at)
                if np.linalg.norm(d) > 0:
                    direction = d / np.linalg.norm(d)
            with client.atomic():
                client.camera.position = tuple(centre + distance * direction)
                client.camera.look_at = tuple(centre)

    def _follow(self, frame: Frame) -> None:
        """Zoom out when the mesh has outgrown the framed view by a quarter."""
        lo, hi = frame.bbox
        radius = 0.5 * float(np.linalg.norm(hi - lo))
        if self.gui.follow.value and radius > 1.25 * self._framed_radius:
            self.frame_camera(frame, keep_direction=True)

    # ------------------------------------------------------------------ messages
    def _show_message(self, level: str, text: str, client: Any = None) -> None:
        icon = {"error": "⛔", "warning": "⚠️"}.get(level, "ℹ️")
        self._message_text = f"{icon} {text}"
        self.gui.message.content = self._message_text
        if level in ("warning", "error"):
            targets = [client] if client is not None else list(self.server.get_clients().values())
            for c in targets:
                c.add_notification(
                    "Refused" if level == "warning" else "Simulation problem", text,
                    color="yellow" if level == "warning" else "red", auto_close_seconds=10.0,
                )

    def _on_event(self, ev: Event) -> None:
        if ev.kind == "message":
            self._show_message(ev.level, ev.text)
        elif ev.kind == "playing":
            self._sync_play()
        elif ev.kind == "params":
            self._sync_params()
        elif ev.kind == "reset":
            self.history.clear()
            self._reframe = True
            self._sync_params()

    def _sync_play(self) -> None:
        playing = self.controller.playing
        self.gui.play.label = "Pause" if playing else "Play"
        self.gui.play.icon = "player-pause" if playing else "player-play"
        self.gui.step.disabled = playing

    def _sync_params(self) -> None:
        p = self.controller.params
        for name, slider in self.gui.params.items():
            value = float(getattr(p, name))
            if slider.value != value:
                slider.min = min(slider.min, value)
                slider.max = max(slider.max, value)
                slider.value = value
        if self.gui.sources.value != p.sources:
            self.gui.sources.value = p.sources
        mode = quality_of(p)
        if mode is not None and self.gui.quality.value != mode:
            self.gui.quality.value = mode
        if float(self.gui.cad_thickness.value) != (p.shell_thickness or 0.0):
            self.gui.cad_thickness.value = p.shell_thickness or 0.0

    # ------------------------------------------------------------------ callbacks
    def _wire(self) -> None:
        g, c = self.gui, self.controller

        @g.play.on_click
        def _(_ev) -> None:
            c.pause() if c.playing else c.play()

        g.step.on_click(lambda _ev: c.request_step())
        g.reset.on_click(lambda _ev: self._reset_from_panel())
        g.clear_picks.on_click(lambda _ev: c.clear_picks())
        g.frame_camera.on_click(lambda _ev: self.frame_camera())

        @g.steps_per_frame.on_update
        def _(_ev) -> None:
            c.set_steps_per_frame(int(g.steps_per_frame.value))

        @g.max_vertices.on_update
        def _(ev) -> None:
            self._guarded(lambda: c.set_max_vertices(int(g.max_vertices.value)), ev)

        for name, slider in g.params.items():
            slider.on_update(self._param_callback(name, slider))

        @g.quality.on_update
        def _(ev) -> None:
            mode = str(g.quality.value)
            if quality_of(c.params) != mode:
                self._guarded(lambda: c.set_params(**quality_changes(mode)), ev)

        @g.sources.on_update
        def _(ev) -> None:
            if c.params.sources != g.sources.value:
                self._guarded(lambda: c.set_param("sources", g.sources.value), ev)

        @g.colouring.on_update
        def _(_ev) -> None:
            self._colouring = g.colouring.value
            self._redraw.set()

        @g.show_boundary.on_update
        def _(_ev) -> None:
            self.view.show_boundary = bool(g.show_boundary.value)
            self._redraw.set()

        @g.show_sources.on_update
        def _(_ev) -> None:
            self.view.show_sources = bool(g.show_sources.value)
            self._redraw.set()

        @g.upload.on_upload
        def _(ev) -> None:
            self._upload(g.upload.value.name, g.upload.value.content, ev.client)

        @g.downloads.on_click
        def _(ev) -> None:
            self._download(str(g.downloads.value), ev.client)

        @g.cad_thickness.on_update
        def _(ev) -> None:
            value = float(g.cad_thickness.value) or None
            if c.params.shell_thickness != value:
                # a value too thick for the mesh is refused by the engine with a warning
                if not self._guarded(lambda: c.set_params(shell_thickness=value), ev):
                    g.cad_thickness.value = c.params.shell_thickness or 0.0

        @g.record.on_update
        def _(_ev) -> None:
            self._set_recording(bool(g.record.value))

        @g.download_recording.on_click
        def _(ev) -> None:
            self._download_recording(ev.client)

        @self.view.mesh.on_click
        def _(ev) -> None:
            c.pick_ray(np.asarray(ev.ray_origin), np.asarray(ev.ray_direction),
                       snapshot=self._shown.snapshot)

    def _guarded(self, fn: Callable[[], Any], ev: Any) -> bool:
        try:
            fn()
        except CabbageError as err:
            self._show_message("warning", str(err), client=getattr(ev, "client", None))
            return False
        return True

    def _param_callback(self, name: str, slider: Any) -> Callable[[Any], None]:
        def callback(ev: Any) -> None:
            value = float(slider.value)
            if float(getattr(self.controller.params, name)) == value:
                return  # the panel catching up with the engine, not the user
            if not self._guarded(lambda: self.controller.set_param(name, value), ev):
                slider.value = float(getattr(self.controller.params, name))

        return callback

    def _reset_from_panel(self) -> None:
        """Reset: the shape and seed chosen in the panel, or the current run's own surface
        (a mesh file or upload) when the panel's choice has not changed since it started."""
        g, c = self.gui, self.controller
        seed = None if int(g.seed.value) < 0 else int(g.seed.value)
        shape = str(g.shape.value)
        if (shape, seed) == self._panel_start:
            c.reset()
        else:
            c.reset(Scene(shape=shape, shape_seed=seed, params=c.params))
        self._panel_start = (shape, seed)

    def _upload(self, name: str, content: bytes, client: Any) -> None:
        try:
            V, F = read_uploaded_mesh(name, content)
            scene = Scene(shape=None, mesh_data=(V, F), params=self.controller.params)
            sim = scene.build()  # refuse here, visibly, what the engine refuses
        except CabbageError as err:
            self._show_message("warning", f"upload refused: {err}", client=client)
            return
        except Exception as err:  # a reader failing on a malformed file
            self._show_message("warning", f"upload refused: {name!r} is not a readable mesh "
                               f"({type(err).__name__})", client=client)
            return
        self.controller.reset(scene, sim, label=name)
        self._panel_start = (self.gui.shape.value, None if int(self.gui.seed.value) < 0
                             else int(self.gui.seed.value))

    def _download(self, kind: str, client: Any) -> None:
        snap = self._shown.snapshot or self.controller.snapshot
        stem = f"cabbage_step{snap.step}"
        try:
            if kind == "PLY":
                name, data = stem + ".ply", ply_bytes(snap, self.controller.params.shell_thickness)
            elif kind == "OBJ":
                name, data = stem + ".obj", obj_bytes(snap)
            elif kind == "GLB":
                name, data = stem + ".glb", glb_bytes(snap, self._colouring)
            elif kind == "TOML":
                name, data = stem + ".toml", self.scene_toml(snap).encode()
            elif kind == "3DM":
                name, data = stem + ".3dm", self._cad(snap, client)
            elif kind == "PNG":
                cam = client.camera
                h, w = max(int(cam.image_height), 64), max(int(cam.image_width), 64)
                image = client.get_render(h, w, transport_format="png", timeout=30.0)
                name, data = stem + ".png", png_bytes(image)
            else:
                return
        except (CabbageError, TimeoutError) as err:
            self._show_message("warning", f"{kind} download failed: {err}", client=client)
            return
        except Exception as err:  # a worker that crashed, a browser that went away
            self._show_message("error", f"{kind} download failed: {type(err).__name__}: {err}",
                               client=client)
            return
        client.send_file_download(name, data, save_immediately=True)

    def _cad(self, snap: Snapshot, client: Any) -> bytes:
        """Build the CAD solid in a worker process (it holds the interpreter for seconds)."""
        import concurrent.futures
        import multiprocessing

        thickness = float(self.gui.cad_thickness.value) or default_thickness(snap)
        note = None
        if client is not None and hasattr(client, "add_notification"):
            note = client.add_notification(
                "Building the CAD solid", f"{snap.n_vertices:,} vertices, thickness "
                f"{thickness:.3g}; this takes a while", loading=True, with_close_button=False)
        try:
            if self._cad_pool is None:
                self._cad_pool = concurrent.futures.ProcessPoolExecutor(
                    max_workers=1, mp_context=multiprocessing.get_context("spawn"))
            return self._cad_pool.submit(cad_3dm_bytes, snap.V, snap.F, thickness,
                                         self.controller.params.shell_thickness).result(
                timeout=1800)
        finally:
            if note is not None:
                note.remove()

    def scene_toml(self, snap: Snapshot | None = None) -> str:
        """The scene file that reproduces the current run up to the shown step."""
        snap = snap or self.controller.snapshot
        return self.controller.scene_toml(snap.step)

    def _set_recording(self, on: bool) -> None:
        if on and self._recorder is None:
            self._recorder = self.server.get_scene_serializer()
            self._recorded_bytes = 0
            self.gui.download_recording.disabled = True
            self._show_message("info", "recording the growth; untick to stop")
        elif not on and self._recorder is not None:
            self.gui.download_recording.disabled = False
            self._show_message("info", "recording stopped; download it as a web page")

    def _download_recording(self, client: Any) -> None:
        rec, self._recorder = self._recorder, None
        if rec is None or self.gui.record.value:
            self._show_message("warning", "untick 'record growth' first", client=client)
            self._recorder = rec
            return
        self.gui.download_recording.disabled = True
        html = rec.as_html()
        client.send_file_download("cabbage_growth.html", html.encode(), save_immediately=True)
