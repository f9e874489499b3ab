"""The simulation in its own process, behind the :class:`~cabbage.app.controller.Controller`
interface.

Parts of a step hold Python's global interpreter lock for a long time (the heat-method
factorisation takes about 1.5 s at 30k vertices and much more at 100k, and compiled kernels
hold it while they run).  In a thread that would freeze the web server — no slider, click or
frame gets through — for as long.  So the app runs a :class:`Controller` in a child process and
talks to it over a pipe:

* commands go down as ``("call", seq, method, args, kwargs)`` and are applied by the child's
  controller before its next step, in the order sent;
* the child sends up ``("event", Event, state)`` for every controller event and
  ``("snapshot", Snapshot, version, Shown, state)`` for the newest snapshot — at most two
  unacknowledged at a time, and the parent acknowledges a snapshot only when something reads
  it (the display thread, at its own frame rate), so a busy parent gets the latest snapshot,
  never a queue of old ones, no snapshot is pickled that nobody looks at, and the child never
  waits for it (a sender thread pickles and writes it while the next step runs);
* ``state`` carries what the panel shows: the engine's parameters, playing, steps per second,
  the label, the history and undo information and the sequence number of the last command
  applied.

:class:`EngineProcess` validates what it can locally (parameter ranges, counts) so that a
refused value is reported at once to the user who set it.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from cabbage.app.controller import (
    Controller,
    Event,
    Shown,
    check_history_bytes,
    check_max_vertices,
    check_steps_per_frame,
    pick_vertex_id,
    scene_label,
    status_line,
)

from cabbage.errors import CabbageError
from cabbage.params import Params
from cabbage.scene import Scene
from cabbage.simulation import Snapshot

__all__ = ["EngineProcess"]

#: Methods of the child's controller the parent may call.
_CALLS = frozenset({
    "play", "pause", "request_step", "reset", "set_params", "set_steps_per_frame",
    "set_max_vertices", "toggle_pick", "pick_ids", "clear_picks", "undo", "show_state",
    "select_branch", "set_history_bytes",
})
#: Requests that return a value.
_REQUESTS = frozenset({"scene_toml"})


def _state(ctrl: Controller, applied: int) -> dict[str, Any]:
    return {
        "params": ctrl.sim.params,
        "playing": ctrl.playing,
        "steps_per_second": ctrl.steps_per_second,
        "label": ctrl.label,
        "history": ctrl.history_info(),
        "applied": applied,
    }


class _Sender:
    """Writes messages to the pipe from a thread of the child, so that pickling a large
    snapshot and waiting for the parent to read it overlap the next step.  Messages go out in
    order; ``send`` only queues."""

    def __init__(self, conn) -> None:
        import queue

        self._conn = conn
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="cabbage-engine-tx", daemon=True)
        self._thread.start()

    def send(self, msg: tuple) -> None:
        if self.error is not None:
            raise BrokenPipeError(str(self.error))
        self._queue.put(msg)

    def _run(self) -> None:
        while True:
            msg = self._queue.get()
            if msg is None:
                return
            try:
                self._conn.send(msg)
            except (EOFError, OSError) as err:
                self.error = err
                return

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(10)


def _child_main(conn, scene: Scene, steps_per_frame: int, max_vertices: int,
                playing: bool, history_bytes: int) -> None:  # pragma: no cover - child process
    """The child process: a Controller stepping, fed by and reporting to ``conn``.

    Ctrl-C is left to the parent, which stops the child through the pipe; if the parent dies
    the pipe closes and the child ends too.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sender = _Sender(conn)
    try:
        _child_loop(conn, sender, scene, steps_per_frame, max_vertices, playing, history_bytes)
    except (EOFError, BrokenPipeError, ConnectionResetError):
        pass  # the parent went away
    finally:
        sender.close()
        conn.close()


