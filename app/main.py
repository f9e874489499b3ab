"""The Cabbage web app: a viser server, the simulation, a display thread and one feeder per tab.

* The **simulation** runs in a child process (:mod:`cabbage.app.engine`) or, for tests, in a
  thread that loops over :meth:`Controller.advance`: apply the commands the panel recorded,
  step while playing, keep the state in the history, publish a snapshot.
* The **display thread** takes the newest snapshot, builds one compact
  :class:`~cabbage.app.view.Frame` from it (only when some tab is ready for one) and updates
  the server-wide panel: colour bar, quality numbers, plots, the History folder.
* Every **browser tab** has its own scene nodes and status line and a feeder thread
  (:class:`Tab`): it sends the newest frame and learns when the tab has taken it in -- a
  round trip through the tab's message queue (a ``localStorage`` read, answered only after the
  frame's messages before it were applied).  Only a few frames, for at most a second, may be
  on their way to a tab, so a slow tab never builds a backlog: it takes in what arrived since
  it last drew and draws the newest, however many tabs are open and however slow each draws.
* Panel callbacks (viser's thread pool) only talk to the controller, which never blocks them on
  a step.

Every control lives on the server-wide GUI, so several tabs watch and steer one simulation.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import re
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import viser
from cabbage.app.controller import Controller, Event, Shown, pick_vertex_id, status_line
from cabbage.app.engine import EngineProcess
from cabbage.app.export import (
    cad_3dm_bytes,
    cad_worker_pool,
    default_thickness,
    glb_bytes,
    obj_bytes,
    ply_bytes,
    png_bytes,
)
from cabbage.app.gui import (
    NO_SCENE,
    SLIDERS,
    GuiHandles,
    build_gui,
    method_slider_visibility,
    quality_changes,
    quality_of,
    scene_library,
    slider_label_of,
)
from cabbage.app.history import release_freed_memory
from cabbage.app.picking import Camera, box_select, brush_vertices
from cabbage.app.view import (
    Frame,
    MeshView,
    build_frame,
    configure_scene,
    mesh_stats,
    winding_needs_fix,
)

from cabbage.errors import CabbageError, MeshError, ParameterError
from cabbage.mesh.check import FINE_START
from cabbage.scene import Scene
from cabbage.simulation import Snapshot

__all__ = ["App", "PlotSeries", "Settler", "Tab", "box_change", "load_meshlab",
           "load_uploaded_mesh", "png_size", "read_uploaded_mesh", "read_uploaded_scene"]

#: Longest a display update waits before re-checking (seconds); also the idle poll period.
_POLL = 0.25
#: The display thread builds at most this many frames per second.
MAX_FPS = 30.0
#: Quality numbers and the History folder are refreshed at most this often while growing (s).
PANEL_PERIOD = 0.5
#: The quality numbers (a half-edge table, 5 ms at 30k vertices) are computed at most this
#: often while growing (s), and a point added to the plots (at 1 s the default form's run of
#: about 8 s left its plots with seven points).
STATS_PERIOD = 0.25
#: The plots (arrays of up to 600 points) are sent at most this often while growing (s).
PLOT_PERIOD = 1.0
#: A tab that has not taken a frame in within this many seconds gets the next one anyway.
ACK_TIMEOUT = 10.0
#: Frames a tab may have been sent and not yet taken in ...
FRAMES_IN_FLIGHT = 16
#: ... and no new one once the oldest of them has waited this long (seconds).
IN_FLIGHT_SECONDS = 1.0
#: The display thread spends at most this share of a core building frames.
DISPLAY_SHARE = 0.25
#: How often the display checks whether the engine's face winding needs re-winding (s).
WINDING_CHECK_PERIOD = 2.0
#: Recording: seconds of playback per recorded frame, and a cap on the recorded bytes.
RECORD_FRAME_SECONDS = 1.0 / 15.0
RECORD_MAX_BYTES = 400_000_000
#: An upload larger than this gets a "reading the mesh" notice while it is read and prepared.
UPLOAD_NOTICE_BYTES = 1_000_000
#: The PNG download is rendered at this many times the tab's canvas size (a 1280 x 800 window
#: gives 2560 x 1600 pixels), its longer side capped at PNG_MAX_SIDE.
PNG_SCALE = 2
PNG_MAX_SIDE = 4096
#: Upper bound of an uploaded file.
UPLOAD_MAX_BYTES = 200_000_000
#: A number typed into a box applies once it has stayed unchanged this long (seconds): the
#: browser reports every keystroke, and "2000" typed into *memory (MB)* must not first apply
#: 2 and 20 (which would thin the History out for good) or "50000" into *stop at* 5 (which
#: pauses the run).  A browser busy drawing can hold a keystroke back for about a second, so
#: the wait is longer than that; and a *stop at* that is not above the vertex count while the
#: run grows is not applied at all (Pause stops a run).  A slider's refused value (a keystroke
#: on the way to a valid one) is reported and undone only after the same wait, if no other
#: value came in the meantime.
TYPING_SETTLE = 1.5


def browser_url(host: str, port: int) -> str:
    """The address a browser opens for a server listening on ``host``: every interface
    (``0.0.0.0``, ``::``) is reached through this machine's own address, and an IPv6 address
    goes in brackets."""
    host = {"0.0.0.0": "127.0.0.1", "": "127.0.0.1", "::": "::1"}.get(host, host)
    if ":" in host:
        host = f"[{host}]"
    return f"http://{host}:{port}"


#: The parameters that have a slider, longest name first (so that a name inside another is
#: replaced after it).
_SLIDER_FIELDS = tuple(sorted({spec.field for specs in SLIDERS.values() for spec in specs},
                              key=len, reverse=True))


def _in_panel_words(text: str) -> str:
    """``text`` with every parameter that has a slider named by the slider's label, and the
    command line's ``(--set key=value ...)`` advice left out (the sliders are named instead)."""
    text = re.sub(r" \(--set [^)]*\)", "", text)
    for name in _SLIDER_FIELDS:
        text = re.sub(rf"\b{re.escape(name)}\b", slider_label_of(name), text)
    return text


@contextmanager
def _busy_notice(client: Any, title: str, body: str) -> Iterator[None]:
    """A loading notification in ``client``'s tab while the block runs (none without a
    client that can show one)."""
    note = None
    if client is not None and hasattr(client, "add_notification"):
        note = client.add_notification(title, body, loading=True, with_close_button=False)
    try:
        yield
    finally:
        if note is not None:
            note.remove()


