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


def test_a_notch_from_the_state_on_show_moves_to_the_next_kept_one():
    h = History()
    a = h.new_run("disk")
    for step in range(0, 101, 10):
        h.add(a, FakeCheckpoint(step, 1))
    # one notch (an arrow key) from 100 asks for 99, whose nearest kept state is 100 itself
    assert h.nearest(a, 99) == 100 and h.toward(a, 99, 100) == 90
    assert h.toward(a, 51, 50) == 60 and h.toward(a, 49, 50) == 40
    assert h.toward(a, 101, 100) == 100 and h.toward(a, -1, 0) == 0  # nothing beyond the ends
    assert h.toward(a, 73, 50) == 70 and h.toward(a, 99, None) == 100  # a drag: the nearest
    assert h.toward(a, 50, 50) == 50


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


# ---------------------------------------------------------------- the controller's history

from cabbage.app.controller import Controller  # noqa: E402

from cabbage.mesh.shapes import make_shape  # noqa: E402
from cabbage.params import Params  # noqa: E402
from cabbage.scene import Scene  # noqa: E402


def _grow(c: Controller, until_step: int) -> None:
    c.play()
    while c.sim.step_count < until_step:
        c.set_steps_per_frame(min(10, until_step - c.sim.step_count))
        c.advance()
    c.pause()
    c.advance()


def _play_until_paused(c: Controller, most: int = 400) -> None:
    """Play until the run pauses itself (at most ``most`` advances)."""
    c.play()
    for _ in range(most):
        c.advance()
        if not c.playing:
            break


def _same_mesh(a, b) -> bool:
    return a.V.shape == b.V.shape and np.array_equal(a.V, b.V) and np.array_equal(a.F, b.F)


def test_rewind_shows_an_earlier_state_and_play_grows_a_branch_from_it():
    c = Controller(Scene(shape="disk"), playing=False)
    _grow(c, 80)
    first = c.branch
    tip = c.snapshot
    c.show_state(40)
    assert c.advance() is True
    shown = c.snapshot
    assert shown.step == 40 and shown.n_vertices < tip.n_vertices
    assert not c.shown.live and c.sim.step_count == 80  # the simulation has not moved
    assert c.history_info()["hi"] == 80 and c.history_info()["step"] == 40
    c.set_param("cutoff", 0.7)  # a current setting, for the growth from here
    c.play()
    c.advance()  # checks the state out and grows on
    assert c.branch != first and c.shown.live and c.sim.step_count > 40
    assert c.sim.params.cutoff == 0.7
    assert {"step": 40, "set": {"cutoff": 0.7}} in c.sim.events
    _grow(c, 60)
    assert c.history.span(c.branch) == (0, 60)  # the new lineage: 0..40 shared, then its own
    # the old branch is still there, with its later states, and grows on from its own end
    c.select_branch(first)
    c.advance()
    assert c.snapshot.step == 80 and _same_mesh(c.snapshot, tip)
    c.request_step()
    c.advance()
    assert c.branch == first and c.sim.step_count == 81 and c.sim.params.cutoff == 0.7


def test_arrow_keys_walk_back_through_a_thinned_history():
    # with states kept every few steps, the history slider's arrow keys asked for the step
    # next to the one on show, got that one again, and the slider snapped back: stuck
    c = Controller(Scene(shape="disk"), playing=False)
    c.history.budget_bytes = 3_000_000  # (below what the panel allows: thinning soon)
    _grow(c, 60)
    kept = c.history.steps(c.branch)
    assert max(np.diff(kept)) > 1  # thinned
    seen = [c.history_info()["step"]]
    for _ in range(4):
        c.show_state(seen[-1] - 1)  # the left arrow key
        c.advance()
        seen.append(c.history_info()["step"])
    assert seen == sorted(seen, reverse=True) and len(set(seen)) == 5
    assert all(s in kept for s in seen[1:])
    c.show_state(seen[-1] + 1)  # and the right one
    c.advance()
    assert c.history_info()["step"] == seen[-2]


def test_resets_before_any_growth_leave_no_empty_runs_behind():
    # three Resets in a row left three branches "#n disk, steps 0–0" in the dropdown
    c = Controller(Scene(shape="disk"), playing=False)
    for _ in range(3):
        c.reset()
        c.advance()
    assert list(c.history.branches) == [c.branch]
    _grow(c, 5)
    grown = c.branch
    c.reset(Scene(shape="annulus"), label="ring")  # a run that grew stays
    c.advance()
    c.toggle_pick(int(c.sim.mesh.vid[0]))
    c.advance()
    assert c.sim.picked_ids
    picked = c.branch
    c.reset()  # and so does a start the artist picked sources on
    c.advance()
    assert {grown, picked, c.branch} == set(c.history.branches)
    assert len({grown, picked, c.branch}) == 3
    # an uploaded start (remeshed, slow to make again) stays when another start replaces it
    V, F = make_shape("annulus")
    c.reset(Scene(shape=None, mesh_data=(V, F)), label="upload.ply")
    c.advance()
    upload = c.branch
    c.reset()  # the same upload again: the ungrown one is replaced
    c.advance()
    assert upload not in c.history.branches
    upload = c.branch
    c.reset(Scene(shape="disk"), label="disk")
    c.advance()
    assert upload in c.history.branches