def _child_loop(conn, sender: _Sender, scene: Scene, steps_per_frame: int, max_vertices: int,
                playing: bool, history_bytes: int) -> None:  # pragma: no cover - child process
    applied = 0
    try:
        ctrl = Controller(scene, steps_per_frame=steps_per_frame, max_vertices=max_vertices,
                          playing=playing, history_bytes=history_bytes)
    except CabbageError as err:
        sender.send(("fatal", f"cannot start: {err}"))
        return
    ctrl.subscribe(lambda ev: sender.send(("event", ev, _state(ctrl, applied))))
    credits = 2  # snapshots in flight: one being unpickled while the next is stepped
    sent = 0
    running = True
    while running:
        timeout = 0.0 if ctrl._has_work() or (credits and ctrl.version > sent) else 0.25
        reported = applied
        while running and conn.poll(timeout):
            timeout = 0.0
            msg = conn.recv()
            kind = msg[0]
            if kind == "ack":
                credits += 1
            elif kind == "stop":
                running = False
            elif kind == "call":
                _, seq, name, args, kwargs = msg
                try:
                    getattr(ctrl, name)(*args, **kwargs)
                except CabbageError as err:
                    ctrl._message("warning", str(err))
                applied = seq
            elif kind == "request":
                _, rid, name, args = msg
                try:
                    sender.send(("reply", rid, True, getattr(ctrl, name)(*args)))
                except CabbageError as err:
                    sender.send(("reply", rid, False, str(err)))
                except Exception as err:
                    sender.send(("reply", rid, False, f"{type(err).__name__}: {err}"))
        if not running:
            break
        try:
            ctrl.advance()  # handles the engine's SimulationError itself
        except Exception as err:  # a bug; keep the process (and the last good mesh) alive
            ctrl.pause()
            ctrl._message("error", f"simulation stopped: {type(err).__name__}: {err}")
        if credits and ctrl.version > sent:
            sender.send(("snapshot", ctrl.snapshot, ctrl.version, ctrl.shown,
                         _state(ctrl, applied)))
            sent = ctrl.version
            credits -= 1
        elif applied != reported:  # commands applied without a new snapshot (a slider moved)
            sender.send(("state", _state(ctrl, applied)))


