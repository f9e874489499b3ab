"""Cabbage-Collision end to end (``method = "collision"``, SPEC section 2): what the switch
changes and what it leaves alone, growth on every shape, extremes, scenes, the command line."""

from __future__ import annotations

import numba
import numpy as np
import pytest

import cabbage.collision.corrective as corrective_mod
import cabbage.forces.repulsion as repulsion_mod
import cabbage.simulation as simmod
from cabbage.cli import main
from cabbage.errors import ParameterError, SimulationError
from cabbage.intersect import self_intersecting_faces
from cabbage.mesh.io import read_mesh
from cabbage.mesh.shapes import SHAPES, make_shape
from cabbage.mesh.validate import assert_valid, topology
from cabbage.metrics import mesh_metrics, projected_area
from cabbage.params import METHOD_FIELDS, METHODS, Params, method_fields, unused_fields
from cabbage.scene import Scene
from cabbage.simulation import Simulation

COLLISION = Params(method="collision")


def run(kind="disk", steps=30, seed=None, **params):
    V, F = make_shape(kind, seed=seed)
    sim = Simulation.from_arrays(V, F, params=Params().replace(**params))
    sim.run(max_steps=steps)
    return sim


def same(a: Simulation, b: Simulation) -> bool:
    sa, sb = a.snapshot(), b.snapshot()
    return (np.array_equal(sa.V, sb.V) and np.array_equal(sa.F, sb.F)
            and np.array_equal(sa.ids, sb.ids) and np.array_equal(sa.growth, sb.growth))


# ----------------------------------------------------------------------------------------------
# the switch changes only what it should


def test_shell_results_ignore_the_collision_fields_and_never_run_the_repulsion(monkeypatch):
    base = run("annulus", 40)
    assert base.history[-1].repulsion_pairs == 0

    def boom(*a, **k):
        raise AssertionError("the shell method evaluated the repulsion")

    monkeypatch.setattr(simmod, "add_repulsion_forces", boom)
    other = run("annulus", 40, growth_collision_stiffness=7.5, growth_collision_threshold=0.9)
    assert same(base, other)  # bit for bit


def test_collision_results_ignore_the_shell_fields_and_never_run_them(monkeypatch):
    base = run("annulus", 25, method="collision")
    assert not same(base, run("annulus", 25))  # the method does change the result

    def boom(*a, **k):
        raise AssertionError("the collision method evaluated a shell force")

    monkeypatch.setattr(simmod, "add_stretch_forces", boom)
    monkeypatch.setattr(simmod, "add_bending_forces", boom)
    other = run("annulus", 25, method="collision", stretch_stiffness=7.0,
                bending_stiffness=0.15, bending_stiffness_end=0.02)
    assert same(base, other)


def test_the_methods_grow_differently_and_collision_buckles_sooner():
    shell = run("disk", 60)
    coll = run("disk", 60, method="collision")
    assert coll.history[-1].repulsion_pairs > 10 * coll.n_vertices  # beyond the one-ring
    assert coll.n_vertices > 1.5 * shell.n_vertices  # it grows faster per step
    s, c = shell.snapshot(), coll.snapshot()
    ratio = [mesh_metrics(x.V, x.F, False)["area"] / projected_area(x.V, x.F) for x in (s, c)]
    assert ratio[1] > ratio[0] + 0.1  # out of the plane sooner


def test_one_spatial_hash_per_step(monkeypatch):
    builds = {"corrective": 0, "repulsion": 0}

    def counting(module, name):
        real = module.build_hash

        def build(*a, **k):
            builds[name] += 1
            return real(*a, **k)

        monkeypatch.setattr(module, "build_hash", build)

    counting(corrective_mod, "corrective")
    counting(repulsion_mod, "repulsion")
    sim = run("disk", 20, method="collision")
    assert builds == {"corrective": 0, "repulsion": sim.step_count + sum(
        h.guard_rounds for h in sim.history)}
    builds.update(corrective=0, repulsion=0)
    sim = run("disk", 20)
    assert builds == {"corrective": sim.step_count + sum(h.guard_rounds for h in sim.history),
                      "repulsion": 0}


