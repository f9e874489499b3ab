"""What the app does, without a browser: play, pause, step, reset, parameters, picking.

The :class:`Controller` owns the :class:`~cabbage.simulation.Simulation`.  Browser callbacks run
in viser's thread pool and must never wait for a step (one step of a 100k-vertex mesh takes
seconds), so every command only records what changed — a parameter into ``pending``, a pick,
a reset, a single step — and returns at once.  One simulation thread calls :meth:`advance`
in a loop: it applies the recorded commands, runs ``steps_per_frame`` steps when playing and
publishes the resulting snapshot, which the display thread picks up with
:meth:`wait_for_snapshot` (always the newest: a slow display skips frames, it never queues
them).

Parameter values are validated when they are set (so a refused value is reported to the user
who moved the slider, immediately) and applied before the next step.  A step that fails the
engine's guards has already been rolled back by the engine; the controller pauses, keeps the
last good snapshot on show and reports the engine's message.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from cabbage.app.picking import pick_vertex

from cabbage.errors import CabbageError, ParameterError, SimulationError
from cabbage.params import Params
from cabbage.scene import Scene
from cabbage.simulation import Simulation, Snapshot

__all__ = [
    "Controller",
    "Event",
    "check_max_vertices",
    "check_steps_per_frame",
    "pick_vertex_id",
    "reproducing_scene",
    "scene_label",
    "status_line",
]

#: Upper bound of the "stop at" vertex count (the shape module's limit).
MAX_VERTICES_LIMIT = 1_000_000


def scene_label(scene: Scene) -> str:
    """A short description of a run's start: ``disk``, ``annulus seed 3``, ``leaf.obj``."""
    if scene.mesh_data is not None:
        return "uploaded mesh"
    if scene.mesh is not None:
        return Path(scene.mesh).name
    shape = scene.shape or "disk"
    return shape if scene.shape_seed is None else f"{shape} seed {scene.shape_seed}"


@dataclasses.dataclass(frozen=True)
class Event:
    """Something the panel should reflect.

    ``kind`` is ``"message"`` (``level`` ``"info"``/``"warning"``/``"error"``, ``text``),
    ``"params"`` (parameters changed by something other than their slider: a reset to a scene,
    the source mode switched by a pick), ``"playing"`` or ``"reset"``.
    """

    kind: str
    text: str = ""
    level: str = "info"


def check_steps_per_frame(n: Any) -> int:
    """``n`` as a valid steps-per-frame count (1 to 1000); :class:`ParameterError` otherwise."""
    if isinstance(n, bool) or int(n) != n or not 1 <= n <= 1000:
        raise ParameterError(f"steps per frame must be a whole number in [1, 1000], got {n}")
    return int(n)


def check_max_vertices(n: Any) -> int:
    """``n`` as a valid stop-at vertex count (4 to 1,000,000); :class:`ParameterError` otherwise."""
    if isinstance(n, bool) or int(n) != n or not 4 <= n <= MAX_VERTICES_LIMIT:
        raise ParameterError(
            f"stop-at vertex count must be a whole number in [4, {MAX_VERTICES_LIMIT:,}], got {n}"
        )
    return int(n)


def pick_vertex_id(snapshot: Snapshot, origin: np.ndarray, direction: np.ndarray) -> int | None:
    """The persistent id of the vertex a click ray selects on ``snapshot``'s mesh.

    The nearest corner of the first triangle hit (:func:`cabbage.app.picking.pick_vertex`); a
    ray that just misses the silhouette takes the vertex nearest to it within half an edge length.

    Returns
    -------
    int or None
        The vertex id, ``None`` when the ray hits nothing.
    """
    if snapshot.n_faces == 0:
        return None
    BE = snapshot.boundary_edges
    E = BE if len(BE) else snapshot.F[:, :2]
    V = snapshot.V
    tolerance = 0.5 * float(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean())
    i = pick_vertex(V, snapshot.F, origin, direction, tolerance=tolerance)
    return None if i < 0 else int(snapshot.ids[i])