class EngineProcess:
    """A :class:`Controller` in a child process, with the same commands and readings.

    Parameters
    ----------
    scene : Scene
        The initial run.
    steps_per_frame, max_vertices : int
    playing : bool
    start_timeout : float
        Seconds to wait for the child's first snapshot.
    """

    def __init__(self, scene: Scene, steps_per_frame: int = 1, max_vertices: int = 30_000,
                 playing: bool = True, start_timeout: float = 300.0,
                 history_bytes: int = 1_000_000_000) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._send_lock = threading.Lock()
        self._cond = threading.Condition()
        self._listeners: list[Callable[[Event], None]] = []
        self._seq = itertools.count(1)
        self._rid = itertools.count(1)
        self._replies: dict[int, tuple[bool, Any]] = {}
        self._pending: list[tuple[int, dict[str, Any]]] = []  # sent, not yet applied
        self._snapshot: Snapshot | None = None
        self._shown: Shown | None = None
        self._version = 0
        self._unread = 0  # snapshots received and not yet read (their credit not returned)
        self._closed = False
        self.label = scene_label(scene)
        self._state: dict[str, Any] = {"params": scene.params, "playing": playing,
                                       "steps_per_second": 0.0, "label": self.label,
                                       "history": {}, "applied": 0}
        self._steps_per_frame = check_steps_per_frame(steps_per_frame)
        self._max_vertices = check_max_vertices(max_vertices)
        self._fatal: str | None = None
        self._proc = ctx.Process(
            target=_child_main, name="cabbage-engine", daemon=True,
            args=(child, scene, self._steps_per_frame, self._max_vertices, bool(playing),
                  check_history_bytes(history_bytes)),
        )
        self._proc.start()
        child.close()
        self._receiver = threading.Thread(target=self._receive, name="cabbage-engine-rx",
                                          daemon=True)
        self._receiver.start()
        deadline = time.monotonic() + start_timeout
        with self._cond:
            while (self._snapshot is None and self._fatal is None and not self._closed
                   and self._proc.is_alive() and time.monotonic() < deadline):
                self._cond.wait(0.5)
        if self._snapshot is None and self._fatal is None and not self._proc.is_alive():
            self._fatal = (
                f"the simulation process exited (code {self._proc.exitcode}) before its first "
                "step; a script that starts the app must do so under "
                "`if __name__ == '__main__':`"
            )
        if self._fatal is not None:
            self.close()
            raise CabbageError(self._fatal)
        if self._snapshot is None:
            self.close()
            raise CabbageError(f"the simulation process did not start within {start_timeout} s")

    # ------------------------------------------------------------------ plumbing
    def _send(self, msg: tuple) -> None:
        with self._send_lock:
            if not self._closed:
                self._conn.send(msg)

    def _call(self, name: str, *args: Any, **kwargs: Any) -> int:
        assert name in _CALLS
        seq = next(self._seq)
        self._send(("call", seq, name, args, kwargs))
        return seq

    def _request(self, name: str, *args: Any, timeout: float = 60.0) -> Any:
        assert name in _REQUESTS
        rid = next(self._rid)
        self._send(("request", rid, name, args))
        with self._cond:
            if not self._cond.wait_for(lambda: rid in self._replies or self._closed, timeout):
                raise CabbageError(f"the simulation did not answer {name} within {timeout} s")
            if rid not in self._replies:
                raise CabbageError("the simulation process has stopped")
            ok, value = self._replies.pop(rid)
        if not ok:
            raise CabbageError(value)
        return value

    def _update_state(self, state: dict[str, Any]) -> None:
        self._state = state
        self.label = state["label"]
        self._pending = [(seq, ch) for seq, ch in self._pending if seq > state["applied"]]
        limit = state["history"].get("max_vertices")
        if limit is not None:
            self._max_vertices = limit

    def _receive(self) -> None:
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                break
            kind = msg[0]
            if kind == "snapshot":
                _, snap, version, shown, state = msg
                with self._cond:
                    self._update_state(state)
                    self._snapshot, self._shown, self._version = snap, shown, version
                    self._unread += 1
                    self._cond.notify_all()
            elif kind == "state":
                with self._cond:
                    self._update_state(msg[1])
                self._emit(Event("state"))
            elif kind == "event":
                _, ev, state = msg
                with self._cond:
                    self._update_state(state)
                self._emit(ev)
            elif kind == "reply":
                _, rid, ok, value = msg
                with self._cond:
                    self._replies[rid] = (ok, value)
                    self._cond.notify_all()
            elif kind == "fatal":
                with self._cond:
                    self._fatal = msg[1]
                    self._cond.notify_all()
        with self._cond:
            was_closed = self._closed
            self._closed = True
            self._cond.notify_all()
        if not was_closed:
            self._emit(Event("message", text="the simulation process stopped", level="error"))

    # ------------------------------------------------------------------ listeners
    def subscribe(self, fn: Callable[[Event], None]) -> None:
        """Call ``fn(event)`` (from the receiving thread) for every :class:`Event`."""
        self._listeners.append(fn)

    def _emit(self, event: Event) -> None:
        for fn in list(self._listeners):
            fn(event)

    # ------------------------------------------------------------------ readings
    @property
    def engine_params(self) -> Params:
        """The parameters the simulation holds, as it last reported them."""
        return self._state["params"]

    @property
    def params(self) -> Params:
        """The engine's parameters with the changes sent but not yet applied."""
        p = self._state["params"]
        merged: dict[str, Any] = {}
        for _, changes in list(self._pending):
            merged.update(changes)
        return p.replace(**merged) if merged else p

    @property
    def playing(self) -> bool:
        """Whether the simulation steps on its own."""
        return bool(self._state["playing"])

    @property
    def steps_per_frame(self) -> int:
        """Steps run between two published snapshots while playing."""
        return self._steps_per_frame

    @property
    def max_vertices(self) -> int:
        """The vertex count at which playing pauses."""
        return self._max_vertices

    def _read(self) -> None:
        """Return the credits of the snapshots received so far: the child may send more."""
        with self._cond:
            n, self._unread = self._unread, 0
        for _ in range(n):
            try:
                self._send(("ack",))
            except (BrokenPipeError, OSError):
                return

    @property
    def snapshot(self) -> Snapshot:
        """The newest snapshot received."""
        assert self._snapshot is not None
        self._read()
        return self._snapshot

    @property
    def shown(self) -> Shown:
        """Which state :attr:`snapshot` is (see :class:`~cabbage.app.controller.Shown`)."""
        assert self._shown is not None
        return self._shown

    @property
    def version(self) -> int:
        """Increases with every snapshot received."""
        return self._version

    def latest(self) -> tuple[Snapshot, int, Shown]:
        """The newest snapshot, its version and which state it is, read together."""
        self._read()
        with self._cond:
            assert self._snapshot is not None and self._shown is not None
            return self._snapshot, self._version, self._shown

    @property
    def undo_label(self) -> str | None:
        """What Undo would revert (None: nothing)."""
        return self._state["history"].get("undo")

    def history_info(self) -> dict[str, Any]:
        """The history information as the child last reported it."""
        return self._state["history"]

    @property
    def steps_per_second(self) -> float:
        """The engine's step rate as it last reported it (0 while paused)."""
        return float(self._state["steps_per_second"]) if self.playing else 0.0

    def status(self) -> str:
        """The status line of the newest snapshot."""
        return status_line(self.snapshot)

    @property
    def alive(self) -> bool:
        """Whether the child process is running."""
        return self._proc.is_alive() and not self._closed

    # ------------------------------------------------------------------ commands
    def play(self) -> None:
        """Start stepping continuously."""
        self._state = {**self._state, "playing": True}
        self._call("play")

    def pause(self) -> None:
        """Stop stepping after the current step."""
        self._state = {**self._state, "playing": False}
        self._call("pause")

    def request_step(self) -> None:
        """Run exactly one step."""
        self._call("request_step")

    def reset(self, scene: Scene | None = None, sim: Any = None, label: str = "",
              limits: bool = False, note: str = "") -> None:
        """Start over (see :meth:`Controller.reset`; a prebuilt ``sim`` is not sent)."""
        self._call("reset", scene, None, label, limits, note)

    def set_param(self, name: str, value: Any) -> Params:
        """Change one parameter; see :meth:`set_params`."""
        return self.set_params(**{name: value})

    def set_params(self, undo_label: str | None = None, **changes: Any) -> Params:
        """Validate here (raising :class:`~cabbage.errors.ParameterError` at once), then send."""
        new = self.params.replace(**changes)
        with self._cond:
            seq = self._call("set_params", undo_label, **changes)
            self._pending.append((seq, dict(changes)))
        return new

    def set_steps_per_frame(self, n: int) -> None:
        """Steps per published frame while playing, 1 to 1000."""
        self._steps_per_frame = check_steps_per_frame(n)
        self._call("set_steps_per_frame", self._steps_per_frame)

    def set_max_vertices(self, n: int) -> None:
        """Pause once the mesh reaches ``n`` vertices."""
        self._max_vertices = check_max_vertices(n)
        self._call("set_max_vertices", self._max_vertices)

    def toggle_pick(self, vertex_id: int) -> None:
        """Toggle the vertex with persistent id ``vertex_id`` as a picked source."""
        self._call("toggle_pick", int(vertex_id))

    def pick_ids(self, vertex_ids: Any, on: bool = True, label: str = "") -> None:
        """Pick (``on``) or unpick many vertices at once (one undo entry)."""
        self._call("pick_ids", [int(i) for i in vertex_ids], bool(on), label)

    def clear_picks(self) -> None:
        """Drop every picked source."""
        self._call("clear_picks")

    def undo(self) -> None:
        """Revert the newest change to the settings or the picks."""
        self._call("undo")

    def show_state(self, step: int, branch: int | None = None) -> None:
        """Put the kept state nearest to ``step`` on show (see :meth:`Controller.show_state`)."""
        self._call("show_state", int(step), branch)

    def select_branch(self, branch: int) -> None:
        """Show the newest state of history branch ``branch``."""
        self._call("select_branch", int(branch))

    def set_history_bytes(self, n: int) -> None:
        """Set the history's memory budget in bytes."""
        self._call("set_history_bytes", check_history_bytes(n))

    def pick_ray(self, origin: np.ndarray, direction: np.ndarray,
                 snapshot: Snapshot | None = None) -> int | None:
        """Toggle the vertex a click ray selects (see :meth:`Controller.pick_ray`)."""
        vid = pick_vertex_id(snapshot or self.snapshot, origin, direction)
        if vid is not None:
            self.toggle_pick(vid)
        return vid

    def scene_toml(self, step: int, branch: int | None = None) -> str:
        """The scene file (TOML) that grows the state at ``step`` of ``branch`` again."""
        return self._request("scene_toml", int(step), branch)

    def wait_for_snapshot(self, newer_than: int, timeout: float) -> tuple[Snapshot, int] | None:
        """The newest snapshot once its version exceeds ``newer_than`` (None on timeout)."""
        with self._cond:
            if self._version <= newer_than and not self._closed:
                self._cond.wait(timeout)
            if self._version <= newer_than or self._snapshot is None:
                return None
            got = self._snapshot, self._version
        self._read()
        return got

    def close(self, timeout: float = 10.0) -> None:
        """Stop the child process (waits up to ``timeout`` seconds for its current step)."""
        if not self._closed:
            try:
                self._send(("stop",))
            except (BrokenPipeError, OSError):
                pass
        self._closed = True
        self._proc.join(timeout)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5)
        with self._cond:
            self._cond.notify_all()
        self._conn.close()