def test_switching_method_mid_run_is_recorded_and_replays_bit_for_bit():
    sim = Scene(shape="mobius").build()
    sim.run(max_steps=10)
    sim.set_params(method="collision")
    sim.run(max_steps=10)
    assert sim.history[-1].repulsion_pairs > 0
    sim.set_params(method="shell")
    sim.run(max_steps=5)
    replay = Scene.from_toml(sim.scene().to_toml()).build()
    replay.run(max_steps=sim.step_count)
    assert same(sim, replay)


def test_collision_growth_does_not_depend_on_the_thread_count():
    def grow():
        sim = run("punctured-torus", 30, seed=3, method="collision")
        return sim.snapshot()

    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        a = grow()
    finally:
        numba.set_num_threads(old)
    b = grow()
    assert np.array_equal(a.V, b.V) and np.array_equal(a.F, b.F)


# ----------------------------------------------------------------------------------------------
# growth on every shape, and on a mesh from another tool


@pytest.mark.parametrize("kind", SHAPES)
def test_each_shape_grows_valid_and_embedded_with_the_collision_method(kind):
    V, F = make_shape(kind)
    sim = Simulation.from_arrays(V, F, params=COLLISION)
    t0 = topology(sim.mesh)
    sim.run(max_vertices=3000, max_steps=400)
    assert sim.n_vertices >= 3000 and sim.step_count >= 30
    assert_valid(sim.mesh)
    t1 = topology(sim.mesh)
    assert (t1.euler, t1.boundary_loops, t1.orientable) == (
        t0.euler, t0.boundary_loops, t0.orientable)
    snap = sim.snapshot()
    assert not self_intersecting_faces(snap.V, snap.F).any()
    m = mesh_metrics(snap.V, snap.F, intersections=False)
    assert m["face_quality_mean"] > 0.92
    assert m["face_quality_min"] > 0.05
    assert 5.3 < m["valence_mean"] < 6.1
    assert 0.02 < m["dihedral_sq_mean"] < 0.3  # buckled, not crumpled
    assert m["edge_length_max"] < 2.0 * sim.L0


def test_an_exported_mesh_grows_with_the_collision_method(tmp_path):
    from tests._foreign import write_exported_obj

    path = tmp_path / "sheet.obj"
    write_exported_obj(path)
    data = read_mesh(path)
    sim = Simulation.from_arrays(data.V, data.F, params=COLLISION)
    sim.run(max_vertices=2500, max_steps=120)
    assert sim.n_vertices >= 2500
    assert_valid(sim.mesh)
    snap = sim.snapshot()
    assert not self_intersecting_faces(snap.V, snap.F).any()


# ----------------------------------------------------------------------------------------------
# extremes and refusals


def _collision_extremes():
    specs = Params.field_specs()
    out = []
    for name in METHOD_FIELDS["collision"]:
        for value in (specs[name].low, specs[name].high):
            out.append({name: value})
    out.append({"growth_collision_stiffness": 8.0, "dt": 0.0125})  # k dt = 0.1, the limit
    out.append({"dt": 0.05})  # the largest dt: k dt = 0.1 at the default k
    out.append({"dt": 1e-5})
    return out


@pytest.mark.parametrize("changes", _collision_extremes(), ids=str)
def test_collision_parameters_at_their_ends_run_clean(changes):
    params = COLLISION.replace(**changes)
    V, F = make_shape("disk")
    sim = Simulation.from_arrays(V, F, params=params)
    sim.run(max_vertices=1500, max_steps=60)
    snap = sim.snapshot()
    assert np.isfinite(snap.V).all()
    assert_valid(sim.mesh)
    assert not self_intersecting_faces(snap.V, snap.F).any()


@pytest.mark.parametrize("bad,needle", [
    ({"method": "membrane"}, "method must be one of shell, collision"),
    ({"growth_collision_stiffness": 9.0}, "growth_collision_stiffness"),
    ({"growth_collision_stiffness": -1.0}, "growth_collision_stiffness"),
    ({"growth_collision_threshold": 1.0}, "growth_collision_threshold"),
    ({"growth_collision_stiffness": 8.0, "dt": 0.02}, "growth_collision_stiffness * dt"),
])
def test_bad_collision_parameters_are_refused_naming_the_field(bad, needle):
    sim = Simulation.from_arrays(*make_shape("disk"), params=COLLISION)
    with pytest.raises(ParameterError) as info:
        sim.set_params(**bad)
    assert needle in str(info.value)