def status_line(snapshot: Snapshot) -> str:
    """The panel's status line: ``step 120 · 2,431 vertices · 48 sources · 1 picked``."""
    return (
        f"step {snapshot.step:,} · {snapshot.n_vertices:,} vertices · "
        f"{int(np.count_nonzero(snapshot.sources)):,} sources · "
        f"{int(np.count_nonzero(snapshot.picked)):,} picked"
    )


class Controller:
    """Commands from any thread, stepping on one.

    Parameters
    ----------
    scene : Scene, optional
        The initial run (default: the canonical disk at the paper's parameters).
    sim : Simulation, optional
        ``scene`` already built.
    steps_per_frame : int
        Steps between two published snapshots while playing.
    max_vertices : int
        Pause once the mesh has this many vertices.
    playing : bool
        Start growing at once.
    """

    def __init__(
        self,
        scene: Scene | None = None,
        sim: Simulation | None = None,
        steps_per_frame: int = 1,
        max_vertices: int = 30_000,
        playing: bool = True,
    ) -> None:
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._listeners: list[Callable[[Event], None]] = []
        self.scene = scene or Scene()
        self.sim = sim or self.scene.build()
        self._pending: dict[str, Any] = {}
        self._picks: deque[int] = deque()
        self._clear_picks = False
        self._reset_to: tuple[Scene, Simulation | None, str] | None = None
        #: what the current run started from, for messages
        self.label = scene_label(self.scene)
        self._single_steps = 0
        self._playing = bool(playing)
        self._steps_per_frame = 1
        self._max_vertices = 30_000
        self.set_steps_per_frame(steps_per_frame)
        self.set_max_vertices(max_vertices)
        self._snapshot = self.sim.snapshot()
        self._version = 1
        self._step_times: deque[tuple[float, int]] = deque(maxlen=64)
        self._closed = False

    # ------------------------------------------------------------------ listeners
    def subscribe(self, fn: Callable[[Event], None]) -> None:
        """Call ``fn(event)`` (from the thread that caused it) for every :class:`Event`."""
        self._listeners.append(fn)

    def _emit(self, event: Event) -> None:
        for fn in list(self._listeners):
            fn(event)

    def _message(self, level: str, text: str) -> None:
        self._emit(Event("message", text=text, level=level))

    # ------------------------------------------------------------------ reading state
    @property
    def params(self) -> Params:
        """Parameters in effect once the pending changes apply (what the sliders show)."""
        with self._lock:
            pending = dict(self._pending)
        return self.sim.params.replace(**pending) if pending else self.sim.params

    @property
    def playing(self) -> bool:
        """Whether the simulation steps on its own."""
        return self._playing

    @property
    def steps_per_frame(self) -> int:
        """Steps run between two published snapshots while playing."""
        return self._steps_per_frame

    @property
    def max_vertices(self) -> int:
        """The vertex count at which playing pauses."""
        return self._max_vertices

    @property
    def snapshot(self) -> Snapshot:
        """The newest published snapshot (what the browser shows or is about to)."""
        return self._snapshot

    @property
    def version(self) -> int:
        """Increases with every published snapshot."""
        return self._version

    @property
    def steps_per_second(self) -> float:
        """Steps per wall-clock second over the last few seconds (0 when idle)."""
        times = list(self._step_times)
        if len(times) < 2 or time.perf_counter() - times[-1][0] > 2.0:
            return 0.0
        (t0, s0), (t1, s1) = times[0], times[-1]
        return (s1 - s0) / (t1 - t0) if t1 > t0 else 0.0

    def status(self) -> str:
        """The status line of the newest snapshot."""
        return status_line(self._snapshot)

    # ------------------------------------------------------------------ commands
    def _wake(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def play(self) -> None:
        """Start stepping continuously."""
        if not self._playing:
            self._playing = True
            self._emit(Event("playing"))
        self._wake()

    def pause(self) -> None:
        """Stop stepping after the current step."""
        if self._playing:
            self._playing = False
            self._emit(Event("playing"))
        self._wake()

    def request_step(self) -> None:
        """Run exactly one step (when paused)."""
        with self._lock:
            self._single_steps += 1
        self._wake()

    def reset(
        self, scene: Scene | None = None, sim: Simulation | None = None, label: str = ""
    ) -> None:
        """Start over from ``scene``, or from the current run's scene.

        Parameters
        ----------
        scene : Scene, optional
            The new start; its parameters are used as they are.  Default: the current run's
            initial surface with the current parameters (no picks, no schedule).
        sim : Simulation, optional
            ``scene`` already built (an upload validated in the browser callback).
        label : str
            What to call the start in messages (an uploaded file's name).
        """
        if scene is None:
            scene = dataclasses.replace(self.scene, params=self.params, picked=[], schedule=[])
            label = label or self.label
        with self._lock:
            self._reset_to = (scene, sim, label or scene_label(scene))
        self._wake()

    def set_param(self, name: str, value: Any) -> Params:
        """Change one parameter; see :meth:`set_params`."""
        return self.set_params(**{name: value})

    def set_params(self, **changes: Any) -> Params:
        """Change parameters of the running simulation (applied before its next step).

        Returns
        -------
        Params
            The parameters as they will be.

        Raises
        ------
        ParameterError
            A value out of range or an unknown name; nothing changes.
        """
        with self._lock:
            merged = {**self._pending, **changes}
            new = self.sim.params.replace(**merged)  # validates (names, ranges, coupled limits)
            self._pending = merged
        self._wake()
        return new

    def set_steps_per_frame(self, n: int) -> None:
        """Steps per published frame while playing, 1 to 1000."""
        self._steps_per_frame = check_steps_per_frame(n)

    def set_max_vertices(self, n: int) -> None:
        """Pause once the mesh reaches ``n`` vertices (4 to 1,000,000)."""
        self._max_vertices = check_max_vertices(n)
        self._wake()

    def toggle_pick(self, vertex_id: int) -> None:
        """Toggle the vertex with persistent id ``vertex_id`` as a picked growth source."""
        with self._lock:
            self._picks.append(int(vertex_id))
        self._wake()

    def clear_picks(self) -> None:
        """Drop every picked source."""
        with self._lock:
            self._clear_picks = True
            self._picks.clear()
        self._wake()

    def pick_ray(
        self, origin: np.ndarray, direction: np.ndarray, snapshot: Snapshot | None = None
    ) -> int | None:
        """Toggle the vertex a click ray selects on the shown mesh.

        Parameters
        ----------
        origin, direction : (3,) arrays
            The click ray in world coordinates (the mesh is shown untransformed).
        snapshot : Snapshot, optional
            The mesh the user clicked on; defaults to the newest snapshot.

        Returns
        -------
        int or None
            The persistent id of the toggled vertex, ``None`` when the ray hit nothing.
        """
        vid = pick_vertex_id(snapshot or self._snapshot, origin, direction)
        if vid is not None:
            self.toggle_pick(vid)
        return vid

    @property
    def engine_params(self) -> Params:
        """The parameters the simulation itself holds (pending changes not yet applied)."""
        return self.sim.params

    def scene_toml(self, step: int) -> str:
        """The scene file (TOML) that grows the current run again up to ``step``."""
        return reproducing_scene(self.sim, step).to_toml()

    def close(self) -> None:
        """Make :meth:`wait_for_snapshot` and :meth:`wait_for_work` return at once."""
        self._closed = True
        self._wake()

    # ------------------------------------------------------------------ the simulation thread
    def wait_for_work(self, timeout: float) -> None:
        """Block until a command arrives, playing resumes, or ``timeout`` seconds pass."""
        with self._cond:
            if not self._has_work():
                self._cond.wait(timeout)

    def _has_work(self) -> bool:
        return bool(
            self._closed
            or self._pending
            or self._picks
            or self._clear_picks
            or self._reset_to is not None
            or self._single_steps
            or (self._playing and self.sim.n_vertices < self._max_vertices)
        )

    def advance(self) -> bool:
        """Apply the recorded commands and, when playing, run a frame's worth of steps.

        Called in a loop by the simulation thread (or directly by tests).

        Returns
        -------
        bool
            Whether a new snapshot was published.
        """
        with self._lock:
            reset_to, self._reset_to = self._reset_to, None
            pending, self._pending = self._pending, {}
            picks = list(self._picks)
            self._picks.clear()
            clear, self._clear_picks = self._clear_picks, False
            single, self._single_steps = self._single_steps, 0
        changed = False
        if reset_to is not None:
            changed |= self._do_reset(*reset_to)
        if pending:
            try:
                self.sim.set_params(**pending)
            except ParameterError as err:  # valid when set, refused against a new start
                self._message("warning", str(err))
                self._emit(Event("params"))
        if clear:
            self.sim.clear_picks()
            changed = True
        for vid in picks:
            changed |= self._do_pick(vid)
        n_steps = single
        if self._playing:
            if self.sim.n_vertices >= self._max_vertices:
                self._playing = False
                self._emit(Event("playing"))
                self._message(
                    "info",
                    f"paused at {self.sim.n_vertices:,} vertices (stop at "
                    f"{self._max_vertices:,}); raise 'stop at' to grow further",
                )
            else:
                n_steps = max(n_steps, self._steps_per_frame)
        for _ in range(n_steps):
            try:
                stats = self.sim.step()
            except SimulationError as err:
                self._playing = False
                self._emit(Event("playing"))
                self._message("error", f"{err} -- paused; the last good mesh stays on screen")
                changed = True
                break
            self._step_times.append((time.perf_counter(), stats.step))
            changed = True
            if self._playing and stats.n_vertices >= self._max_vertices:
                break
        if changed:
            self._publish()
        return changed

    def _publish(self) -> None:
        with self._cond:
            self._snapshot = self.sim.snapshot()
            self._version += 1
            self._cond.notify_all()

    def _do_reset(self, scene: Scene, sim: Simulation | None, label: str) -> bool:
        try:
            sim = sim or scene.build()
        except CabbageError as err:
            self._message("error", f"reset refused: {err}")
            return False
        self.sim = sim
        self.scene = scene
        self.label = label
        self._step_times.clear()
        self._emit(Event("reset"))
        self._emit(Event("params"))
        self._message("info", f"started from {label}")
        return True

    def _do_pick(self, vid: int) -> bool:
        sim = self.sim
        switch = sim.params.sources == "boundary" and vid not in sim.picked_ids
        if switch:  # first, so that the new source counts (and grows) at once
            sim.set_params(sources="both")
        try:
            sim.toggle_pick(vid)
        except ParameterError:
            if switch:
                sim.set_params(sources="boundary")
            self._message("warning", f"vertex {vid} no longer exists; click again")
            return False
        if switch:
            self._emit(Event("params"))
            self._message(
                "info", "growth sources switched to 'both' so that the picked vertex grows"
            )
        return True

    def wait_for_snapshot(self, newer_than: int, timeout: float) -> tuple[Snapshot, int] | None:
        """The newest snapshot once its version exceeds ``newer_than``.

        Returns
        -------
        (Snapshot, int) or None
            The snapshot and its version, or ``None`` after ``timeout`` seconds without one.
        """
        with self._cond:
            if self._version <= newer_than and not self._closed:
                self._cond.wait(timeout)
            if self._version <= newer_than:
                return None
            return self._snapshot, self._version


def reproducing_scene(sim: Simulation, step: int) -> Scene:
    """The scene that grows ``sim``'s run again up to ``step``: start, parameters, every
    parameter change and pick at the step it took effect, and ``max_steps = step``."""
    scene = sim.scene()
    scene.max_steps = int(step)
    scene.max_vertices = None
    return scene