class Settler:
    """Runs the last of a burst of calls under one key, once none came for ``delay`` seconds.

    ``later(key, fn)`` replaces a waiting call of the same key; ``flush()`` runs every waiting
    call now (tests, and what a user's Enter would do); ``cancel()`` drops them (shutdown).
    Calls run in a timer thread.
    """

    def __init__(self, delay: float) -> None:
        self.delay = float(delay)
        self._lock = threading.Lock()
        self._waiting: dict[Any, tuple[threading.Timer, Callable[[], None]]] = {}

    def later(self, key: Any, fn: Callable[[], None]) -> None:
        """Run ``fn`` after ``delay`` seconds unless another call under ``key`` comes first."""
        timer = threading.Timer(self.delay, self._fire, (key,))
        timer.daemon = True
        with self._lock:
            old = self._waiting.pop(key, None)
            self._waiting[key] = (timer, fn)
        if old is not None:
            old[0].cancel()
        timer.start()

    def _fire(self, key: Any) -> None:
        with self._lock:
            entry = self._waiting.get(key)
            if entry is None or entry[0] is not threading.current_thread():
                return  # replaced or flushed meanwhile
            del self._waiting[key]
        entry[1]()

    def waiting_for(self, key: Any) -> bool:
        """Whether a call under ``key`` waits to run (the panel then leaves its box alone)."""
        with self._lock:
            return key in self._waiting

    def drop(self, key: Any) -> None:
        """Forget the call waiting under ``key``, if any."""
        with self._lock:
            entry = self._waiting.pop(key, None)
        if entry is not None:
            entry[0].cancel()

    def flush(self) -> None:
        """Run every waiting call now, in this thread, in the order they were made."""
        for fn in self._take_all():
            fn()

    def cancel(self) -> None:
        """Drop every waiting call."""
        self._take_all()

    def _take_all(self) -> list[Callable[[], None]]:
        with self._lock:
            entries = list(self._waiting.values())
            self._waiting.clear()
        for timer, _ in entries:
            timer.cancel()
        return [fn for _, fn in entries]

    @property
    def waiting(self) -> int:
        """Calls waiting to run."""
        with self._lock:
            return len(self._waiting)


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


#: An upload with more vertices than this is remeshed to ``prepare``'s default size: the growth
#: refines about sevenfold in its first steps.
UPLOAD_PREPARE_ABOVE = FINE_START


def box_change(picked: np.ndarray, caught: np.ndarray,
               remove: bool) -> tuple[np.ndarray, str, str]:
    """What a box pick (or unpick) changes: the caught vertices (indices) that are not picked
    (that are), and the message ``(level, text)``.  The count is of those alone, as the undo
    entry's is (it counted the whole box, one more than Undo when one was picked already)."""
    caught = np.asarray(caught, dtype=np.int64)
    idx = caught[picked[caught]] if remove else caught[~picked[caught]]
    if len(idx):
        return idx, "info", f"box: {len(idx):,} vertices {'unpicked' if remove else 'picked'}"
    why = (" that is picked" if remove else
           "; drag it over the mesh" if not len(caught) else " that is not picked already")
    return idx, "warning", "the box caught no visible vertex" + why


def load_meshlab() -> None:
    """Load MeshLab (pymeshlab), which repairs uploads in a handler thread, on this thread.

    Call it on the main thread before any handler runs: loaded first by a handler thread and
    used there, MeshLab corrupted the heap, and the app aborted when it stopped
    ("malloc_consolidate(): unaligned fastbin chunk detected")."""
    import pymeshlab  # noqa: F401


def load_uploaded_mesh(name: str, content: bytes) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """An uploaded mesh ready to grow, and what was done to it.

    Like :func:`read_uploaded_mesh`, but a mesh that ``check_mesh`` refuses for a defect that
    :func:`cabbage.mesh.prepare.prepare_mesh` repairs (bowties, non-manifold edges, pieces,
    degenerate faces ...), or one far too fine to grow, is prepared (``cabbage prepare`` with
    its defaults) instead of refused.

    Returns
    -------
    V : (n, 3) float64, F : (m, 3) int64, notes : list of str (one line per repair)
    """
    from cabbage.errors import RepairableMeshError
    from cabbage.mesh.prepare import prepare_mesh

    clean = False
    try:
        V, F = read_uploaded_mesh(name, content)
    except RepairableMeshError as err:
        reason = str(err)
        V, F = _read_upload_raw(name, content)
    else:
        clean = True
        if V.shape[0] <= UPLOAD_PREPARE_ABOVE:
            return V, F, []
        reason = f"{V.shape[0]:,} vertices is far more than growth starts from"
    result = prepare_mesh(V, F)
    if clean:
        from cabbage.intersect import self_intersecting_faces

        crossed = int(self_intersecting_faces(result.V, result.F).sum())
        if crossed and not self_intersecting_faces(V, F).any():
            # a grown form (the app's own PLY download): its sheets lie closer than the
            # coarse copy's edges, so coarsening made it cross itself; the form is kept
            return V, F, [f"kept {name!r} as it is ({V.shape[0]:,} vertices): a coarser copy "
                          f"crossed itself ({crossed} faces), its sheets lie too close; a "
                          "start this fine refines about sevenfold in its first steps, so "
                          "raise stop at to let it grow"]
    notes = [f"prepared {name!r} ({reason})", *result.repairs,
             f"Hausdorff distance {100 * result.hausdorff_relative:.2f} % of the diagonal"]
    return result.V, result.F, notes + result.notes


def _read_upload_raw(name: str, content: bytes) -> tuple[np.ndarray, np.ndarray]:
    """The upload's arrays as read, unchecked (for :func:`load_uploaded_mesh`)."""
    import os
    import tempfile

    from cabbage.mesh.io import read_mesh

    suffix = os.path.splitext(name)[1].lower()
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "upload" + suffix)
        with open(path, "wb") as fh:
            fh.write(content)
        data = read_mesh(path)
    return data.V, data.F


def png_size(height: int, width: int) -> tuple[int, int]:
    """Pixel size (height, width) of the PNG download for a canvas of ``height x width``:
    ``PNG_SCALE`` times the canvas, at least 64 pixels a side, the longer side at most
    ``PNG_MAX_SIDE`` (the shape kept)."""
    h, w = max(height, 64) * PNG_SCALE, max(width, 64) * PNG_SCALE
    shrink = min(1.0, PNG_MAX_SIDE / max(h, w))
    return max(int(h * shrink), 64), max(int(w * shrink), 64)


def read_uploaded_scene(name: str, content: bytes) -> Scene:
    """Parse and check an uploaded scene file (TOML).

    Raises
    ------
    ParameterError
        Not a ``.toml`` file, empty, too large, not UTF-8 text, not a valid scene, or naming a
        mesh file (an upload cannot bring it along; the app's TOML download has the mesh
        inline).
    """
    if not name.lower().endswith(".toml"):
        raise ParameterError(f"{name!r}: a scene file ends in .toml")
    if not content:
        raise ParameterError(f"{name!r} is empty")
    if len(content) > UPLOAD_MAX_BYTES:
        raise ParameterError(f"{name!r} is larger than {UPLOAD_MAX_BYTES // 1_000_000} MB")
    try:
        text = content.decode("utf-8")
    except UnicodeDecodeError:
        raise ParameterError(f"{name!r} is not a UTF-8 text file") from None
    try:
        scene = Scene.from_toml(text)
    except CabbageError as err:
        raise ParameterError(f"{name!r}: {err}") from None
    if scene.mesh is not None:
        raise ParameterError(
            f"{name!r} names the mesh file {scene.mesh!r}, which an upload cannot bring along; "
            "upload a scene with the mesh inline (the app's TOML download) or start the app "
            "with --scene")
    return scene


