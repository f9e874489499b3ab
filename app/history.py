"""The kept states of every run: a tree of branches under one memory budget.

Every step the app keeps a :class:`~cabbage.simulation.Checkpoint` of the simulation.  The
states form **branches**: a run (the start of the app, a Reset, a scene or an upload) opens a
root branch; playing on from an earlier state opens a branch whose parent is the branch that
state belongs to, at that step (the *fork step*).  The branch that was growing before keeps its
later states: it stays selectable and can be grown on from its own last state.

A branch's **lineage** is what the history slider runs over: its ancestors' states up to each
fork step, then its own states.

**Memory.**  :attr:`History.budget_bytes` (1 GB by default) bounds the bytes of all kept states
(each checkpoint's own arrays, plus the arrays checkpoints of a run share -- geodesic
distances, the initial mesh -- counted once).  While the run is small every step is kept; once
the budget is reached, each new state makes room by dropping the kept state whose neighbours
in its branch are closest together in steps, so the spacing stays even over the whole run and
coarsens as the mesh grows.  Never dropped while anything else can go: the first and last state
of every branch, the states branches grew from, and the state on show.  If those alone exceed
the budget, whole branches off the shown lineage go first (oldest first), then the shown
lineage's oldest states; the newest state always stays.

The memory a dropped state frees goes back to the C allocator, which (glibc's) keeps it in the
process's heap between the kept states instead of returning it to the system; a run that keeps
dropping states at the budget then holds about 70-150 MB of freed heap more than the budget
(measured at 1 GB and 30,000 vertices).
:attr:`History.freed_bytes` counts what has been freed since the caller last released it, and
:func:`release_freed_memory` hands the free pages back (the controller does so every
:data:`RELEASE_BYTES` freed).
"""

from __future__ import annotations

import bisect
import ctypes
import dataclasses
import heapq
import itertools
from collections.abc import Callable, Iterator

from cabbage.simulation import Checkpoint

__all__ = ["Branch", "History", "DEFAULT_BUDGET_BYTES", "RELEASE_BYTES",
           "release_freed_memory"]

#: Default memory budget of the kept states.
DEFAULT_BUDGET_BYTES = 1_000_000_000
#: Bytes of dropped states after which their memory is handed back to the system.
RELEASE_BYTES = 64_000_000