def test_scene_of_a_shown_state_reproduces_it_with_the_changes_along_its_branch():
    c = Controller(Scene(shape="disk"), playing=False)
    c.set_param("bending_stiffness", 0.02)
    _grow(c, 50)
    c.show_state(25)
    c.advance()
    k = int(np.argmin(np.linalg.norm(c.snapshot.V - c.snapshot.V.mean(axis=0), axis=1)))
    c.toggle_pick(int(c.snapshot.ids[k]))  # a pick on the earlier state: a branch from there
    c.set_param("steepness", 0.3)
    _grow(c, 70)
    c.show_state(62)
    c.advance()
    shown = c.snapshot
    text = c.scene_toml(shown.step)
    replay = Scene.from_toml(text).build()
    replay.run(max_steps=shown.step)
    assert _same_mesh(replay.snapshot(), shown)
    assert np.array_equal(replay.snapshot().picked, shown.picked) and shown.picked.sum() == 1
    assert "steepness" in text and "bending_stiffness" in text


def test_a_scene_downloaded_and_uploaded_again_sets_stop_at_back():
    # The download wrote no max_vertices, so an upload kept the stop-at of the run before
    # (a 30,000-vertex form paused at 6,000).
    c = Controller(Scene(shape="disk"), playing=False)
    c.set_max_vertices(2500)
    _play_until_paused(c)
    grown = c.snapshot
    assert not c.playing and grown.V.shape[0] >= 2500
    text = c.scene_toml(grown.step)
    c.set_max_vertices(1000)  # what a library scene or the user set meanwhile
    scene = Scene.from_toml(text)
    assert scene.max_vertices == max(2500, grown.V.shape[0])
    c.reset(scene, label="again.toml", limits=True)
    c.advance()
    assert c.max_vertices == scene.max_vertices
    _play_until_paused(c)
    assert c.snapshot.step == grown.step and _same_mesh(c.snapshot, grown)
    # a start at or above stop at (a fine upload kept as it is) gets no max_vertices, which
    # would stop its regrowth at once (grow refuses a start at or above it)
    start = Controller(Scene(shape="disk"), playing=False)
    start.set_max_vertices(100)
    assert start.sim.n_vertices >= 100
    assert Scene.from_toml(start.scene_toml(0)).max_vertices is None


def test_undo_reverts_settings_and_picks_one_change_at_a_time():
    c = Controller(Scene(shape="disk"), playing=False)
    assert c.undo_label is None
    for v in (0.45, 0.4, 0.35):  # a slider dragged through three values: one change
        c.set_param("cutoff", v)
    c.set_param("gravity", 0.1)
    c.advance()
    assert c.undo_label == "gravity"
    c.undo()
    c.advance()
    assert c.sim.params.gravity == 0.0 and c.sim.params.cutoff == 0.35
    assert c.undo_label == "cutoff"
    c.undo()
    c.advance()
    assert c.sim.params.cutoff == 0.5
    ids = [int(i) for i in c.snapshot.ids[:12]]
    c.pick_ids(ids, on=True, label="box pick")
    c.advance()
    assert c.snapshot.picked.sum() == 12 and c.sim.params.sources == "both"
    assert c.undo_label == "box pick (12)"
    c.undo()
    c.advance()
    assert c.snapshot.picked.sum() == 0 and c.sim.params.sources == "boundary"
    events = []
    c.subscribe(events.append)
    c.undo()
    c.advance()
    assert any(e.kind == "message" and "nothing to undo" in e.text for e in events)


def test_history_stays_within_its_budget_on_a_long_run():
    budget = 12_000_000
    c = Controller(Scene(shape="disk"), playing=True, steps_per_frame=5, max_vertices=10_000,
                   history_bytes=budget)
    rows = []
    while c.playing:
        c.advance()
        h = c.history
        rows.append((c.sim.step_count, h.nbytes, _recount(h)))
    steps = c.history.steps(c.branch)
    assert max(r[1] for r in rows) <= budget and all(r[1] == r[2] for r in rows)
    assert rows[-1][1] > 0.8 * budget  # it did fill up and thin
    assert steps[0] == 0 and steps[-1] == c.sim.step_count > 200  # a long run
    assert len(steps) < c.sim.step_count  # thinned ...
    gaps = np.diff(steps)[:-3]
    assert gaps.max() <= 3 * np.median(gaps)  # ... evenly over the run
    # every kept state is exact: a replay of its scene to its step gives the same mesh
    cp = c.history.get(c.branch, steps[len(steps) // 2])
    replay = Scene.from_toml(c.scene_toml(cp.step)).build()
    replay.run(max_steps=cp.step)
    assert _same_mesh(replay.snapshot(), cp.snapshot())


def test_reset_and_scenes_start_new_runs_that_stay_in_the_history():
    c = Controller(Scene(shape="disk"), playing=False)
    _grow(c, 20)
    first = c.branch
    c.reset(Scene(shape="annulus", max_vertices=5000, max_steps=7,
                  params=Params(cutoff=0.4)), label="ring.toml", limits=True)
    c.advance()
    assert c.branch != first and c.max_vertices == 5000 and c.label == "ring.toml"
    c.play()
    for _ in range(5):
        c.advance()
    assert not c.playing and c.sim.step_count == 7  # the scene's max_steps
    said = []
    c.subscribe(lambda ev: said.append(ev.text) if ev.kind == "message" else None)
    c.select_branch(first)
    c.advance()
    assert c.snapshot.step == 20 and not c.shown.live
    # the message line no longer keeps the other run's "paused at ..."
    assert said[-1] == f"showing branch {c.history.describe(first)}, at step 20"
    said.clear()
    c.show_state(10)  # within the branch: the status line says the step, no new message
    c.advance()
    assert c.snapshot.step <= 10 and not said
    c.show_state(20)
    c.advance()
    assert c.snapshot.step == 20 and not said
    c.request_step()
    c.advance()  # grows the first run on, with the current settings
    assert c.branch == first and c.sim.step_count == 21 and c.sim.params.cutoff == 0.4
    assert c.scene.shape == "disk"
