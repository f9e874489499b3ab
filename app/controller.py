"""What the app does, without a browser: play, pause, step, reset, parameters, picking,
history and undo.

The :class:`Controller` owns the :class:`~cabbage.simulation.Simulation`.  Browser callbacks run
in viser's thread pool and must never wait for a step (one step of a 100k-vertex mesh takes
seconds), so every command only records what changed — a parameter into ``pending``, a pick,
a reset, a single step, a history position, an undo — and returns at once.  One simulation
thread calls :meth:`advance` in a loop: it applies the recorded commands, runs
``steps_per_frame`` steps when playing and publishes the resulting snapshot, which the display
thread picks up with :meth:`wait_for_snapshot` (always the newest: a slow display skips frames,
it never queues them).

Parameter values are validated when they are set (so a refused value is reported to the user
who moved the slider, immediately) and applied before the next step.  A step that fails the
engine's guards has already been rolled back by the engine; the controller pauses, keeps the
last good snapshot on show and reports the engine's message.

**History.**  After every step (and after a pick changes the newest state) the controller
keeps a :class:`~cabbage.simulation.Checkpoint` in a :class:`~cabbage.app.history.History`.
:meth:`show_state` puts a kept state on show (and pauses); the simulation itself stays where it
was until something changes the shown state -- Play, Step or a pick.  Then the controller
*checks it out*: the simulation is restored to that state and the current settings (the
sliders) are applied to it as a change at that step.  If the state was the last of its branch,
that branch grows on; otherwise a new branch starts there and the states after it stay in their
old branch, which the branch list still offers.

The kept states take at most the History's budget; what dropping them frees is handed back
to the system every :data:`~cabbage.app.history.RELEASE_BYTES` (64 MB), so the process holds
the budget, the live simulation and its libraries, and at most about that much freed heap.

**Undo.**  Every change the user makes to the settings or the picks is pushed on an undo stack
(a slider dragged through many values is one change); :meth:`undo` reverts the newest one.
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
from cabbage.app.history import (
    DEFAULT_BUDGET_BYTES,
    RELEASE_BYTES,
    History,
    release_freed_memory,
)
from cabbage.app.picking import pick_vertex

from cabbage.errors import CabbageError, ParameterError, SimulationError
from cabbage.mesh.check import CLOSED_NOTE
from cabbage.params import Params
from cabbage.scene import Scene
from cabbage.simulation import (
    FIRST_REFINEMENT,
    STALL_STEPS,
    Simulation,
    Snapshot,
    StallWatch,
)

__all__ = [
    "Change",
    "Controller",
    "Event",
    "Shown",
    "check_history_bytes",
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


@dataclasses.dataclass(frozen=True)
class Shown:
    """Which state the published snapshot is.

    ``branch`` is the history branch whose lineage it is on, ``live`` whether it is the
    simulation's current state (False: an earlier kept state on show), ``params`` the
    parameters that grew it and ``time`` when it was published (``time.monotonic()``).
    """

    branch: int
    step: int
    live: bool
    params: Params
    time: float


@dataclasses.dataclass
class Change:
    """One entry of the undo stack: what to put back.

    ``params`` are the parameter values before the change, ``toggled`` the vertex ids whose
    pick it flipped; ``label`` says what it was (for the Undo button).
    """

    label: str
    params: dict[str, Any]
    toggled: tuple[int, ...] = ()
    time: float = 0.0


def _param_label(names: Any) -> str:
    names = sorted(names)
    if len(names) > 2:
        return f"{len(names)} settings"
    return " and ".join(n.replace("_", " ") for n in names)


def check_steps_per_frame(n: Any) -> int:
    """``n`` as a valid steps-per-frame count (1 to 1000); :class:`ParameterError` otherwise."""
    if isinstance(n, bool) or int(n) != n or not 1 <= n <= 1000:
        raise ParameterError(f"steps per frame must be a whole number in [1, 1000], got {n}")
    return int(n)


def check_history_bytes(n: Any) -> int:
    """``n`` as a valid history budget in bytes (at least 10 MB); :class:`ParameterError`
    otherwise."""
    if isinstance(n, bool) or int(n) != n or n < 10_000_000:
        raise ParameterError(f"history memory must be at least 10 MB, got {n / 1e6:g} MB")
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


def _what_to_do(sim: Simulation) -> str:
    """What the panel offers where ``sim.nothing_grows()`` (appended to its reason)."""
    if sim.mesh.nf == 1:  # no pick helps a single triangle; the reason says what does
        return ""
    if sim.picked_ids:  # picks that the source mode leaves out: the mode is the fix
        return " (the 'sources' dropdown), then press Play"
    return ": click or Box pick the vertices it should grow from, then press Play"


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
    history_bytes : int
        Memory budget of the kept states (default 1 GB).
    """

    #: a slider dragged through several values within this many seconds is one undo entry
    UNDO_MERGE_SECONDS = 1.5

    def __init__(
        self,
        scene: Scene | None = None,
        sim: Simulation | None = None,
        steps_per_frame: int = 1,
        max_vertices: int = 30_000,
        playing: bool = True,
        history_bytes: int = DEFAULT_BUDGET_BYTES,
    ) -> None:
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._listeners: list[Callable[[Event], None]] = []
        self.scene = scene or Scene()
        self.sim = sim or self.scene.build()
        self._pending: dict[str, Any] = {}
        self._picks: deque[tuple[str, Any, bool, str]] = deque()
        self._reset_to: tuple[Scene, Simulation | None, str, bool, str] | None = None
        #: what the current run started from, for messages
        self.label = scene_label(self.scene)
        self._single_steps = 0
        self._undo_requests = 0
        self._view_request: tuple[int | None, int] | None = None
        self._budget_request: int | None = None
        self._playing = bool(playing)
        self._steps_per_frame = 1
        self._max_vertices = 30_000
        self._max_steps: int | None = None
        self.set_steps_per_frame(steps_per_frame)
        self.set_max_vertices(max_vertices)
        self.undo_stack: list[Change] = []
        self.history = History(check_history_bytes(history_bytes))
        self.branch = self.history.new_run(self.label)
        self.history.add(self.branch, self.sim.checkpoint())
        self._view: tuple[int, int] | None = None  # an earlier state on show
        self._version = 1
        self._snapshot = self.sim.snapshot()
        self._shown = self._shown_now()
        self._dirty = False
        self._info = self._make_info()
        self._info_time = time.monotonic()
        self._step_times: deque[tuple[float, int]] = deque(maxlen=64)
        #: the largest vertex count of the run as it grows on, and its step (a stall check)
        self._growth = StallWatch(self.sim.n_vertices, self.sim.step_count)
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

    def _nothing_grows(self) -> str | None:
        """Why Play would grow nothing from the state on show, with what to do, or None."""
        if self._view is not None:
            return None  # an earlier state: its picks come back with it
        with self._lock:
            if self._picks or self._pending.get("sources") or self._reset_to is not None:
                return None  # picks, a source mode or a new start on their way
        why = self.sim.nothing_grows()
        return None if why is None else why + _what_to_do(self.sim)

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
    def shown(self) -> Shown:
        """Which state :attr:`snapshot` is (live or an earlier kept one, its branch)."""
        return self._shown

    @property
    def version(self) -> int:
        """Increases with every published snapshot."""
        return self._version

    def latest(self) -> tuple[Snapshot, int, Shown]:
        """The newest snapshot, its version and which state it is, read together."""
        with self._cond:
            return self._snapshot, self._version, self._shown

    @property
    def steps_per_second(self) -> float:
        """Steps per wall-clock second over the last few seconds (0 when idle)."""
        times = list(self._step_times)
        if len(times) < 2 or time.perf_counter() - times[-1][0] > 2.0:
            return 0.0
        (t0, s0), (t1, s1) = times[0], times[-1]
        return (s1 - s0) / (t1 - t0) if t1 > t0 else 0.0

    @property
    def undo_label(self) -> str | None:
        """What :meth:`undo` would revert, or None when there is nothing to undo."""
        with self._lock:
            if len(self.undo_stack) <= self._undo_requests:
                return None
            return self.undo_stack[-1 - self._undo_requests].label

    def history_info(self) -> dict[str, Any]:
        """What the History panel shows: the lineage on show, its span and spacing, every
        branch, the memory used and allowed (as of the last :meth:`advance`)."""
        return self._info

    def _make_info(self) -> dict[str, Any]:
        h = self.history
        bid = self._shown.branch
        lo, hi = h.span(bid)
        return {
            "branch": bid,
            "live_branch": self.branch,
            "step": self._shown.step,
            "live": self._shown.live,
            "lo": lo if lo is not None else 0,
            "hi": hi if hi is not None else 0,
            "branches": [(b, h.describe(b)) for b in sorted(h.branches)],
            "states": h.n_states,
            "bytes": h.nbytes,
            "budget": h.budget_bytes,
            "spacing": h.spacing(bid),
            "lineage": list(h.lineage(bid)),
            "undo": self.undo_label,
            "max_vertices": self._max_vertices,
        }

    def status(self) -> str:
        """The status line of the newest snapshot."""
        return status_line(self._snapshot)

    # ------------------------------------------------------------------ commands
    def _wake(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def play(self) -> None:
        """Start stepping continuously (from the state on show); refused with a message when
        nothing can grow (:meth:`Simulation.nothing_grows`)."""
        why = self._nothing_grows()
        if why is not None:
            self._message("warning", why)
            return
        if not self._playing:  # says so, so that an old "paused at ..." does not stay up
            with self._lock:
                fresh = self._reset_to is not None or self._shown.step == 0
            if not fresh:  # a new run's start says "started from ..." itself
                self._message("info", f"growing on from step {self._shown.step:,}")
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
        self, scene: Scene | None = None, sim: Simulation | None = None, label: str = "",
        limits: bool = False, note: str = "",
    ) -> None:
        """Start a new run from ``scene``, or from the current run's scene.

        Parameters
        ----------
        scene : Scene, optional
            The new start; its parameters and schedule are used as they are.  Default: the
            current run's initial surface with the current parameters (no picks, no schedule).
        sim : Simulation, optional
            ``scene`` already built (an upload validated in the browser callback).
        label : str
            What to call the start in messages (an uploaded file's name).
        limits : bool
            Take the scene's ``max_vertices`` as the new stop-at count and pause at its
            ``max_steps`` (scenes chosen from the library or uploaded).
        note : str
            Said after "started from ..." in the same message (what preparing an upload
            changed), so that nothing overwrites it.
        """
        if scene is None:
            scene = dataclasses.replace(self.scene, params=self.params, picked=[], schedule=[])
            label = label or self.label
        with self._lock:
            self._reset_to = (scene, sim, label or scene_label(scene), bool(limits), note)
        self._wake()

    def set_param(self, name: str, value: Any) -> Params:
        """Change one parameter; see :meth:`set_params`."""
        return self.set_params(**{name: value})

    def set_params(self, undo_label: str | None = None, **changes: Any) -> Params:
        """Change parameters of the running simulation (applied before its next step).

        The change goes on the undo stack (as ``undo_label``, default: the names changed);
        repeated changes of the same parameters within :attr:`UNDO_MERGE_SECONDS` are one
        entry, so dragging a slider is undone in one click.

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
            before = self.sim.params.replace(**self._pending) if self._pending else self.sim.params
            new = self.sim.params.replace(**merged)  # validates (names, ranges, coupled limits)
            self._pending = merged
            self._record_change(undo_label or _param_label(changes),
                                {k: getattr(before, k) for k in changes})
        self._wake()
        return new

    def _record_change(self, label: str, old: dict[str, Any]) -> None:
        now = time.monotonic()
        top = self.undo_stack[-1] if self.undo_stack else None
        if (top is not None and not top.toggled and set(top.params) == set(old)
                and now - top.time < self.UNDO_MERGE_SECONDS and not self._undo_requests):
            top.time = now  # the same slider still moving: keep the value from before it
            return
        self.undo_stack.append(Change(label, old, (), now))
        del self.undo_stack[:-200]

    def set_steps_per_frame(self, n: int) -> None:
        """Steps per published frame while playing, 1 to 1000."""
        self._steps_per_frame = check_steps_per_frame(n)

    def set_max_vertices(self, n: int) -> None:
        """Pause once the mesh reaches ``n`` vertices (4 to 1,000,000)."""
        self._max_vertices = check_max_vertices(n)
        self._dirty = True
        self._wake()

    def toggle_pick(self, vertex_id: int) -> None:
        """Toggle the vertex with persistent id ``vertex_id`` as a picked growth source."""
        with self._lock:
            self._picks.append(("toggle", int(vertex_id), True, "pick"))
        self._wake()

    def pick_ids(self, vertex_ids: Any, on: bool = True, label: str = "") -> None:
        """Pick (``on``) or unpick many vertices at once: one undo entry, one event."""
        ids = tuple(int(i) for i in vertex_ids)
        if ids:
            with self._lock:
                self._picks.append(("set", ids, bool(on), label or ("pick" if on else "unpick")))
            self._wake()

    def clear_picks(self) -> None:
        """Drop every picked source."""
        with self._lock:
            self._picks.append(("clear", None, False, "clear picks"))
        self._wake()

    def undo(self) -> None:
        """Revert the newest change to the settings or the picks."""
        with self._lock:
            self._undo_requests += 1
        self._wake()

    def show_state(self, step: int, branch: int | None = None) -> None:
        """Put the kept state nearest to ``step`` on show (pausing).

        ``branch`` selects whose lineage (default: the one on show); the newest state of the
        growing branch is the live simulation itself.
        """
        with self._lock:
            self._view_request = (branch, int(step))
        self._wake()

    def select_branch(self, branch: int) -> None:
        """Show the newest state of history branch ``branch``."""
        if branch not in self.history.branches:
            raise ParameterError(f"no history branch #{branch}")
        tip = self.history.span(branch)[1]
        self.show_state(0 if tip is None else tip, branch)

    def set_history_bytes(self, n: int) -> None:
        """Set the history's memory budget (bytes); states beyond it are dropped at once."""
        with self._lock:
            self._budget_request = check_history_bytes(n)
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

    def scene_toml(self, step: int, branch: int | None = None) -> str:
        """The scene file (TOML) that grows the state at ``step`` of ``branch``'s lineage
        again (default: the lineage on show), with every change made along it."""
        bid = self._shown.branch if branch is None else int(branch)
        try:
            cp = self.history.get(bid, int(step))
        except KeyError:  # the branch was dropped meanwhile
            cp = None
        if cp is None:
            if bid == self.branch and step == self.sim.step_count:
                return reproducing_scene(self.sim, step, self._max_vertices).to_toml()
            raise CabbageError(f"step {step} of branch #{bid} is no longer kept")
        return reproducing_scene(Simulation.from_checkpoint(cp), step,
                                 self._max_vertices).to_toml()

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
            or self._reset_to is not None
            or self._single_steps
            or self._undo_requests
            or self._view_request is not None
            or self._budget_request is not None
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
            single, self._single_steps = self._single_steps, 0
            undo, self._undo_requests = self._undo_requests, 0
            view, self._view_request = self._view_request, None
            budget, self._budget_request = self._budget_request, None
        changed = False
        # the panel needs a refresh without a new snapshot: any command could change the undo
        # stack, the limits or the history
        state = bool(reset_to or pending or picks or single or undo or view or budget)
        if reset_to is not None:
            changed |= self._do_reset(*reset_to)
        if budget is not None:
            self.history.budget_bytes = budget
            state = True
        if view is not None:
            changed |= self._do_view(*view)
        if pending:
            try:
                self.sim.set_params(**pending)
            except ParameterError as err:  # valid when set, refused against a new start
                self._message("warning", str(err))
                self._emit(Event("params"))
        for _ in range(undo):
            changed |= self._do_undo()
            state = True
        picked = False
        for kind, arg, on, label in picks:
            picked |= self._do_pick(kind, arg, on, label)
        changed |= picked
        n_steps = single
        if self._playing:
            if self.sim.n_vertices >= self._max_vertices and self._view is None:
                self._stop(f"paused at {self.sim.n_vertices:,} vertices (stop at "
                           f"{self._max_vertices:,}); raise 'stop at' to grow further")
            else:
                n_steps = max(n_steps, self._steps_per_frame)
        if n_steps and self._view is not None:
            changed |= self._checkout()
        stepped = 0
        params_before = self.sim.params
        for _ in range(n_steps):
            if self._max_steps is not None and self.sim.step_count >= self._max_steps:
                self._max_steps = None
                self._stop(f"paused at step {self.sim.step_count:,}, the scene's max_steps; "
                           "press Play to grow on")
                break
            try:
                stats = self.sim.step()
            except SimulationError as err:
                self._playing = False
                self._emit(Event("playing"))
                self._message("error", f"{err} -- paused; the last good mesh stays on screen")
                changed = True
                break
            self.history.add(self.branch, self.sim.checkpoint())
            stepped += 1
            self._step_times.append((time.perf_counter(), stats.step))
            changed = True
            if self._playing and stats.n_vertices >= self._max_vertices:
                break
            if self._growth.stalled(stats) and self._playing and \
                    not self.sim.events_scheduled():
                peak, at = self._growth.peak
                self._growth = StallWatch(stats.n_vertices, stats.step)
                self._stop(f"paused: growth has stalled: the vertex count has not passed "
                           f"{peak:,} (step {at:,}) in {STALL_STEPS} steps, so 'stop at' "
                           f"{self._max_vertices:,} will not be reached: change a setting, "
                           "or Reset")
                break
            if self._playing and not stats.n_sources:
                why = self._nothing_grows()
                if why is not None:  # the last source went (unpicked, or a mode changed)
                    self._stop(f"paused: {why}")
                    break
        if picked and not stepped:  # the newest state changed without a step: keep it
            self.history.add(self.branch, self.sim.checkpoint())
        if stepped and self.sim.params != params_before:
            self._emit(Event("params"))  # a scheduled change: the sliders follow it
        if changed:
            self._publish()
        self._release_memory()
        now = time.monotonic()
        state |= self._dirty
        self._dirty = False
        if state or (changed and now - self._info_time > 0.2) or (
                changed and not self._playing):
            self._info = self._make_info()
            self._info_time = now
            self._emit(Event("state"))
        return changed

    def _release_memory(self) -> None:
        """Hand the memory of dropped states back to the system once :data:`RELEASE_BYTES`
        have been freed, so that the process holds the budget plus at most about that much
        of freed heap (see :mod:`cabbage.app.history`)."""
        if self.history.freed_bytes >= RELEASE_BYTES:
            self.history.freed_bytes = 0
            release_freed_memory()

    def _stop(self, text: str) -> None:
        self._dirty = True
        self._playing = False
        self._emit(Event("playing"))
        self._message("info", text)

    def _shown_now(self) -> Shown:
        if self._view is not None:
            bid, step = self._view
            cp = self.history.get(bid, step)
            return Shown(bid, step, False, cp.params, time.monotonic())
        return Shown(self.branch, self.sim.step_count, True, self.sim.params, time.monotonic())

    def _publish(self) -> None:
        if self._view is not None:
            snap = self.history.get(*self._view).snapshot()
        else:
            snap = self.sim.snapshot()
        with self._cond:
            self._snapshot = snap
            self._shown = self._shown_now()
            self._version += 1
            self._cond.notify_all()

    def _do_view(self, branch: int | None, step: int) -> bool:
        h = self.history
        bid = self._shown.branch if branch is None else branch
        if bid not in h.branches:
            self._message("warning", f"no history branch #{bid}")
            return False
        shown = self._shown
        s = h.toward(bid, step, shown.step if shown is not None and shown.branch == bid
                     else None)
        if s is None:
            return False
        owner = h.owner(bid, s)
        live = owner == self.branch and s == self.sim.step_count
        new_view = None if live else (bid, s)
        if new_view == self._view and (live or self._shown.branch == bid):
            return False
        if self._playing:
            self._playing = False
            self._emit(Event("playing"))
        self._view = new_view
        h.show(bid, s)
        if shown is None or shown.branch != bid:  # the last run's message no longer applies
            self._message("info", f"showing branch {h.describe(bid)}, at step {s:,}")
        return True

    def _checkout(self) -> bool:
        """Make the state on show the simulation's: restore it, apply the current settings,
        and grow on its branch (its last state) or a new branch (an earlier one)."""
        assert self._view is not None
        h = self.history
        bid, step = self._view
        self._growth = StallWatch(0, -1)  # another state: its own growth from here
        owner = h.owner(bid, step)
        cp = h.get(bid, step)
        current = self.sim.params
        if step == h.branches[owner].tip:
            new_branch, note = owner, f"growing on branch #{owner} from step {step:,}"
        else:
            new_branch = h.fork(owner, step)
            note = (f"growing on from step {step:,} as branch #{new_branch}; the later states "
                    f"stay in branch #{owner} (History → branch)")
        self.sim.restore(cp)
        diff = {k: getattr(current, k) for k in Params.names()
                if getattr(current, k) != getattr(cp.params, k)}
        if diff:
            self.sim.set_params(**diff)  # the current settings, recorded at this step
        self.branch = new_branch
        if isinstance(cp.origin, Scene):
            self.scene = cp.origin
        self.label = h.branches[owner].label
        self._view = None
        h.show(None)
        self._step_times.clear()
        self._message("info", note)
        return True

    def _do_reset(self, scene: Scene, sim: Simulation | None, label: str, limits: bool,
                  note: str = "") -> bool:
        try:
            sim = sim or scene.build()
        except CabbageError as err:
            self._message("error", f"reset refused: {err}")
            return False
        old_picks = self.sim.picked_ids
        # an uploaded start took a remesh to make: keep it, unless the new run starts from it
        old_mesh = self.scene.mesh_data
        remade = old_mesh is None or scene.mesh_data is old_mesh
        self.sim = sim
        self.scene = scene
        self._growth = StallWatch(sim.n_vertices, sim.step_count)
        self.label = label
        self._view = None
        if not old_picks and remade:  # an ungrown start replaced: no "steps 0–0" left behind
            self.history.discard_ungrown(self.branch)
        self.branch = self.history.new_run(label)
        self.history.show(None)
        self.history.add(self.branch, sim.checkpoint())
        self.undo_stack.clear()
        self._max_steps = None
        if limits:
            if scene.max_vertices is not None:
                self._max_vertices = check_max_vertices(scene.max_vertices)
            self._max_steps = scene.max_steps
        self._step_times.clear()
        self._emit(Event("reset"))
        self._emit(Event("params"))
        why = sim.nothing_grows()
        if why is not None:  # said in full below
            note = "; ".join(part for part in note.split("; ") if part != CLOSED_NOTE)
        text = f"started from {label}" + (f"; {note}" if note else "")
        if FIRST_REFINEMENT * sim.n_vertices > self._max_vertices:
            text += (f"; the first steps refine a start about sevenfold, so {sim.n_vertices:,} "
                     f"vertices may pass 'stop at' {self._max_vertices:,} before it pauses")
        if why is not None:
            if self._playing:
                self._playing = False
                self._emit(Event("playing"))
            self._message("warning", f"{text}; {why}{_what_to_do(sim)}")
        else:
            self._message("info", text)
        return True

    def _do_pick(self, kind: str, arg: Any, on: bool, label: str) -> bool:
        if self._view is not None:
            self._checkout()  # a pick on an earlier state grows from there
        sim = self.sim
        mode = sim.params.sources
        try:
            if kind == "clear":
                ids = sorted(sim.picked_ids)
                sim.set_picked(ids, on=False)
                changed = ids
            else:
                if kind == "toggle":
                    on = arg not in sim.picked_ids
                    ids = [arg]
                    label = "pick" if on else "unpick"
                else:
                    ids = list(arg)
                if on and mode == "boundary":  # first, so that the new source grows at once
                    sim.set_params(sources="both")
                changed = sim.set_picked(ids, on=on)
        except ParameterError:
            if sim.params.sources != mode:
                sim.set_params(sources=mode)
            missing = arg if kind == "toggle" else "of the selection"
            self._message("warning", f"vertex {missing} no longer exists; click again")
            return False
        if not changed:
            if sim.params.sources != mode:
                sim.set_params(sources=mode)
            return False
        old = {"sources": mode} if sim.params.sources != mode else {}
        with self._lock:
            self.undo_stack.append(Change(
                label if len(changed) == 1 or kind != "set" else f"{label} ({len(changed)})",
                old, tuple(changed), time.monotonic()))
        if old:
            self._emit(Event("params"))
            n = len(changed)
            what = "the picked vertex grows" if n == 1 else f"the {n:,} picked vertices grow"
            self._message("info", f"growth sources switched to 'both' so that {what}")
        return True

    def _do_undo(self) -> bool:
        with self._lock:
            if not self.undo_stack:
                change = None
            else:
                change = self.undo_stack.pop()
        if change is None:
            self._message("info", "nothing to undo")
            return False
        published = False
        if change.toggled:
            if self._view is not None:
                self._checkout()
            sim = self.sim
            picked = sim.picked_ids
            alive = set(sim.snapshot().ids.tolist())
            present = [i for i in change.toggled if i in alive]
            try:
                sim.set_picked([i for i in present if i in picked], on=False)
                sim.set_picked([i for i in present if i not in picked], on=True)
            except ParameterError:
                self._message("warning", "some of those vertices no longer exist")
            self.history.add(self.branch, sim.checkpoint())
            published = True
        if change.params:
            try:
                self.sim.set_params(**change.params)
            except ParameterError as err:
                self._message("warning", f"undo refused: {err}")
            self._emit(Event("params"))
        self._message("info", f"undid: {change.label}")
        return published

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


def reproducing_scene(sim: Simulation, step: int, stop_at: int | None = None) -> Scene:
    """The scene that grows ``sim``'s run again up to ``step``: start, parameters, every
    parameter change and pick at the step it took effect, and ``max_steps = step``.

    ``stop_at``: the app's *stop at* count, written as ``max_vertices`` (at least the state's
    own count; none for a start already at it), so that the scene uploaded again sets *stop
    at* back instead of keeping whatever it was then (which paused a 30,000-vertex form at
    6,000)."""
    scene = sim.scene()
    scene.max_steps = int(step)
    # at least the state's count; but at step 0 a stop-at it has reached already would stop
    # the regrowth at its start (grow refuses that): then max_steps alone says where to stop
    scene.max_vertices = (None if stop_at is None or (step == 0 and stop_at <= sim.n_vertices)
                          else max(int(stop_at), sim.n_vertices))
    return scene