def _fmt(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


class PlotSeries:
    """Per-branch series for the plots: step, vertex count, face quality, mean θ²."""

    def __init__(self, max_points: int = 600) -> None:
        self.max_points = max_points
        self._rows: dict[int, list[tuple[float, float, float, float]]] = {}

    def clear(self) -> None:
        """Forget every point."""
        self._rows = {}

    def add(self, branch: int, step: int, n_vertices: int, quality: float,
            dihedral_sq: float) -> None:
        """Append a point to ``branch`` (a repeated or earlier step drops the points after it,
        as a branch only grows forward)."""
        rows = self._rows.setdefault(branch, [])
        while rows and rows[-1][0] >= step:
            rows.pop()
        rows.append((float(step), float(n_vertices), quality, dihedral_sq))
        if len(rows) > self.max_points:
            self._rows[branch] = rows[::2]  # keep the whole branch, at half the resolution

    def arrays(self, lineage: list[tuple[int, int | None]] | None = None,
               upto: int | None = None) -> tuple[np.ndarray, ...]:
        """``(steps, vertices, face quality, mean θ²)`` along a history lineage (``(branch,
        upper step)`` pairs, deepest first; default: every branch), up to step ``upto``."""
        if lineage is None:
            lineage = [(b, None) for b in self._rows]
        taken: dict[float, tuple[float, float, float, float]] = {}
        for b, limit in lineage:
            for row in self._rows.get(b, ()):
                if (limit is None or row[0] <= limit) and row[0] not in taken:
                    taken[row[0]] = row
        rows = [taken[k] for k in sorted(taken) if upto is None or k <= upto]
        if not rows:
            return tuple(np.zeros(1) for _ in range(4))
        return tuple(np.asarray(col, dtype=np.float64) for col in zip(*rows, strict=True))


@dataclasses.dataclass
class _Shown:
    """What the display thread built last."""

    snapshot: Snapshot | None = None
    frame: Frame | None = None
    shown: Shown | None = None
    version: int = 0
    frames: int = 0
    frame_times: list[float] = dataclasses.field(default_factory=list)


class _FrameBox:
    """The newest frame, handed from the display thread to the tabs' feeders.

    Frames are numbered in the order they were built, not by the snapshot they show: a frame
    built again for the same snapshot (another colouring, the boundary lines off, while paused)
    is newer and goes to every tab."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._seq = 0
        self.item: tuple[int, Frame, Snapshot, Shown | None] | None = None

    def put(self, frame: Frame, snap: Snapshot, shown: Shown | None) -> None:
        with self._cond:
            self._seq += 1
            self.item = (self._seq, frame, snap, shown)
            self._cond.notify_all()

    def wait(self, newer_than: int, timeout: float):
        """The newest item if its number is above ``newer_than``, else None after ``timeout``."""
        with self._cond:
            if self.item is None or self.item[0] <= newer_than:
                self._cond.wait(timeout)
            if self.item is None or self.item[0] <= newer_than:
                return None
            return self.item

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()


class Tab:
    """One browser tab: its own mesh nodes and status line, fed at its own pace.

    The feeder thread sends the newest frame and, right after it, a read of a ``localStorage``
    key of the tab: the tab answers only after it has applied the messages queued before the
    request, so the answer means the frame is in.  At most :data:`FRAMES_IN_FLIGHT` frames
    may be on their way, and none once the oldest of them has waited
    :data:`IN_FLIGHT_SECONDS`: a tab that draws slowly takes in several frames at once and draws
    the newest, a tab that stops reading stops getting frames, and nothing piles up.
    """

    def __init__(self, app: App, client: Any) -> None:
        import concurrent.futures

        self.app = app
        self.client = client
        self.view = MeshView(client)
        self.view.show_picked = app.show_picked
        self.status = client.gui.add_markdown("step 0 · 0 vertices · 0 sources · 0 picked",
                                              order=-1.0)
        self.snapshot: Snapshot | None = None  # what the tab shows (for clicks and boxes)
        self.shown: Shown | None = None
        self.frame: Frame | None = None
        self.sent_seq = 0  # the number of the last frame sent (see _FrameBox)
        self._taken_seq = 0
        self.box: str | None = None  # an armed box selection: "pick" or "unpick"
        self.box_note: Any = None  # this tab's notice of it, shown while it is armed
        self.ack_times: collections.deque[float] = collections.deque(maxlen=120)
        #: (step shown, when the engine published it, when the tab took it in)
        self.acks: collections.deque[tuple[int, float, float]] = collections.deque(maxlen=4000)
        self._cond = threading.Condition()
        self._in_flight: collections.deque[float] = collections.deque()  # send times
        self._last_sent = -np.inf
        self._stop = threading.Event()
        self._acks = concurrent.futures.ThreadPoolExecutor(
            max_workers=FRAMES_IN_FLIGHT, thread_name_prefix=f"cabbage-ack-{client.client_id}")
        self.view.mesh.on_click(app._on_mesh_click)
        self._thread = threading.Thread(target=self._run, name=f"cabbage-tab-{client.client_id}",
                                        daemon=True)
        self._thread.start()

    @property
    def busy(self) -> bool:
        """Whether the tab cannot take another frame now."""
        with self._cond:
            return self._full()

    def _full(self) -> bool:
        f = self._in_flight
        now = time.monotonic()
        return len(f) >= FRAMES_IN_FLIGHT or (bool(f) and now - f[0] > IN_FLIGHT_SECONDS) or (
            now - self._last_sent < 1.0 / self.app.view_fps)

    def settle(self, timeout: float) -> None:
        """Wait (at most ``timeout`` s) until every frame sent has been taken in: a click or a
        download that the tab sent after showing a frame then acts on that frame, not on the
        one before whose acknowledgement is still being processed."""
        end = time.monotonic() + timeout
        with self._cond:
            while self._in_flight and not self._stop.is_set():
                left = end - time.monotonic()
                if left <= 0:
                    return
                self._cond.wait(left)

    @property
    def fps(self) -> float:
        """Frames this tab took in per second over the last three seconds."""
        now = time.monotonic()
        recent = [t for t in self.ack_times if now - t < 3.0]
        return (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 2 else 0.0

    def close(self) -> None:
        """Stop feeding (the tab went away)."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self.app._frames.wake()
        self._acks.shutdown(wait=False, cancel_futures=True)

    def _run(self) -> None:
        app = self.app
        while not self._stop.is_set() and not app._stop.is_set():
            with self._cond:
                if self._full():
                    self._cond.wait(0.05)
                    continue
            item = app._frames.wait(self.sent_seq, _POLL)
            if item is None:
                continue
            seq, frame, snap, shown = item
            try:
                self.view.show(frame)
                self.status.content = app._tab_status(self, frame, snap, shown)
            except Exception:
                break  # the tab disconnected
            self.sent_seq = seq
            with self._cond:
                self._last_sent = time.monotonic()
                self._in_flight.append(self._last_sent)
            try:
                self._acks.submit(self._await_ack, item)
            except RuntimeError:
                break  # closing

    def _await_ack(self, item: tuple[int, Frame, Snapshot, Shown | None]) -> None:
        seq, frame, snap, shown = item
        try:
            self.client.local_storage.get_item("cabbage-frame", timeout=ACK_TIMEOUT)
        except TimeoutError:
            pass  # a very slow tab: count the frame as arrived, it gets newer ones anyway
        except Exception:
            self.close()  # the tab disconnected
            return
        now = time.monotonic()
        with self._cond:
            if self._in_flight:
                self._in_flight.popleft()
            if seq > self._taken_seq:
                self._taken_seq = seq
                self.snapshot, self.shown, self.frame = snap, shown, frame
            self.ack_times.append(now)
            if shown is not None:
                self.acks.append((shown.step, shown.time, now))
            self._cond.notify_all()
        self.app._tab_ready()


class _Recorder:
    """Records the frames into a scene serializer of a private viser server (no browser ever
    connects to it), so that the tabs' own nodes stay per-tab."""

    def __init__(self) -> None:
        self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        configure_scene(self.server.scene)
        self.view = MeshView(self.server)
        self.serializer = self.server.get_scene_serializer()
        self.bytes = 0

    def add(self, frame: Frame) -> None:
        self.view.show(frame)
        self.serializer.insert_sleep(RECORD_FRAME_SECONDS)
        self.bytes += len(frame.glb)

    def html(self) -> str:
        return self.serializer.as_html()

    def close(self) -> None:
        self.server.stop()


class App:
    """The running app: server, controller, panel, display thread and one feeder per tab.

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
    history_mb : float
        Memory budget of the history in MB (default 1000: 1 GB).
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
        history_mb: float = 1000.0,
    ) -> None:
        scene = scene or Scene()
        load_meshlab()
        if engine not in ("process", "thread"):
            raise ValueError(f"engine must be 'process' or 'thread', got {engine!r}")
        self.engine = engine
        history_bytes = int(history_mb * 1e6)
        if engine == "process":
            self.controller: Controller | EngineProcess = EngineProcess(
                scene, steps_per_frame=steps_per_frame, max_vertices=max_vertices,
                playing=playing, history_bytes=history_bytes)
        else:
            self.controller = Controller(scene, steps_per_frame=steps_per_frame,
                                         max_vertices=max_vertices, playing=playing,
                                         history_bytes=history_bytes)
        self.server = viser.ViserServer(host=host, port=port, label="Cabbage", verbose=verbose)
        configure_scene(self.server.scene)
        p = self.controller.params
        self.gui: GuiHandles = build_gui(
            self.server, p, steps_per_frame=steps_per_frame, max_vertices=max_vertices,
            shape=scene.shape or "disk", seed=scene.shape_seed, sources=p.sources,
            history_mb=history_mb,
        )
        self.plots = PlotSeries()
        self._shown = _Shown()
        self._frames = _FrameBox()
        self._tabs: dict[int, Tab] = {}
        self._tabs_lock = threading.Lock()
        self._ready = threading.Condition()
        self._colouring = "growth factor"
        self.show_boundary = True
        self.show_picked = True
        self.view_fps = 30.0  # most frames per second sent to each tab
        self._redraw = threading.Event()
        self._reframe = True
        self._framed_radius = np.inf
        self._recorder: _Recorder | None = None
        self._cad_pool: Any = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._message_text = ""
        self._stats: dict[str, float] = {}
        self._stats_time = -np.inf
        self._plot_time = -np.inf
        self._winding_time = -np.inf
        self._orient = True
        self._panel_time = -np.inf
        self._local = threading.local()  # marks panel values set by the app, not a user
        self._settle = Settler(TYPING_SETTLE)
        #: per slider: its value before the current burst of typing (a refused number puts
        #: back what was there before the typing began)
        self._burst: dict[str, float] = {}
        self._library = scene_library()
        #: the panel's shape and seed when the current run started, and whether a user has
        #: chosen either since (then Reset starts from them, even when they read the same)
        self._panel_start = (self.gui.shape.value, scene.shape_seed)
        self._panel_chosen = False
        self.controller.subscribe(self._on_event)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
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
        return browser_url(self.server.get_host(), self.port)

    @property
    def tabs(self) -> list[Tab]:
        """The connected browser tabs."""
        with self._tabs_lock:
            return list(self._tabs.values())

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
        """Stop the threads, the simulation and the server."""
        self._stop.set()
        self._settle.cancel()
        self.controller.close()
        self._redraw.set()
        self._frames.wake()
        for tab in self.tabs:
            tab.close()
        for t in self._threads:
            t.join(timeout=30)
        pool, self._cad_pool = self._cad_pool, None
        if pool is not None:
            # a conversion under way would keep its worker alive after the app: end it
            workers = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for worker in workers:
                if worker.is_alive():
                    worker.terminate()
        if self._recorder is not None:
            self._recorder.close()
        self.server.stop()

    def serve_forever(self) -> None:
        """Start, block until interrupted (Ctrl-C, or SIGTERM: a service manager's stop), then
        stop, taking the CAD worker and the engine process down too."""
        import signal

        self.start()
        previous = None
        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGTERM, lambda *_: self._stop.set())
        try:
            while not self._stop.is_set():
                time.sleep(0.5)
        finally:
            self.stop()
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)

    def _on_connect(self, client: Any) -> None:
        tab = Tab(self, client)
        with self._tabs_lock:
            self._tabs[client.client_id] = tab
        self._redraw.set()  # a frame for the new tab, even while nothing grows
        self._frames.wake()

    def _on_disconnect(self, client: Any) -> None:
        with self._tabs_lock:
            tab = self._tabs.pop(client.client_id, None)
        if tab is not None:
            tab.close()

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

    def _tab_ready(self) -> None:
        with self._ready:
            self._ready.notify_all()

    def _wait_for_a_free_tab(self, timeout: float) -> None:
        """Build a frame only when a tab can take it (or none is open): no wasted frames."""
        deadline = time.monotonic() + timeout
        with self._ready:
            while not self._stop.is_set():
                tabs = self.tabs
                if not tabs or any(not t.busy for t in tabs):
                    return
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                self._ready.wait(min(left, 0.05))

    def _view_loop(self) -> None:
        c = self.controller
        while not self._stop.is_set():
            got = c.wait_for_snapshot(self._shown.version, _POLL)
            redraw = self._redraw.is_set()
            if got is None and not redraw:
                self._update_rates()
                if time.monotonic() - self._panel_time > 1.0:
                    self._sync_panel()
                continue
            if not self.tabs and self._recorder is None:
                # nobody watches: keep what is shown current for the panel, build no frames
                snap, version, shown = c.latest()
                s = self._shown
                s.snapshot, s.shown, s.version = snap, shown, version
                self._sync_panel()
                # the plots still get their points: a tab opened later shows the whole run
                if time.perf_counter() - self._stats_time > STATS_PERIOD:
                    self._stats_time = time.perf_counter()
                    self._stats = mesh_stats(snap.V, snap.F)
                    self._plot_point(snap, shown)
                time.sleep(PANEL_PERIOD)
                continue
            self._wait_for_a_free_tab(2.0)
            self._redraw.clear()
            snap, version, shown = c.latest()
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                self._display(snap, version, shown)
            except Exception as err:
                self._show_message("error", f"display failed: {type(err).__name__}: {err}")
            took = time.perf_counter() - t0
            cpu = time.thread_time() - c0  # the CPU it used, not the time others took
            spare = max(1.0 / MAX_FPS, cpu / DISPLAY_SHARE) - took
            if spare > 0:
                time.sleep(spare)

    def _display(self, snap: Snapshot, version: int, shown: Shown | None = None) -> None:
        shown = shown or getattr(self.controller, "shown", None)
        mode = shown.params.sources if shown is not None else None
        now = time.perf_counter()
        if now - self._winding_time > WINDING_CHECK_PERIOD:
            self._winding_time = now
            self._orient = winding_needs_fix(snap.F, snap.n_vertices)
        frame = build_frame(snap, self._colouring, boundary=self.show_boundary,
                            sources_mode=mode, orient=self._orient)
        self._frames.put(frame, snap, shown)
        s = self._shown
        s.snapshot, s.frame, s.shown, s.version = snap, frame, shown, version
        s.frames += 1
        now = time.perf_counter()
        s.frame_times = [t for t in s.frame_times if now - t < 3.0]
        s.frame_times.append(now)
        if self.gui.legend.content != frame.legend:
            self.gui.legend.content = frame.legend
        growing = self.controller.playing
        if not growing or now - self._stats_time > STATS_PERIOD:
            self._stats_time = now
            self._stats = mesh_stats(snap.V, snap.F, frame.twin)
            self._plot_point(snap, shown)
        if not growing or now - self._plot_time > PLOT_PERIOD:
            self._plot_time = now
            self._update_plots(shown)
        if not growing or time.monotonic() - self._panel_time > PANEL_PERIOD:
            self._update_rates()
            self._sync_panel()  # stamps _panel_time (monotonic clock)
        if self._reframe:
            self._reframe = False
            self.frame_camera(frame)
        else:
            self._follow(frame)
        rec = self._recorder
        if rec is not None:
            rec.add(frame)
            if rec.bytes > RECORD_MAX_BYTES:
                self.gui.record.value = False
                self._show_message("warning", "recording stopped at its size limit")

    def _plot_point(self, snap: Snapshot, shown: Shown | None) -> None:
        """A point of the plots from ``snap`` and the stats just computed of it (live only)."""
        if shown is not None and shown.live:
            self.plots.add(shown.branch, snap.step, snap.V.shape[0],
                           self._stats["face_quality_mean"], self._stats["dihedral_sq_mean"])

    def _update_plots(self, shown: Shown | None) -> None:
        info = self.controller.history_info()
        lineage = info.get("lineage") if info else None
        upto = None if shown is None or shown.live else shown.step
        x, nv, q, th = (a.astype(np.float32) for a in self.plots.arrays(lineage, upto))
        self.gui.plot_vertices.data = (x, nv)
        self.gui.plot_quality.data = (x, q, th)

    def _tab_status(self, tab: Tab, frame: Frame, snap: Snapshot, shown: Shown | None) -> str:
        line = status_line(snap)
        if shown is not None and not shown.live:
            line += f" · earlier state (branch #{shown.branch})"
        kb = len(frame.glb) / 1e3
        per_vertex = len(frame.glb) / max(frame.n_vertices, 1)
        fps = tab.fps
        rate = f"{fps:.1f} frames/s in this tab · " if fps > 0 else ""
        return (f"{line}  \n{rate}{kb:,.0f} kB/frame ({per_vertex:.0f} B/vertex before "
                "compression)")

    def _update_rates(self) -> None:
        text = f"{self.controller.steps_per_second:.1f} steps/s"
        st = self._stats
        if st:
            text += (f" · face quality {st['face_quality_mean']:.3f} · mean θ² "
                     f"{st['dihedral_sq_mean']:.3g} rad² · valence {st['valence_mean']:.2f}")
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
                title = ("Refused" if "refused" in text else
                         "Failed" if "failed" in text else
                         "Simulation problem" if level == "error" else "Note")
                c.add_notification(
                    title, text,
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
            self._reframe = True
            self._winding_time = -np.inf  # a new start: check its winding at once
            self._sync_params()
        elif ev.kind == "state":
            self._sync_panel()

    def _sync_play(self) -> None:
        playing = self.controller.playing
        self.gui.play.label = "Pause" if playing else "Play"
        self.gui.play.icon = "player-pause" if playing else "player-play"
        self.gui.step.disabled = playing

    @contextmanager
    def _programmatic(self) -> Iterator[None]:
        """Panel values set inside are the app following the engine, not a user's choice."""
        self._local.active = True
        try:
            yield
        finally:
            self._local.active = False

    def _by_user(self) -> bool:
        return not getattr(self._local, "active", False)

    def _sync_params(self) -> None:
        p = self.controller.params
        with self._programmatic():
            for name, slider in self.gui.params.items():
                value = float(getattr(p, name))
                if slider.value != value and not self._settle.waiting_for(("refused", name)):
                    slider.min = min(slider.min, value)
                    slider.max = max(slider.max, value)
                    slider.value = value
            if self.gui.sources.value != p.sources:
                self.gui.sources.value = p.sources
            if self.gui.method.value != p.method:
                self.gui.method.value = p.method
            self._show_method_sliders(p.method)
            mode = quality_of(p)
            if mode is not None and self.gui.quality.value != mode:
                self.gui.quality.value = mode
            if (float(self.gui.cad_thickness.value) != (p.shell_thickness or 0.0)
                    and not self._settle.waiting_for("shell thickness")):
                self.gui.cad_thickness.value = p.shell_thickness or 0.0

    def _show_method_sliders(self, method: str) -> None:
        """Show the sliders of the parameters ``method`` uses, hide the other method's."""
        for name, shown in method_slider_visibility(method).items():
            if self.gui.params[name].visible != shown:
                self.gui.params[name].visible = shown

    def _sync_panel(self) -> None:
        """The History folder, the Undo button and the stop-at count follow the engine."""
        self._panel_time = time.monotonic()
        c, g = self.controller, self.gui
        info = c.history_info()
        if not info:
            return
        label = info.get("undo")
        text = "Undo" if label is None else f"Undo {label}"
        if g.undo.label != text:
            g.undo.label = text
        if g.undo.disabled != (label is None):
            g.undo.disabled = label is None
        with self._programmatic():
            lo, hi = int(info["lo"]), int(info["hi"])
            top = max(hi, lo + 1)
            if g.history.min != lo or g.history.max != top:
                g.history.min, g.history.max = lo, top
            single = hi <= lo  # one state kept: nothing to slide to (the range is lo..lo+1)
            if g.history.disabled != single:
                g.history.disabled = single
            step = min(max(int(info["step"]), lo), top)
            if g.history.value != step:
                g.history.value = step
            options = tuple(text for _, text in info["branches"])
            if tuple(g.branch.options) != options:
                g.branch.options = options
            current = next((t for b, t in info["branches"] if b == info["branch"]), None)
            if current is not None and g.branch.value != current:
                g.branch.value = current
            if (int(g.max_vertices.value) != c.max_vertices
                    and not self._settle.waiting_for("stop at")):
                g.max_vertices.value = c.max_vertices
        g.history_info.content = self._history_text(info)

    def _history_text(self, info: dict[str, Any]) -> str:
        lo, hi = info["spacing"]
        spacing = "every step" if hi <= 1 else (
            f"every {lo} step{'s' if lo > 1 else ''}" if lo == hi else f"every {lo}–{hi} steps")
        text = (f"{info['states']:,} states kept ({spacing}) · {info['bytes'] / 1e6:,.0f} of "
                f"{info['budget'] / 1e6:,.0f} MB")
        shown = self._shown.shown
        if shown is not None and not shown.live:
            text += (f"  \n**showing step {shown.step:,} of branch #{shown.branch}**: Play, "
                     "Step or a pick grows on from it")
            current = self.controller.params
            diff = [f"{slider_label_of(k)} {_fmt(getattr(shown.params, k))} (now "
                    f"{_fmt(getattr(current, k))})" for k in type(current).names()
                    if getattr(shown.params, k) != getattr(current, k)]
            if diff:
                text += "  \ngrown with " + ", ".join(diff)
        return text

    # ------------------------------------------------------------------ callbacks
    def _wire(self) -> None:
        g, c = self.gui, self.controller

        @g.play.on_click
        def _(_ev) -> None:
            c.pause() if c.playing else c.play()

        g.step.on_click(lambda _ev: c.request_step())
        g.reset.on_click(lambda _ev: self._reset_from_panel())
        g.undo.on_click(lambda _ev: c.undo())
        g.clear_picks.on_click(lambda _ev: c.clear_picks())
        g.frame_camera.on_click(lambda _ev: self.frame_camera())
        g.box_pick.on_click(lambda ev: self._arm_box(ev.client, "pick"))
        g.box_unpick.on_click(lambda ev: self._arm_box(ev.client, "unpick"))

        @g.steps_per_frame.on_update
        def _(_ev) -> None:
            c.set_steps_per_frame(int(g.steps_per_frame.value))

        def chosen(_ev) -> None:
            if self._by_user():
                self._panel_chosen = True

        g.shape.on_update(chosen)
        g.seed.on_update(chosen)

        @g.max_vertices.on_update
        def _(ev) -> None:
            if self._by_user():
                value = g.max_vertices.value
                self._typed("stop at", ev, lambda: self._apply_max_vertices(value, ev))

        for name, slider in g.params.items():
            slider.on_update(self._param_callback(name, slider))

        @g.quality.on_update
        def _(ev) -> None:
            mode = str(g.quality.value)
            if self._by_user() and quality_of(c.params) != mode:
                self._guarded(lambda: c.set_params(undo_label="quality",
                                                   **quality_changes(mode)), ev)

        @g.sources.on_update
        def _(ev) -> None:
            if self._by_user() and c.params.sources != g.sources.value:
                self._guarded(lambda: c.set_param("sources", g.sources.value), ev)

        @g.method.on_update
        def _(ev) -> None:
            if self._by_user() and c.params.method != g.method.value:
                if not self._guarded(lambda: c.set_params(undo_label="method",
                                                          method=g.method.value), ev):
                    with self._programmatic():  # refused: the dropdown snaps back
                        g.method.value = c.params.method
            self._show_method_sliders(c.params.method)

        @g.history.on_update
        def _(_ev) -> None:
            if self._by_user():
                info = c.history_info()
                c.show_state(int(g.history.value), info.get("branch") if info else None)

        @g.branch.on_update
        def _(ev) -> None:
            m = re.match(r"#(\d+)", str(g.branch.value))
            if self._by_user() and m:
                self._guarded(lambda: c.select_branch(int(m.group(1))), ev)

        @g.history_mb.on_update
        def _(ev) -> None:
            if self._by_user():
                value = g.history_mb.value
                self._typed("memory", ev, lambda: self._apply_history_mb(value, ev))

        @g.colouring.on_update
        def _(_ev) -> None:
            self._colouring = g.colouring.value
            self._redraw.set()

        @g.view_fps.on_update
        def _(_ev) -> None:
            self.view_fps = float(min(max(g.view_fps.value, 1), MAX_FPS))

        @g.show_boundary.on_update
        def _(_ev) -> None:
            self.show_boundary = bool(g.show_boundary.value)
            self._redraw.set()

        @g.show_picked.on_update
        def _(_ev) -> None:
            self.show_picked = bool(g.show_picked.value)
            for tab in self.tabs:
                tab.view.show_picked = self.show_picked
            self._redraw.set()

        @g.scene.on_update
        def _(ev) -> None:
            if self._by_user() and g.scene.value != NO_SCENE:
                self._load_library_scene(str(g.scene.value), ev.client)
                with self._programmatic():  # ready to start the same scene again
                    g.scene.value = NO_SCENE

        @g.scene_upload.on_upload
        def _(ev) -> None:
            self._upload_scene(g.scene_upload.value.name, g.scene_upload.value.content,
                               ev.client)

        @g.upload.on_upload
        def _(ev) -> None:
            self._upload(g.upload.value.name, g.upload.value.content, ev.client)

        @g.downloads.on_click
        def _(ev) -> None:
            self._download(str(g.downloads.value), ev.client)

        @g.cad_thickness.on_update
        def _(ev) -> None:
            if self._by_user():
                value = g.cad_thickness.value
                self._typed("shell thickness", ev, lambda: self._apply_thickness(value, ev))

        @g.record.on_update
        def _(_ev) -> None:
            self._set_recording(bool(g.record.value))

        @g.download_recording.on_click
        def _(ev) -> None:
            self._download_recording(ev.client)

    def _typed(self, key: str, ev: Any, apply: Callable[[], None]) -> None:
        """A number box changed: apply it once the typing has settled (:data:`TYPING_SETTLE`)."""
        self._settle.later(key, apply)

    def settle_typing(self) -> None:
        """Apply the numbers typed into boxes now, without waiting for the typing to settle."""
        self._settle.flush()

    def _apply_max_vertices(self, typed: Any, ev: Any) -> None:
        g, c = self.gui, self.controller
        now = c.snapshot.n_vertices
        if c.playing and int(typed) <= now:
            # most likely a keystroke on its way to a larger number (a busy browser can hold
            # the next one back for a while): pausing now would stop the growth the user is
            # raising the limit for; Pause is the way to stop it
            self._show_message("info", f"stop at {int(typed):,} is not above the {now:,} "
                               "vertices the mesh has; growth goes on (Pause stops it)")
            return
        if not self._guarded(lambda: c.set_max_vertices(int(typed)), ev):
            with self._programmatic():  # refused: the box shows the limit in force
                g.max_vertices.value = c.max_vertices

    def _apply_history_mb(self, typed: Any, ev: Any) -> None:
        g, c = self.gui, self.controller
        if not self._guarded(lambda: c.set_history_bytes(int(float(typed) * 1e6)), ev):
            info = c.history_info()
            if info:
                with self._programmatic():
                    g.history_mb.value = round(info["budget"] / 1e6)

    def _apply_thickness(self, typed: Any, ev: Any) -> None:
        g, c = self.gui, self.controller
        value = float(typed) or None
        if c.params.shell_thickness != value:
            # a value too thick for the mesh is refused by the engine with a warning
            if not self._guarded(lambda: c.set_params(shell_thickness=value), ev):
                with self._programmatic():
                    g.cad_thickness.value = c.params.shell_thickness or 0.0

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
            current = float(getattr(self.controller.params, name))
            if not self._by_user() or current == value:
                return  # the panel catching up with the engine, not the user
            # the value before this burst of typing (or drag): the burst ends when the
            # typing settles
            before = self._burst.setdefault(name, current)
            self._settle.later(("burst", name), lambda: self._burst.pop(name, None))
            try:
                self.controller.set_params(undo_label=slider_label_of(name), **{name: value})
            except CabbageError as err:
                # maybe a keystroke on the way to a valid number ("0" of "0.45"): say so and
                # undo it only if nothing else was typed meanwhile
                text = str(err)
                self._settle.later(("refused", name), lambda: self._refused(
                    slider, name, value, text, ev, before))
                return
            self._settle.drop(("refused", name))  # a valid value: no refusal to report

        return callback

    def _refused(self, slider: Any, name: str, value: float, text: str, ev: Any,
                 before: float) -> None:
        """A typed value that stayed refused: put back the value from before the typing (the
        keystrokes on the way, "4" of "40", may have applied) and say so in the panel's
        words."""
        if float(slider.value) != value:
            return  # the user typed on
        label = slider_label_of(name)
        if float(getattr(self.controller.params, name)) != before:
            try:
                self.controller.set_params(undo_label=label, **{name: before})
            except CabbageError:
                before = float(getattr(self.controller.params, name))
        self._show_message("warning", f"{label} {value:g} refused: "
                           f"{_in_panel_words(text)}; kept {before:g}",
                           client=getattr(ev, "client", None))
        with self._programmatic():
            slider.value = before

    # ------------------------------------------------------------------ picking
    def _tab_of(self, client: Any) -> Tab | None:
        with self._tabs_lock:
            return self._tabs.get(getattr(client, "client_id", None))

    def _on_mesh_click(self, ev: Any) -> None:
        tab = self._tab_of(ev.client)
        if tab is not None:
            tab.settle(0.2)
        snap = (tab.snapshot if tab is not None else None) or self._shown.snapshot
        if snap is None:
            return
        origin, direction = np.asarray(ev.ray_origin), np.asarray(ev.ray_direction)
        vid = pick_vertex_id(snap, origin, direction)
        if vid is None:
            return
        radius = float(self.gui.brush.value)
        if radius <= 0:
            self.controller.toggle_pick(vid)
            return
        k = int(np.flatnonzero(snap.ids == vid)[0])
        BE = snap.boundary_edges
        E = BE if len(BE) else snap.F[:, :2]
        edge = float(np.linalg.norm(snap.V[E[:, 0]] - snap.V[E[:, 1]], axis=1).mean())
        idx = brush_vertices(snap.V, snap.F, k, radius * edge)
        on = not bool(snap.picked[k])
        if not on:
            idx = idx[snap.picked[idx]]
        self.controller.pick_ids(snap.ids[idx], on=on, label="brush pick" if on else
                                 "brush unpick")

    def _arm_box(self, client: Any, mode: str) -> None:
        """The next box this tab drags on the canvas picks (or unpicks); clicking the button
        again cancels."""
        tab = self._tab_of(client)
        if tab is None:
            return
        if tab.box is not None:
            self._disarm_box(tab)
            client.add_notification("Box selection", "cancelled", auto_close_seconds=3.0)
            return
        tab.box = mode
        scene = client.scene

        @scene.on_rect_select()
        def _(ev) -> None:
            self._on_box(ev, remove=tab.box == "unpick")

        if mode == "pick":
            @scene.on_rect_select(modifier="shift")
            def _(ev) -> None:
                self._on_box(ev, remove=True)

        # in this tab only (the message line is every tab's): until the box is drawn
        tab.box_note = client.add_notification(
            "Box selection", ("Drag a box over the mesh: its visible vertices become picked "
                              "sources (Shift-drag drops them)." if mode == "pick" else
                              "Drag a box over the mesh: its visible picked vertices are "
                              "dropped.") + " Press the button again to cancel.",
            with_close_button=False)

    def _disarm_box(self, tab: Tab) -> None:
        tab.box = None
        note, tab.box_note = tab.box_note, None
        if note is not None:
            with contextlib.suppress(Exception):  # the tab may have gone
                note.remove()
        tab.client.scene.remove_rect_select_callback("all")

    def _on_box(self, ev: Any, remove: bool) -> None:
        tab = self._tab_of(ev.client)
        if tab is None:
            return
        self._disarm_box(tab)
        tab.settle(0.2)
        snap = tab.snapshot or self._shown.snapshot
        if snap is None:
            return
        cam = ev.client.camera
        idx = box_select(snap.V, snap.F, Camera.of(cam), ev.screen_min, ev.screen_max,
                         image_height=int(cam.image_height or 720))
        idx, level, text = box_change(snap.picked, idx, remove)
        if len(idx):
            self.controller.pick_ids(snap.ids[idx], on=not remove,
                                     label="box unpick" if remove else "box pick")
        self._show_message(level, text, client=None if len(idx) else ev.client)

    # ------------------------------------------------------------------ runs and files
    def _reset_from_panel(self) -> None:
        """Reset: the shape and seed chosen in the panel, or the current run's own surface
        (a mesh file, upload or scene) when the panel's choice has not changed since."""
        c = self.controller
        shape, seed = choice = self._panel_choice()
        if choice == self._panel_start and not self._panel_chosen:
            c.reset()
        else:  # chosen since (after an upload: annulus, then disk again, is the disk)
            c.reset(Scene(shape=shape, shape_seed=seed, params=c.params))
        self._mark_panel_start()

    def _panel_choice(self) -> tuple[str, int | None]:
        """The shape and seed the panel shows (seed -1: the canonical shape, None)."""
        seed = int(self.gui.seed.value)
        return str(self.gui.shape.value), None if seed < 0 else seed

    def _mark_panel_start(self) -> None:
        """A run started: the panel's choice as it is now, none made since."""
        self._panel_start = self._panel_choice()
        self._panel_chosen = False

    def _start_scene(self, scene: Scene, label: str, sim: Any = None) -> None:
        self.controller.reset(scene, sim, label=label, limits=True)
        self._mark_panel_start()
        if not self.controller.playing:
            self.controller.play()

    def _load_library_scene(self, name: str, client: Any) -> None:
        path = self._library.get(name)
        try:
            if path is None:
                raise ParameterError(f"no shipped scene {name!r}")
            scene = Scene.load(path)
        except CabbageError as err:
            self._show_message("warning", f"scene refused: {err}", client=client)
            return
        self._start_scene(scene, path.name)

    def _upload_scene(self, name: str, content: bytes, client: Any) -> None:
        try:
            scene = read_uploaded_scene(name, content)
            sim = scene.build()  # refuse here, visibly, what the engine refuses
        except CabbageError as err:
            self._show_message("warning", f"scene upload refused: {err}", client=client)
            return
        except Exception as err:  # a mesh that breaks a reader
            self._show_message("warning", f"scene upload refused: {name!r} cannot be built "
                               f"({type(err).__name__}: {err})", client=client)
            return
        self._start_scene(scene, name, sim)

    def _upload(self, name: str, content: bytes, client: Any) -> None:
        # reading and remeshing a large file take a while
        try:
            with _busy_notice(client if len(content) > UPLOAD_NOTICE_BYTES else None,
                              "Reading the mesh", f"{name} ({len(content) / 1e6:,.1f} MB): "
                              "checking it, and remeshing it if it is finer than growth "
                              "starts from; this takes a while"):
                self._show_message("info", f"reading {name} ...", client=client)
                V, F, notes = load_uploaded_mesh(name, content)
                scene = Scene(shape=None, mesh_data=(V, F), params=self.controller.params)
                sim = scene.build()  # refuse here, visibly, what the engine refuses
        except CabbageError as err:
            self._show_message("warning", f"upload refused: {err}", client=client)
            return
        except Exception as err:  # a reader failing on a malformed file
            self._show_message("warning", f"upload refused: {name!r} is not a readable mesh "
                               f"({type(err).__name__})", client=client)
            return
        finally:
            release_freed_memory()  # a large file's reading and remeshing left pages behind
        self.controller.reset(scene, sim, label=name, note="; ".join(notes))
        self._mark_panel_start()

    def _download(self, kind: str, client: Any) -> None:
        tab = self._tab_of(client)
        if tab is not None:
            tab.settle(0.5)
        snap = (tab.snapshot if tab is not None else None) or self._shown.snapshot \
            or self.controller.snapshot
        shown = (tab.shown if tab is not None else None) or self._shown.shown
        stem = f"cabbage_step{snap.step}"
        try:
            if kind == "PLY":
                name, data = stem + ".ply", ply_bytes(snap, self.controller.params.shell_thickness)
            elif kind == "OBJ":
                name, data = stem + ".obj", obj_bytes(snap)
            elif kind == "GLB":
                name, data = stem + ".glb", glb_bytes(snap, self._colouring)
            elif kind == "TOML":
                branch = shown.branch if shown is not None else None
                name, data = stem + ".toml", self.scene_toml(snap, branch).encode()
            elif kind == "3DM":
                name, data = stem + ".3dm", self._cad(snap, client)
            elif kind == "PNG":
                cam = client.camera
                h, w = png_size(int(cam.image_height), int(cam.image_width))
                image = client.get_render(h, w, transport_format="png", timeout=30.0)
                name, data = stem + ".png", png_bytes(image)
            else:
                return
        except (CabbageError, TimeoutError) as err:
            self._show_message("warning", f"{kind} download failed: {_in_panel_words(str(err))}",
                               client=client)
            return
        except Exception as err:  # a worker that crashed, a browser that went away
            self._show_message("error", f"{kind} download failed: {type(err).__name__}: {err}",
                               client=client)
            return
        client.send_file_download(name, data, save_immediately=True)

    def _cad(self, snap: Snapshot, client: Any) -> bytes:
        """Build the CAD solid in a worker process (it holds the interpreter for seconds)."""
        thickness = float(self.gui.cad_thickness.value) or default_thickness(snap)
        with _busy_notice(client, "Building the CAD solid", f"{snap.n_vertices:,} vertices, "
                          f"thickness {thickness:.3g}; this takes a while"):
            if self._cad_pool is None:
                self._cad_pool = cad_worker_pool()
            return self._cad_pool.submit(cad_3dm_bytes, snap.V, snap.F, thickness,
                                         self.controller.params.shell_thickness).result(
                timeout=1800)

    def scene_toml(self, snap: Snapshot | None = None, branch: int | None = None) -> str:
        """The scene file that grows the state shown (or ``snap``'s step of ``branch``) again,
        with every change made along its branch."""
        if snap is None:
            snap = self._shown.snapshot or self.controller.snapshot
            shown = self._shown.shown
            branch = shown.branch if shown is not None else None
        return self.controller.scene_toml(snap.step, branch)

    def _set_recording(self, on: bool) -> None:
        if on and self._recorder is None:
            self._recorder = _Recorder()
            self.gui.download_recording.disabled = True
            if self._shown.frame is not None:
                self._recorder.add(self._shown.frame)
            self._show_message("info", "recording the growth; untick to stop")
        elif not on and self._recorder is not None:
            self.gui.download_recording.disabled = False
            self._show_message("info", "recording stopped; download it as a web page")

    def _download_recording(self, client: Any) -> None:
        rec = self._recorder
        if rec is None or self.gui.record.value:
            self._show_message("warning", "untick 'record growth' first", client=client)
            return
        self._recorder = None
        self.gui.download_recording.disabled = True
        try:
            html = rec.html()
        finally:
            rec.close()
        client.send_file_download("cabbage_growth.html", html.encode(), save_immediately=True)