def _load_malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim``, or None on other C libraries and systems."""
    try:
        fn = ctypes.CDLL(None).malloc_trim  # the C library the process already uses
    except (OSError, AttributeError, TypeError):
        return None
    fn.argtypes = [ctypes.c_size_t]
    fn.restype = ctypes.c_int
    return fn


_malloc_trim = _load_malloc_trim()


def release_freed_memory() -> bool:
    """Return the C heap's free pages to the system (glibc ``malloc_trim(0)``).

    Freed numpy buffers stay resident in glibc's heap until the same sizes are allocated
    again; trimming gives their whole pages back (a few milliseconds for a 1 GB heap).

    Returns
    -------
    bool
        Whether the allocator could be asked (False where it is not glibc).
    """
    if _malloc_trim is None:
        return False
    _malloc_trim(0)
    return True


@dataclasses.dataclass
class Branch:
    """One line of kept states.

    Attributes
    ----------
    id : int
    parent : int or None
        The branch it grew from (None: the first branch of a run).
    fork_step : int or None
        The parent's step it grew from.
    run : int
        The id of its run's first branch.
    label : str
        What the run started from (``disk``, ``kale.toml``, ...).
    steps : list of int
        Steps of its own kept states, ascending.
    states : dict
        Step -> :class:`~cabbage.simulation.Checkpoint`.
    """

    id: int
    parent: int | None
    fork_step: int | None
    run: int
    label: str
    steps: list[int] = dataclasses.field(default_factory=list)
    states: dict[int, Checkpoint] = dataclasses.field(default_factory=dict)

    @property
    def tip(self) -> int | None:
        """The step of its last own state (None while it has none)."""
        return self.steps[-1] if self.steps else None


class History:
    """Kept states in branches, thinned to a memory budget (see the module docstring).

    Parameters
    ----------
    budget_bytes : int
        Upper bound of the memory the kept states take.
    """

    def __init__(self, budget_bytes: int = DEFAULT_BUDGET_BYTES) -> None:
        self.branches: dict[int, Branch] = {}
        self._ids = itertools.count(1)
        self._bytes = 0
        self._shared: dict[int, list] = {}  # id(array) -> [array, references]
        self._heap: list[tuple[int, int, int, int, int]] = []
        self._seq = itertools.count()
        self._shown: tuple[int, int] | None = None
        self.dropped = 0  # states dropped so far, for the panel
        #: bytes of states (and shared arrays) forgotten since the caller last set it to 0
        self.freed_bytes = 0
        self.budget_bytes = int(budget_bytes)

    # ------------------------------------------------------------------ budget
    @property
    def budget_bytes(self) -> int:
        """The memory budget; lowering it drops states at once."""
        return self._budget

    @budget_bytes.setter
    def budget_bytes(self, value: int) -> None:
        self._budget = max(int(value), 0)
        self._thin()

    @property
    def nbytes(self) -> int:
        """Bytes the kept states take (shared arrays counted once)."""
        return self._bytes

    @property
    def n_states(self) -> int:
        """Number of kept states over all branches."""
        return sum(len(b.steps) for b in self.branches.values())

    # ------------------------------------------------------------------ branches
    def new_run(self, label: str) -> int:
        """Open the first branch of a new run; returns its id."""
        bid = next(self._ids)
        self.branches[bid] = Branch(bid, None, None, bid, label)
        return bid

    def discard_ungrown(self, bid: int) -> bool:
        """Remove run ``bid`` when it never grew: a run's first branch holding only its start,
        with no branch from it.  Returns whether it was removed.

        A new start replacing such a run (Reset pressed twice, scenes tried one after another)
        would otherwise leave a branch of one state ("steps 0–0") behind each time; the start
        itself is made again by choosing it again.
        """
        b = self.branches.get(bid)
        if (b is None or b.parent is not None or len(b.steps) > 1
                or any(c.parent == bid for c in self.branches.values())):
            return False
        self._remove_branch(bid, counted=False)
        if self._shown is not None and self._shown[0] == bid:
            self._shown = None
        return True

    def fork(self, parent: int, step: int) -> int:
        """Open a branch growing from ``parent``'s lineage at ``step``; returns its id."""
        owner = self.owner(parent, step)
        if owner is None:
            raise KeyError(f"no kept state at step {step} on branch {parent}")
        p = self.branches[owner]
        bid = next(self._ids)
        self.branches[bid] = Branch(bid, owner, step, p.run, p.label)
        return bid

    def describe(self, bid: int) -> str:
        """A one-line label for the branch dropdown."""
        b = self.branches[bid]
        lo, hi = self.span(bid)
        where = f"steps {lo}–{hi}" if lo is not None else "no states yet"
        if b.parent is None:
            return f"#{bid} {b.label}, {where}"
        return f"#{bid} from #{b.parent} at step {b.fork_step}, {where}"

    # ------------------------------------------------------------------ states
    def add(self, bid: int, checkpoint: Checkpoint) -> None:
        """Keep ``checkpoint`` as branch ``bid``'s state at its step (replacing one there),
        then thin to the budget."""
        b = self.branches[bid]
        step = checkpoint.step
        if step in b.states:
            self._forget(b.states[step])
        else:
            if b.steps and step < b.steps[-1]:
                raise ValueError(f"branch {bid} is at step {b.steps[-1]}; cannot add {step}")
            b.steps.append(step)
        b.states[step] = checkpoint
        self._remember(checkpoint)
        if len(b.steps) >= 3:
            self._push(b, len(b.steps) - 2)  # the old last state is interior now
        self._thin()

    def get(self, bid: int, step: int) -> Checkpoint | None:
        """The kept state at exactly ``step`` on ``bid``'s lineage, or None."""
        owner = self.owner(bid, step)
        return None if owner is None else self.branches[owner].states[step]

    def owner(self, bid: int, step: int) -> int | None:
        """The branch whose own state is the lineage's state at ``step`` (None: not kept)."""
        while True:
            b = self.branches[bid]
            if step in b.states:
                return bid
            if b.parent is None or step > b.fork_step:
                return None
            bid = b.parent

    def lineage(self, bid: int) -> Iterator[tuple[int, int | None]]:
        """``(branch, upper step)`` from ``bid`` up to its run's first branch: the states a
        lineage takes from each branch are its own ones up to the upper step (None: all)."""
        limit: int | None = None
        while True:
            b = self.branches[bid]
            yield bid, limit
            if b.parent is None:
                return
            limit = b.fork_step if limit is None else min(limit, b.fork_step)
            bid = b.parent

    def steps(self, bid: int) -> list[int]:
        """Every kept step on ``bid``'s lineage, ascending."""
        out: set[int] = set()
        for b, limit in self.lineage(bid):
            own = self.branches[b].steps
            out.update(own if limit is None else own[: bisect.bisect_right(own, limit)])
        return sorted(out)

    def span(self, bid: int) -> tuple[int | None, int | None]:
        """First and last kept step on ``bid``'s lineage (None, None when there is none)."""
        lo = hi = None
        for b, limit in self.lineage(bid):
            own = self.branches[b].steps
            if limit is not None:
                own = own[: bisect.bisect_right(own, limit)]
            if own:
                lo = own[0] if lo is None else min(lo, own[0])
                hi = own[-1] if hi is None else max(hi, own[-1])
        return lo, hi

    def nearest(self, bid: int, step: int) -> int | None:
        """The kept step on ``bid``'s lineage nearest to ``step`` (the later one on a tie)."""
        best: int | None = None
        for b, limit in self.lineage(bid):
            own = self.branches[b].steps
            end = len(own) if limit is None else bisect.bisect_right(own, limit)
            i = bisect.bisect_left(own, step, 0, end)
            for j in (i - 1, i):
                if 0 <= j < end:
                    s = own[j]
                    if best is None or abs(s - step) < abs(best - step) or (
                            abs(s - step) == abs(best - step) and s > best):
                        best = s
        return best

    def toward(self, bid: int, step: int, start: int | None) -> int | None:
        """The kept step nearest to ``step``; but when that is ``start`` (the step on show)
        and ``step`` is not, the next kept step past ``start`` in ``step``'s direction.

        A slider moved one notch (an arrow key) from a state on show asks for a step between
        kept ones, whose nearest is the state on show again: this moves it on instead.
        """
        best = self.nearest(bid, step)
        if best is None or start is None or best != start or step == start:
            return best
        kept = self.steps(bid)
        if step > start:
            i = bisect.bisect_right(kept, start)
        else:
            i = bisect.bisect_left(kept, start) - 1
        return kept[i] if 0 <= i < len(kept) else best

    def spacing(self, bid: int) -> tuple[int, int]:
        """Smallest and largest step gap between kept states on ``bid``'s lineage."""
        s = self.steps(bid)
        if len(s) < 2:
            return (1, 1)
        gaps = [b - a for a, b in itertools.pairwise(s)]
        return min(gaps), max(gaps)

    def show(self, bid: int | None, step: int | None = None) -> None:
        """Protect the state on show (None: none is shown)."""
        old, self._shown = self._shown, (None if bid is None else (self.owner(bid, step), step))
        if old is not None and old != self._shown and old[0] in self.branches:
            b = self.branches[old[0]]
            if old[1] in b.states:
                i = b.steps.index(old[1])
                if 0 < i < len(b.steps) - 1:
                    self._push(b, i)
        self._thin()

    # ------------------------------------------------------------------ memory
    def _remember(self, cp: Checkpoint) -> None:
        self._bytes += cp.nbytes
        for a in cp.shared_arrays():
            entry = self._shared.get(id(a))
            if entry is None:
                self._shared[id(a)] = [a, 1]
                self._bytes += a.nbytes
            else:
                entry[1] += 1

    def _forget(self, cp: Checkpoint) -> None:
        self._bytes -= cp.nbytes
        self.freed_bytes += cp.nbytes
        for a in cp.shared_arrays():
            entry = self._shared[id(a)]
            entry[1] -= 1
            if entry[1] == 0:
                del self._shared[id(a)]
                self._bytes -= a.nbytes
                self.freed_bytes += a.nbytes

    def _drop(self, b: Branch, i: int) -> None:
        step = b.steps.pop(i)
        self._forget(b.states.pop(step))
        self.dropped += 1
        for j in (i - 1, i):  # the neighbours have new gaps
            if 0 < j < len(b.steps) - 1:
                self._push(b, j)

    def _protected(self, b: Branch, step: int) -> bool:
        if step == b.steps[0] or step == b.steps[-1]:
            return True
        if self._shown == (b.id, step):
            return True
        return any(c.parent == b.id and c.fork_step == step for c in self.branches.values())

    def _push(self, b: Branch, i: int) -> None:
        gap = b.steps[i + 1] - b.steps[i - 1]
        heapq.heappush(self._heap, (gap, -b.states[b.steps[i]].nbytes, next(self._seq),
                                    b.id, b.steps[i]))

    def _thin(self) -> None:
        if len(self._heap) > 4 * self.n_states + 1000:  # mostly stale entries: rebuild
            self._heap = []
            for b in self.branches.values():
                for i in range(1, len(b.steps) - 1):
                    self._push(b, i)
        while self._bytes > self._budget and self._heap:
            gap, _, _, bid, step = heapq.heappop(self._heap)
            b = self.branches.get(bid)
            if b is None or step not in b.states:
                continue
            i = bisect.bisect_left(b.steps, step)
            if not 0 < i < len(b.steps) - 1 or b.steps[i + 1] - b.steps[i - 1] != gap:
                continue  # stale entry: the state has other neighbours now
            if self._protected(b, step):
                continue
            self._drop(b, i)
        if self._bytes > self._budget:
            self._overflow()

    def _overflow(self) -> None:
        """Over budget with only protected states left: drop whole branches off the shown
        lineage, oldest first, then the shown lineage's oldest states (never the newest)."""
        keep = set()
        if self._shown is not None and self._shown[0] in self.branches:
            keep = {b for b, _ in self.lineage(self._shown[0])}
        newest = max(self.branches) if self.branches else None
        if newest is not None:
            keep |= {b for b, _ in self.lineage(newest)}
        for bid in sorted(self.branches):
            if self._bytes <= self._budget:
                return
            if bid not in keep:
                self._remove_branch(bid)
        order = sorted(keep, key=lambda bid: self.branches[bid].steps[:1] or [0])
        for bid in order:
            b = self.branches[bid]
            while self._bytes > self._budget and len(b.steps) > 1:
                self._drop(b, 0)
        if self._bytes > self._budget and newest is not None:
            for bid in order:
                b = self.branches[bid]
                while self._bytes > self._budget and b.steps and bid != newest:
                    self._drop(b, 0)

    def _remove_branch(self, bid: int, counted: bool = True) -> None:
        # counted: its states count as dropped for the budget (the panel reports those)
        b = self.branches.pop(bid)
        for step in b.steps:
            self._forget(b.states[step])
            if counted:
                self.dropped += 1
        for c in self.branches.values():  # its children now hang from its parent
            if c.parent == bid:
                c.parent, c.fork_step = b.parent, (
                    None if b.parent is None else min(c.fork_step, b.fork_step))
                if c.parent is None:
                    c.run = c.id
