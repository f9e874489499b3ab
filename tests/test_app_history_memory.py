"""The history's memory on a long run: what the kept states really hold stays within the budget,
and what dropping them frees is handed back to the system."""

from __future__ import annotations

import dataclasses

import numpy as np
from cabbage.app import controller as controller_module
from cabbage.app.controller import Controller
from cabbage.app.history import History, release_freed_memory

from cabbage.scene import Scene


def _root(a: np.ndarray) -> np.ndarray:
    """The array that owns ``a``'s buffer (a view keeps all of it alive)."""
    while isinstance(a.base, np.ndarray):
        a = a.base
    return a


def _held_bytes(h: History) -> int:
    """Bytes of the distinct buffers the kept checkpoints reach, found by walking their fields
    (not through :meth:`Checkpoint.shared_arrays` or ``nbytes``, which History relies on)."""
    buffers: dict[int, int] = {}
    for b in h.branches.values():
        for cp in b.states.values():
            for value in vars(cp).values():
                items = value if isinstance(value, tuple) else (value,)
                for a in items:
                    if isinstance(a, np.ndarray):
                        r = _root(a)
                        buffers[id(r)] = r.nbytes
    return sum(buffers.values())


@dataclasses.dataclass(frozen=True, eq=False)
class _Fake:
    step: int
    nbytes: int
    shared: tuple = ()

    def shared_arrays(self):
        return self.shared


def test_freed_bytes_count_dropped_states_and_shared_arrays_once():
    h = History(budget_bytes=10**9)
    b = h.new_run("disk")
    dist = np.zeros(1000)
    for step in range(4):
        h.add(b, _Fake(step, 100, (dist,)))
    assert h.freed_bytes == 0
    h.budget_bytes = 250 + dist.nbytes  # two of the four states fit
    assert h.freed_bytes == 200  # the array is still kept by the others
    h.budget_bytes = 0  # only the newest stays, with the array
    assert h.freed_bytes == 300 and h.nbytes == 100 + dist.nbytes
    h.add(b, _Fake(3, 50))  # the newest replaced by one without it: the array goes too
    assert h.freed_bytes == 400 + dist.nbytes and h.nbytes == 50
    assert isinstance(release_freed_memory(), bool)


def test_a_long_branching_run_holds_no_more_than_its_budget_and_releases_what_it_drops(
        monkeypatch):
    releases = []
    monkeypatch.setattr(controller_module, "RELEASE_BYTES", 1_000_000)
    monkeypatch.setattr(controller_module, "release_freed_memory",
                        lambda: releases.append(1) or True)
    budget = 10_000_000  # the smallest the app accepts: about 40 states of 3,000 vertices
    c = Controller(Scene(shape="disk"), max_vertices=3_000, playing=True, history_bytes=budget)
    h = c.history

    def run() -> None:
        while c.playing:
            c.advance()
            held = _held_bytes(h)
            assert held == h.nbytes <= budget  # no view of a bigger array, nothing uncounted
            assert h.freed_bytes < 1_000_000  # released as soon as 1 MB was dropped

    run()
    first_tip = c.sim.step_count
    for k in range(6):  # rewind into the middle of the shown lineage and grow a branch
        steps = h.steps(c.branch)
        c.show_state(steps[len(steps) * (k + 2) // 10], c.branch)
        c.advance()
        c.play()
        run()
    assert len(h.branches) == 7 and h.dropped > 100
    assert len(releases) >= 5
    assert c.sim.n_vertices >= 3_000 and first_tip > 50
