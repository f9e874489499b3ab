"""Checkpoints: a restored simulation grows on bit for bit, shows the same state, and its scene
reproduces it."""

from __future__ import annotations

import numpy as np
import pytest

from cabbage.errors import ParameterError
from cabbage.params import Params
from cabbage.scene import Scene
from cabbage.simulation import Checkpoint, Simulation, Snapshot


def _same(a: Snapshot, b: Snapshot) -> None:
    assert a.step == b.step and a.n_vertices == b.n_vertices
    for name in ("V", "F", "growth", "sources", "picked", "ids", "boundary_edges"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape and np.array_equal(x, y), name


@pytest.fixture(scope="module")
def scene() -> Scene:
    # a schedule on both sides of the checkpoint, and a picked source from the start
    return Scene(shape="disk", picked=[0], params=Params(sources="both"), schedule=[
        {"step": 40, "set": {"cutoff": 0.6}},
        {"step": 150, "set": {"bending_stiffness": 0.02}},
        {"step": 170, "pick": [5]},
    ])


def test_restored_simulation_grows_on_bit_for_bit(scene):
    sim = scene.build()
    sim.run(max_steps=120)
    sim.set_params(steepness=0.3)  # a command after the last step belongs to the checkpoint
    cp = sim.checkpoint()
    assert isinstance(cp, Checkpoint) and cp.step == 120
    _same(cp.snapshot(), sim.snapshot())
    sim.run(max_steps=80)  # across the scheduled change and pick
    straight = sim.snapshot()
    assert straight.n_vertices > 1.5 * cp.n_vertices  # it really grew in between

    # a fresh simulation from the checkpoint ...
    again = Simulation.from_checkpoint(cp)
    _same(again.snapshot(), cp.snapshot())
    again.run(max_steps=80)
    _same(again.snapshot(), straight)
    # ... and the same simulation restored in place
    sim.restore(cp)
    assert sim.step_count == 120 and sim.params.steepness == 0.3
    sim.run(max_steps=80)
    _same(sim.snapshot(), straight)


def test_checkpoint_is_a_frozen_copy(scene):
    sim = scene.build()
    sim.run(max_steps=30)
    cp = sim.checkpoint()
    before = cp.V.copy(), cp.attr.copy()
    sim.run(max_steps=5)
    sim.toggle_pick(int(sim.snapshot().ids[3]))
    np.testing.assert_array_equal(cp.V, before[0])
    np.testing.assert_array_equal(cp.attr, before[1])
    with pytest.raises(ValueError):
        cp.V[0, 0] = 1.0
    own = cp.V.nbytes + cp.F.nbytes + cp.ids.nbytes + cp.vcorner.nbytes + cp.attr.nbytes
    assert own <= cp.nbytes < own + 16 * len(cp.boundary_edges) + 64
    # the initial mesh is shared by every checkpoint of the run, not copied
    assert sim.checkpoint().initial_arrays[0] is cp.initial_arrays[0]


def test_scene_of_a_restored_checkpoint_reproduces_it(scene):
    sim = scene.build()
    sim.run(max_steps=60)
    vid = int(sim.snapshot().ids[7])
    sim.pick(vid)
    sim.set_params(gravity=0.05)
    sim.run(max_steps=50)
    cp = sim.checkpoint()
    sim.run(max_steps=30)  # later commands must not leak into the checkpoint's scene
    sim.set_params(torque=0.1)
    text = Simulation.from_checkpoint(cp).scene().to_toml()
    replay = Scene.from_toml(text).build()
    replay.run(max_steps=cp.step)
    _same(replay.snapshot(), cp.snapshot())
    assert "torque = 0.1" not in text


def test_restore_moves_a_simulation_to_another_run():
    a = Scene(shape="annulus").build()
    a.run(max_steps=20)
    cp = a.checkpoint()
    b = Scene(shape="disk", params=Params(cutoff=0.3)).build()
    b.run(max_steps=3)
    b.restore(cp)
    _same(b.snapshot(), cp.snapshot())
    assert b.params == a.params and b.scene().shape == "annulus"
    a.run(max_steps=10)
    b.run(max_steps=10)
    _same(b.snapshot(), a.snapshot())


def test_set_picked_changes_many_picks_in_one_event():
    sim = Scene(shape="disk").build()
    sim.run(max_steps=5)
    ids = [int(i) for i in sim.snapshot().ids[10:40]]
    sim.pick(ids[0])
    assert sim.set_picked(ids) == sorted(ids[1:])  # the one already picked is left out
    assert sim.picked_ids == frozenset(ids) and sim.snapshot().picked.sum() == 30
    assert sim.events[-1] == {"step": 5, "pick": sorted(ids[1:])}
    assert sim.set_picked(ids[:5], on=False) == sorted(ids[:5])
    assert sim.picked_ids == frozenset(ids[5:])
    with pytest.raises(ParameterError, match="no vertex with id 999999"):
        sim.set_picked([ids[6], 999999], on=False)
    assert sim.picked_ids == frozenset(ids[5:])  # nothing changed
    # the scene replays the bulk events (applied before the next step)
    replay = Scene.from_toml(sim.scene().to_toml()).build()
    replay.run(max_steps=6)
    sim.step()
    assert replay.picked_ids == sim.picked_ids
    np.testing.assert_array_equal(replay.snapshot().V, sim.snapshot().V)
