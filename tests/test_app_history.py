"""The app's history: branches, lineages and thinning to a memory budget."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from cabbage.app.history import History


@dataclasses.dataclass(frozen=True, eq=False)
class FakeCheckpoint:
    """What History reads of a checkpoint: its step, its own bytes and its shared arrays."""

    step: int
    nbytes: int
    shared: tuple = ()

    def shared_arrays(self):
        return self.shared


def _recount(h: History) -> int:
    """The bytes of the kept states, counted independently of History's bookkeeping."""
    own = sum(cp.nbytes for b in h.branches.values() for cp in b.states.values())
    shared = {id(a): a.nbytes for b in h.branches.values() for cp in b.states.values()
              for a in cp.shared_arrays()}
    return own + sum(shared.values())


def test_every_step_is_kept_until_the_budget_then_the_spacing_coarsens_evenly():
    h = History(budget_bytes=100_000)
    b = h.new_run("disk")
    for step in range(60):
        h.add(b, FakeCheckpoint(step, 1000))
    assert h.steps(b) == list(range(60))  # 60 kB: all of them
    for step in range(60, 2000):
        h.add(b, FakeCheckpoint(step, 1000 + step))  # states grow with the mesh
        assert h.nbytes == _recount(h) <= h.budget_bytes
    steps = h.steps(b)
    assert steps[0] == 0 and steps[-1] == 1999  # the start and the newest state stay
    gaps = np.diff(steps)[:-3]  # the newest few states are still finely spaced
    assert gaps.max() <= 2.5 * np.median(gaps)  # even over the whole run, not only recent steps
    assert 25 < len(steps) < 100 and h.dropped == 2000 - len(steps)


def test_shared_arrays_are_counted_once_and_freed_with_their_last_state():
    h = History(budget_bytes=10**9)
    b = h.new_run("disk")
    dist = np.zeros(1000)  # 8 kB, shared by three states
    for step in range(3):
        h.add(b, FakeCheckpoint(step, 100, (dist,)))
    assert h.nbytes == 300 + dist.nbytes == _recount(h)
    h.add(b, FakeCheckpoint(2, 50))  # the state at step 2 replaced, without the array
    assert h.nbytes == 250 + dist.nbytes
    h.budget_bytes = 0  # nothing fits: only the newest state stays
    assert h.steps(b) == [2] and h.nbytes == 50 == _recount(h)


def test_branches_lineages_and_nearest_steps():
    h = History()
    a = h.new_run("disk")
    for step in range(0, 101, 10):
        h.add(a, FakeCheckpoint(step, 1))
    b = h.fork(a, 40)
    for step in range(41, 61):
        h.add(b, FakeCheckpoint(step, 1))
    assert h.steps(b) == [0, 10, 20, 30, 40, *range(41, 61)]
    assert h.span(b) == (0, 60) and h.span(a) == (0, 100)
    assert h.owner(b, 40) == a and h.owner(b, 45) == b and h.owner(b, 50) == b
    assert h.owner(b, 70) is None and h.get(b, 70) is None
    assert h.get(a, 50).step == 50 and h.get(b, 50) is not h.get(a, 50)
    assert h.nearest(b, 37) == 40 and h.nearest(b, 1000) == 60 and h.nearest(a, 55) == 60
    c = h.fork(b, 50)  # a branch of a branch
    h.add(c, FakeCheckpoint(50, 1))  # edited at the fork step itself (a pick)
    h.add(c, FakeCheckpoint(51, 1))
    assert h.owner(c, 50) == c and h.owner(c, 49) == b and h.owner(c, 30) == a
    assert h.steps(c) == [0, 10, 20, 30, 40, *range(41, 52)]
    assert "from #" in h.describe(c) and "disk" in h.describe(a)
    with pytest.raises(KeyError):
        h.fork(a, 55)  # not a kept state


def test_fork_points_and_the_shown_state_survive_thinning():
    h = History(budget_bytes=10**9)
    a = h.new_run("disk")
    for step in range(200):
        h.add(a, FakeCheckpoint(step, 10))
    b = h.fork(a, 77)
    h.add(b, FakeCheckpoint(78, 10))
    h.show(a, 133)
    h.budget_bytes = 200  # 20 states
    steps = h.steps(a)
    assert {0, 77, 133, 199} <= set(steps) and h.nbytes <= 200
    assert h.steps(b)[-2:] == [77, 78]
    h.show(None)
    h.budget_bytes = 150
    assert 133 not in h.steps(a) or len(h.steps(a)) <= 15


def test_over_budget_with_only_protected_states_drops_other_branches_first():
    h = History(budget_bytes=10**9)
    a = h.new_run("disk")
    h.add(a, FakeCheckpoint(0, 100))
    h.add(a, FakeCheckpoint(1, 100))
    other = h.new_run("annulus")  # an older run the user has left
    h.add(other, FakeCheckpoint(0, 100))
    h.add(other, FakeCheckpoint(1, 100))
    current = h.new_run("kale.toml")
    h.add(current, FakeCheckpoint(0, 100))
    h.add(current, FakeCheckpoint(1, 100))
    h.show(current, 1)
    h.budget_bytes = 250
    assert current in h.branches and h.steps(current) == [0, 1]
    assert a not in h.branches and other not in h.branches
    assert h.nbytes == 200 == _recount(h)