def test_coupled_limits_follow_the_method_in_use():
    # dt = 0.05 with the shell's stiffest springs is refused; the collision method ignores them
    with pytest.raises(ParameterError, match="stretch_stiffness"):
        Params(dt=0.05, stretch_stiffness=4.0)
    assert Params(method="collision", dt=0.05, stretch_stiffness=4.0).dt == 0.05
    # switching back to the shell method re-checks them
    with pytest.raises(ParameterError, match="stretch_stiffness"):
        Params(method="collision", dt=0.05, stretch_stiffness=4.0).replace(method="shell")


def test_forced_instability_rolls_back_with_a_clear_error():
    sim = run("disk", 15, method="collision")
    before = sim.snapshot()
    # the crossing guard on: an exploded step fails at once, without growing it again
    sim._force_params(Params.unchecked(method="collision", growth_collision_stiffness=5000.0))
    attempts = []
    real_step = sim._step

    def counted(*args, **kwargs):
        attempts.append(1)
        return real_step(*args, **kwargs)

    sim._step = counted
    with pytest.raises(SimulationError) as info:
        sim.run(max_steps=5)
    assert len(attempts) == 1
    err = info.value
    assert "rolled back to step 15" in str(err) and err.check == "exploding-edge"
    assert sim.step_count == 15 and np.array_equal(sim.snapshot().V, before.V)
    assert_valid(sim.mesh)


# ----------------------------------------------------------------------------------------------
# the fields of each method (what an app's method dropdown shows)


def test_method_fields_cover_every_parameter_once():
    names = set(Params.names())
    own = [n for names_ in METHOD_FIELDS.values() for n in names_]
    assert len(own) == len(set(own)) and set(own) <= names
    assert set(METHOD_FIELDS) == set(METHODS)
    for method in METHODS:
        used = set(method_fields(method))
        assert used | set(unused_fields(method)) == names
        assert not used & set(unused_fields(method))
        assert "method" in used and "dt" in used and "collision_stiffness" in used
    assert "bending_stiffness" in unused_fields("collision")
    assert "growth_collision_stiffness" in unused_fields("shell")
    assert Params(method="collision").unused_fields() == unused_fields("collision")
    with pytest.raises(ParameterError, match="method"):
        method_fields("membrane")


# ----------------------------------------------------------------------------------------------
# scenes and the command line


def test_scene_with_the_collision_method_round_trips():
    text = '[scene]\nshape = "annulus"\nmax_steps = 5\n\n[params]\nmethod = "collision"\n' \
           'growth_collision_threshold = 0.2\n'
    scene = Scene.from_toml(text)
    assert scene.params.method == "collision"
    again = Scene.from_toml(scene.to_toml())
    assert again.params == scene.params
    with pytest.raises(ParameterError, match="method must be one of"):
        Scene.from_toml(text.replace('"collision"', '"springs"'))


def test_cli_grows_with_the_collision_method(tmp_path, capsys):
    out = tmp_path / "c.ply"
    scene = tmp_path / "c.toml"
    assert main(["grow", "--init", "disk", "--set", "method=collision", "--max-vertices", "1500",
                 "--out", str(out), "--save-scene", str(scene), "--quiet"]) == 0
    assert read_mesh(out).V.shape[0] >= 1500
    assert Scene.load(scene).params.method == "collision"
    assert main(["grow", "--init", "disk", "--set", "method=springs", "--out",
                 str(tmp_path / "x.ply"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "method must be one of shell, collision" in err and "\n" not in err
    # presets compose with the method
    assert main(["grow", "--init", "mobius", "--preset", "final", "--set", "method=collision",
                 "--max-steps", "5", "--out", str(tmp_path / "f.ply"), "--quiet"]) == 0


def test_evaluate_runs_the_collision_method():
    from cabbage.evaluate import RunSpec, parse_overrides, run_one

    overrides = parse_overrides(["method=collision"])
    assert overrides == {"method": "collision"}
    row = run_one(RunSpec(0, "annulus", 1, max_vertices=1500, params=tuple(overrides.items())))
    shell = run_one(RunSpec(0, "annulus", 1, max_vertices=1500))
    assert not row["failed"] and row["reached_target"] == 1 and row["self_intersection"] == 0
    assert row["steps"] < shell["steps"]
