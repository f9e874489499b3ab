"""The growth step end to end: validity, quality, extremes, reproducibility, rollback."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from cabbage.errors import MeshError, ParameterError, SimulationError
from cabbage.intersect import self_intersecting_faces
from cabbage.mesh.shapes import SHAPES, make_shape
from cabbage.mesh.validate import assert_valid, topology
from cabbage.metrics import mesh_metrics
from cabbage.params import METHOD_FIELDS, Params
from cabbage.scene import Scene
from cabbage.simulation import Simulation


def grown(kind: str, target: int, **params) -> Simulation:
    V, F = make_shape(kind)
    sim = Simulation.from_arrays(V, F, params=Params().replace(**params))
    sim.run(max_vertices=target, max_steps=1500)
    return sim


@pytest.mark.parametrize("kind", SHAPES)
def test_each_shape_grows_valid_smooth_and_embedded(kind):
    V, F = make_shape(kind)
    t0 = topology(Simulation.from_arrays(V, F).mesh)
    sim = grown(kind, 3000)
    assert sim.n_vertices >= 3000
    assert sim.step_count >= 100  # real growth, not just the first refinement burst
    assert_valid(sim.mesh)
    t1 = topology(sim.mesh)
    assert (t1.euler, t1.boundary_loops, t1.orientable) == (
        t0.euler, t0.boundary_loops, t0.orientable)
    snap = sim.snapshot()
    assert np.isfinite(snap.V).all()
    m = mesh_metrics(snap.V, snap.F)
    assert m["self_intersecting_faces"] == 0
    assert m["face_quality_mean"] > 0.92  # paper: 0.95
    assert 5.5 < m["valence_mean"] < 6.1  # paper: 5.9
    assert m["dihedral_sq_mean"] > 1e-4  # it left the plane (buckling started)
    assert m["dihedral_sq_mean"] < 0.2


def test_growth_concentrates_near_sources():
    sim = grown("disk", 1500)
    snap = sim.snapshot()
    r = np.linalg.norm(snap.V[:, :2] - snap.V[:, :2].mean(axis=0), axis=1)
    # vertices are densest where g is large: the rim (boundary sources)
    assert snap.growth[r > np.quantile(r, 0.9)].mean() > snap.growth[r < np.quantile(r, 0.3)].mean()
    assert snap.sources.sum() == len(snap.boundary_edges)  # one source per boundary vertex


def test_same_scene_same_mesh_bit_for_bit():
    scene = Scene(shape="annulus", shape_seed=3, params=Params(seed=3, bending_stiffness=0.02),
                  schedule=[{"step": 20, "set": {"cutoff": 0.6}}])
    a = Scene.from_toml(scene.to_toml()).build()
    b = Scene.from_toml(scene.to_toml()).build()
    a.run(max_steps=60)
    b.run(max_steps=60)
    sa, sb = a.snapshot(), b.snapshot()
    assert np.array_equal(sa.V, sb.V) and np.array_equal(sa.F, sb.F)
    assert np.array_equal(sa.ids, sb.ids) and np.array_equal(sa.growth, sb.growth)
    # a different seed gives a different mesh
    c = Scene(shape="annulus", shape_seed=3, params=Params(seed=4, bending_stiffness=0.02)).build()
    c.run(max_steps=60)
    assert not (c.snapshot().V.shape == sa.V.shape and np.array_equal(c.snapshot().V, sa.V))


def test_recorded_commands_replay_from_the_scene():
    sim = Scene(shape="disk").build()
    sim.run(max_steps=15)
    vid = int(sim.snapshot().ids[5])
    sim.set_params(bending_stiffness=0.02, sources="both")
    sim.pick(vid)
    sim.run(max_steps=25)
    replay = Scene.from_toml(sim.scene().to_toml()).build()
    replay.run(max_steps=sim.step_count)
    a, b = sim.snapshot(), replay.snapshot()
    assert np.array_equal(a.V, b.V) and np.array_equal(a.picked, b.picked)


def test_forced_instability_rolls_back_and_raises():
    sim = grown("disk", 600)
    before = sim.snapshot()
    step = sim.step_count
    sim._force_params(Params.unchecked(dt=50.0))
    with pytest.raises(SimulationError) as info:
        sim.step()
    err = info.value
    assert err.step == step + 1 and err.check and err.cause == "dt"
    assert "rolled back" in str(err)
    after = sim.snapshot()
    assert sim.step_count == step
    assert np.array_equal(after.V, before.V) and np.array_equal(after.F, before.F)
    assert_valid(sim.mesh)
    # the simulation goes on with sane parameters
    sim._force_params(Params())
    sim.step()
    assert sim.step_count == step + 1


def _extremes():
    out = []
    for name, spec in Params.field_specs().items():
        if isinstance(spec.default, bool) or spec.low is None or name.startswith("strict"):
            continue
        if name in ("seed", "monitor_interval", "bending_ramp_steps", "max_edge",
                    "min_face_quality", "geodesic_growth_tol"):
            continue
        if name in METHOD_FIELDS["collision"]:  # no effect here: test_collision_method.py
            continue
        for value in (spec.low, spec.high):
            out.append((name, value))
    return out


@pytest.mark.parametrize("name,value", _extremes())
def test_every_parameter_at_both_ends_runs_or_is_refused(name, value):
    if isinstance(Params.field_specs()[name].default, int):
        value = int(value)
    try:
        params = Params().replace(**{name: value})
    except ParameterError as err:
        assert name in str(err)  # refused with a message naming the field
        return
    V, F = make_shape("disk")
    sim = Simulation.from_arrays(V, F, params=params)
    sim.run(max_vertices=1200, max_steps=60)
    snap = sim.snapshot()
    assert np.isfinite(snap.V).all()
    assert_valid(sim.mesh)
    assert not self_intersecting_faces(snap.V, snap.F).any()


@pytest.mark.parametrize("bad", [{"dt": -0.01}, {"bending_stiffness": float("nan")},
                                 {"stretch_stiffness": -1.0}, {"cutoff": 1.0},
                                 {"sources": "everywhere"}, {"no_such": 1}])
def test_bad_parameters_refused_with_field_named(bad):
    sim = Simulation.from_arrays(*make_shape("disk"))
    with pytest.raises(ParameterError) as info:
        sim.set_params(**bad)
    assert next(iter(bad)) in str(info.value)


def test_picked_source_survives_remeshing_and_drives_growth():
    V, F = make_shape("disk")
    sim = Simulation.from_arrays(V, F, params=Params(sources="picked"))
    centre = int(np.argmin(np.linalg.norm(V - V.mean(axis=0), axis=1)))
    vid = int(sim.snapshot().ids[centre])
    sim.pick(vid)
    sim.run(max_vertices=1500, max_steps=300)
    assert len(sim.picked_ids) == 1  # kept through splits, flips and collapses
    snap = sim.snapshot()
    pk = np.flatnonzero(snap.picked)[0]
    d = np.linalg.norm(snap.V - snap.V[pk], axis=1)
    assert snap.growth[d < np.quantile(d, 0.1)].mean() > snap.growth[d > np.quantile(d, 0.9)].mean()


def test_picked_mode_without_picks_does_not_grow():
    V, F = make_shape("disk")
    sim = Simulation.from_arrays(V, F, params=Params(sources="picked"))
    sim.run(max_steps=30)  # long edges (> L0) still split once: g = 0 is no growth, not none
    n1 = sim.n_vertices
    sim.run(max_steps=60)
    assert sim.n_vertices <= 1.05 * n1
    assert np.all(sim.snapshot().growth == 0.0)


def test_snapshot_is_consistent_while_stepping():
    sim = Simulation.from_arrays(*make_shape("disk"))
    stop = threading.Event()
    seen = []

    def reader():
        while not stop.is_set():
            s = sim.snapshot()
            n = s.V.shape[0]
            seen.append(s.F.max() < n and s.growth.shape[0] == n == s.ids.shape[0]
                        and s.sources.shape[0] == n)

    th = threading.Thread(target=reader)
    th.start()
    sim.run(max_vertices=2000)
    stop.set()
    th.join()
    assert seen and all(seen)


def test_run_needs_a_stop_criterion():
    sim = Simulation.from_arrays(*make_shape("disk"))
    with pytest.raises(ParameterError):
        sim.run()


def test_switched_off_terms_are_not_evaluated(monkeypatch):
    import cabbage.simulation as simmod

    def boom(*a, **k):
        raise AssertionError("evaluated a term that is off")

    monkeypatch.setattr(simmod, "add_gravity", boom)
    monkeypatch.setattr(simmod, "add_torque", boom)
    monkeypatch.setattr(simmod, "corrective_collision", boom)
    sim = Simulation.from_arrays(*make_shape("disk"), params=Params(collision=False))
    sim.run(max_steps=5)
    sim.set_params(gravity=0.1)
    monkeypatch.setattr(simmod, "add_gravity", lambda *a, **k: None)
    sim.run(max_steps=1)


def test_gravity_pulls_low_growth_regions_down():
    V, F = make_shape("disk")
    flat = Simulation.from_arrays(V, F, params=Params(jitter=0.0))
    heavy = Simulation.from_arrays(V, F, params=Params(jitter=0.0, gravity=0.5))
    flat.run(max_steps=20)
    heavy.run(max_steps=20)
    zf = flat.snapshot().V[:, 2].mean()
    zh = heavy.snapshot().V[:, 2].mean()
    assert zh < zf - 1e-3


def test_fold_guard_undoes_only_hinges_folding_past_the_limit():
    from cabbage.simulation import _fold_guard

    # hinge along x: x0=(0,0,0) -> x1=(1,0,0), wings at y = +-1
    V0 = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0]], dtype=float)
    E = np.array([[0, 1]])
    EO = np.array([[2, 3]])

    def folded(angle):
        V = V0.copy()
        V[3] = [0.5, -np.cos(angle), np.sin(angle)]  # rotate one wing about the hinge
        return V

    for angle, undone in ((1.0, False), (2.0, False), (2.9, True)):
        V = folded(angle)
        moved = np.zeros(4, dtype=bool)
        n = _fold_guard(V0, V, E, EO, 2.6, moved)
        assert (n == 1) == undone
        assert np.array_equal(V, V0) == undone and moved.all() == undone
    # a hinge that was already folded and unfolds a little is left alone
    start = folded(3.0)
    V = folded(2.8)
    assert _fold_guard(start, V, E, EO, 2.6, np.zeros(4, dtype=bool)) == 0


def test_fold_candidates_cover_every_hinge_past_the_limit():
    """The parallel cosine prefilter of the fold guard never misses a hinge the exact
    arctangent test folds past the limit, and flags little else."""
    from cabbage.forces.bending import dihedral_angles
    from cabbage.simulation import _fold_candidates

    rng = np.random.default_rng(3)
    m = 4000
    # independent random hinges, angles spread over [0, pi] with many near the limit
    V = np.zeros((4 * m, 3))
    angle = np.concatenate([rng.uniform(0, np.pi, m // 2), 2.6 + rng.normal(0, 1e-4, m // 2)])
    V[1::4] = [1, 0, 0]
    V[2::4] = np.c_[rng.uniform(0.2, 0.8, m), rng.uniform(0.5, 2, m), np.zeros(m)]
    r = rng.uniform(0.5, 2, m)
    V[3::4] = np.c_[rng.uniform(0.2, 0.8, m), -r * np.cos(angle), r * np.sin(angle)]
    base = 4 * np.arange(m)
    E = np.c_[base, base + 1]
    EO = np.c_[base + 2, base + 3]
    for limit in (2.6, 2.0, 1.0):
        flag = np.zeros(m, dtype=bool)
        count = _fold_candidates(V, E, EO, np.cos(limit), flag)
        exact = np.abs(dihedral_angles(V, E, EO)) > limit
        assert count == flag.sum()
        assert not (exact & ~flag).any()
        assert (flag & ~exact).sum() <= 0.01 * m


def _fake_crossings(sim: Simulation, counts: list[int]) -> list[int]:
    """Make the strict check report ``counts`` crossing faces, one value per call (then 0)."""
    calls: list[int] = []

    def count() -> int:
        calls.append(len(calls))
        return counts[len(calls) - 1] if len(calls) <= len(counts) else 0

    sim._count_intersections = count  # type: ignore[method-assign]
    return calls


def test_strict_mode_retries_with_half_dt_and_publishes_only_the_accepted_state():
    V, F = make_shape("disk")
    sim = Simulation.from_arrays(V, F, params=Params(strict=True))
    sim.run(max_steps=3)
    calls = _fake_crossings(sim, [7, 7])
    published = []
    original = sim._make_snapshot

    def spy():
        snap = original()
        published.append(snap.step)
        return snap

    sim._make_snapshot = spy  # type: ignore[method-assign]
    stats = sim.step()
    assert len(calls) == 3 and stats.retries == 2
    assert stats.dt == pytest.approx(Params().dt / 4)
    # rejected attempts are never published: one snapshot, of the accepted step
    assert published == [4] and sim.snapshot().step == 4 == sim.step_count


def test_strict_mode_gives_up_and_keeps_the_last_good_snapshot():
    V, F = make_shape("disk")
    sim = Simulation.from_arrays(V, F, params=Params(strict=True, strict_retries=2))
    sim.run(max_steps=3)
    before = sim.snapshot()
    _fake_crossings(sim, [5, 5, 5])
    with pytest.raises(SimulationError) as info:
        sim.step()
    assert info.value.check == "self-intersection" and sim.step_count == 3
    assert info.value.cause == "collision_stiffness"  # collision and guard were both on
    after = sim.snapshot()
    assert after.step == 3 and np.array_equal(after.V, before.V)
    assert np.array_equal(after.F, before.F)


@pytest.mark.parametrize("off, cause", [({"collision": False}, "collision = False"),
                                        ({"crossing_guard": False}, "crossing_guard = False")])
def test_strict_mode_failure_names_what_was_switched_off(off, cause):
    V, F = make_shape("disk")
    sim = Simulation.from_arrays(V, F, params=Params(strict=True, strict_retries=1, **off))
    sim.run(max_steps=3)
    _fake_crossings(sim, [5, 5])
    with pytest.raises(SimulationError, match=f"likely cause: {cause}"):
        sim.step()


def test_strict_mode_runs_clean_on_the_disk():
    V, F = make_shape("disk")
    sim = Simulation.from_arrays(V, F, params=Params(strict=True))
    stats = sim.run(max_steps=40)
    assert all(s.self_intersections == 0 for s in stats)
    s = sim.snapshot()
    assert not self_intersecting_faces(s.V, s.F).any()


def _reference_fold_guard(V0, V, E, EO, limit, moved, passes=3):
    """The fold guard as plainly as possible: whole passes over every hinge, in order."""
    from cabbage.forces.bending import dihedral_angles

    total = 0
    for _ in range(passes):
        count = 0
        for i in range(len(E)):
            if EO[i, 1] < 0:
                continue
            quad = [E[i, 0], E[i, 1], EO[i, 0], EO[i, 1]]
            hinge = (np.array([[0, 1]]), np.array([[2, 3]]))
            new = abs(dihedral_angles(V[quad], *hinge)[0])
            if not new > limit:
                continue
            if abs(dihedral_angles(V0[quad], *hinge)[0]) >= new:
                continue
            V[quad] = V0[quad]
            moved[quad] = True
            count += 1
        total += count
        if count == 0:
            break
    return total


def test_fold_guard_equals_the_plain_reference_on_violent_motion():
    """Flagging in parallel and testing only flagged hinges (and hinges a revert touched)
    gives exactly the plain whole-pass guard, even when reverts cascade."""
    from cabbage.mesh.surface import SurfaceMesh, edges_from_corners
    from cabbage.simulation import _fold_guard

    V, F = make_shape("disk", vertices=60)
    m = SurfaceMesh.from_arrays(V, F)
    E, _, EO = edges_from_corners(m.F, m.O, np.int64(m.nf))
    rng = np.random.default_rng(0)
    L = np.median(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1))
    cascades = 0
    for _ in range(300):
        V0 = V + 0.1 * L * rng.standard_normal(V.shape)
        V1 = V0 + 0.8 * L * rng.standard_normal(V.shape)
        Va, Vb = V1.copy(), V1.copy()
        ma, mb = np.zeros(len(V), bool), np.zeros(len(V), bool)
        ra = _reference_fold_guard(V0, Va, E, EO, 2.0, ma)
        rb = _fold_guard(V0, Vb, E, EO, 2.0, mb)
        assert ra == rb and np.array_equal(Va, Vb) and np.array_equal(ma, mb)
        cascades += ra > 1
    assert cascades > 50


def test_a_pick_made_between_steps_survives_a_rollback():
    V, F = make_shape("disk")
    sim = Simulation.from_arrays(V, F)
    sim.run(max_steps=2)
    vid = int(sim.snapshot().ids[5])
    sim.pick(vid)
    good = Params()
    sim._force_params(Params.unchecked(dt=50.0))  # an absurd dt: the step must fail
    with pytest.raises(SimulationError):
        sim.step()
    assert sim.picked_ids == frozenset({vid}) and sim.snapshot().picked.sum() == 1
    sim._force_params(good)
    sim.step()
    assert vid in sim.picked_ids


def test_a_failure_names_the_threshold_raised_and_what_else_was_changed():
    from cabbage.simulation import _changed_note

    assert _changed_note(Params(), "dt") == ""
    note = _changed_note(Params(k_split=0.5, dt=0.02, seed=3), "dt")
    assert note == " (changed from the defaults: k_split = 0.5)"  # not the cause, not the seed
    default = Params().gravity_direction
    assert _changed_note(Params(gravity_direction=list(default)), "dt") == ""
    assert "gravity_direction = (0.0, 1.0, 0.0)" in _changed_note(
        Params(gravity_direction=np.array([0.0, 1.0, 0.0])), "dt")
    V, F = make_shape("disk")
    for quality, cause in ((0.1, "min_face_quality"), (Params().min_face_quality, "dt")):
        sim = Simulation.from_arrays(V, F, params=Params(min_face_quality=quality))
        m = sim.mesh
        f = m.F[0]
        m.V[f[2]] = 0.5 * (m.V[f[0]] + m.V[f[1]]) + 1e-7 * (m.V[f[2]] - m.V[f[0]])  # a sliver
        check, _, named = sim._guard(sim.params)
        assert (check, named) == ("degenerate-face", cause)


def test_run_to_a_vertex_count_always_ends():
    # a closed surface with no source: nothing can grow, so max_vertices alone is refused at
    # once (it ran forever, its StepStats list growing); a surface that cannot grow past a
    # size stops as stalled after STALL_STEPS steps
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=2)
    sim = Simulation.from_arrays(sphere.vertices, sphere.faces)
    with pytest.raises(ParameterError, match="nothing can grow: the surface is closed.*"
                                             "max_vertices = 2,000 cannot be reached"):
        sim.run(max_vertices=2000)
    assert sim.step_count == 0
    assert len(sim.run(max_vertices=2000, max_steps=3)) == 3  # a step limit: it runs
    # a single triangle splits and loses the new corners as ears, step after step: it ran to
    # a stall; it is refused at once
    tri = Simulation.from_arrays(np.eye(3), np.array([[0, 1, 2]]))
    with pytest.raises(ParameterError, match="a single triangle cannot grow"):
        tri.run(max_vertices=5000)
    assert tri.step_count == 0


def test_from_arrays_refuses_what_check_refuses():
    V, F = make_shape("disk", vertices=200)
    soup = V[F].reshape(-1, 3)  # an unwelded STL: every triangle on its own
    m = F.shape[0]
    with pytest.raises(MeshError, match=f"{m} of the {m} faces share no edge with another "
                                        "face: an unwelded triangle soup"):
        Simulation.from_arrays(soup, np.arange(soup.shape[0]).reshape(-1, 3))
    two = np.vstack([V, V + 10.0]), np.vstack([F, F + V.shape[0]])  # two sheets: allowed
    assert Simulation.from_arrays(*two).n_vertices == 2 * V.shape[0]
    bad = V.copy()
    bad[5] = np.nan
    with pytest.raises(MeshError, match="1 vertices have non-finite coordinates"):
        Simulation.from_arrays(bad, F)
    assert Simulation.from_arrays(V, F).n_vertices == V.shape[0]
    # a NaN in a row no face uses is left out, not refused; two lone triangles are no soup
    spare = np.vstack([V, [np.nan, 0.0, 0.0]])
    assert Simulation.from_arrays(spare, F).n_vertices == V.shape[0]
    pair = np.vstack([np.eye(3), np.eye(3) + 5.0]), np.array([[0, 1, 2], [3, 4, 5]])
    assert Simulation.from_arrays(*pair).n_vertices == 6


def test_a_failure_at_a_lowered_time_step_names_the_changed_settings():
    # the failure named dt, the user lowered it, the run failed again and named dt again; the
    # error's cause field said dt while its message blamed the changed settings
    from cabbage.simulation import _blame

    assert _blame(Params(dt=0.04, k_split=0.5), "dt") == (
        "likely cause: dt = 0.04 (changed from the defaults: k_split = 0.5)", "dt")
    assert _blame(Params(dt=0.002, k_split=0.5), "dt") == (
        "likely cause: a setting changed from the defaults (k_split = 0.5), not dt = 0.002, "
        "below its default 0.01 already", "k_split")
    # at the default time step too: k_split and k_collapse changed, then the edges exploded
    assert _blame(Params(k_split=0.6, k_collapse=0.3), "dt") == (
        "likely cause: a setting changed from the defaults (k_split = 0.6, k_collapse = 0.3), "
        "not dt = 0.01, its default", "k_split,k_collapse")
    assert _blame(Params(dt=0.002), "dt") == ("likely cause: dt = 0.002", "dt")  # nothing else
    # settings that do not move the surface are no likelier cause
    assert _blame(Params(dt=0.002, sources="picked", shell_thickness=0.01), "dt") == (
        "likely cause: dt = 0.002 (changed from the defaults: sources = picked, "
        "shell_thickness = 0.01)", "dt")


def test_a_stall_error_says_where_what_and_which_settings():
    # a stall had step -1, check '' and cause '' although the message named k_split
    sim = Simulation.from_arrays(*make_shape("disk"), params=Params(k_split=3.0))
    with pytest.raises(SimulationError) as info:
        sim.run(max_vertices=3000)
    err = info.value
    assert err.check == "stall" and err.step == sim.step_count > 0
    assert err.cause == "k_split" and "k_split = 3.0" in str(err)


@pytest.mark.parametrize("where", ["_guard", "_count_intersections"])
def test_an_interrupt_in_the_middle_of_a_step_leaves_the_last_good_state(where):
    # Ctrl-C inside a step left the step count one ahead of the snapshot and the mesh
    # mid-step: the next step differed from a clean one, and a saved scene did not regrow it
    V, F = make_shape("disk")
    params = Params(monitor_interval=1)
    ref = Simulation.from_arrays(V, F, params=params)
    sim = Simulation.from_arrays(V, F, params=params)
    for _ in range(30):
        ref.step()
        sim.step()
    before = sim.snapshot()
    real = getattr(sim, where)

    def interrupted(*args, **kwargs):
        real(*args, **kwargs)
        raise KeyboardInterrupt

    setattr(sim, where, interrupted)
    with pytest.raises(KeyboardInterrupt):
        sim.step()
    delattr(sim, where)  # (back to the method)
    snap = sim.snapshot()
    assert sim.step_count == snap.step == before.step == 30
    assert sim.n_vertices == snap.n_vertices and np.array_equal(snap.V, before.V)
    assert len(sim.history) == 30 and sim.scene().max_steps in (None, 30)
    ref.step()
    sim.step()
    assert np.array_equal(sim.snapshot().V, ref.snapshot().V)
    assert np.array_equal(sim.snapshot().F, ref.snapshot().F)


@pytest.mark.parametrize("limits", [
    {"max_steps": float("nan")}, {"max_steps": 2.5}, {"max_steps": -1}, {"max_steps": "5"},
    {"max_vertices": float("nan")}, {"max_vertices": float("inf")}, {"max_vertices": True},
    {"max_vertices": 3},
])
def test_run_refuses_limits_that_are_not_whole_numbers(limits):
    # max_steps=nan never ended (n >= nan is always false), 2.5 ran three steps
    sim = Simulation.from_arrays(*make_shape("disk"))
    name = next(iter(limits))
    with pytest.raises(ParameterError, match=f"{name} must be a whole number"):
        sim.run(**limits)
    assert sim.step_count == 0


def test_run_takes_numpy_whole_numbers_and_params_take_numpy_scalars():
    # `for seed in np.arange(n)` fed make_shape fine and then failed in Params
    sim = Simulation.from_arrays(*make_shape("disk"), params=Params(
        seed=np.int64(3), dt=np.float64(0.01), geodesic_refresh=np.int32(5),
        collision=np.bool_(True)))
    assert type(sim.params.seed) is int and type(sim.params.collision) is bool
    assert sim.params == Params(seed=3, geodesic_refresh=5)
    sim.run(max_steps=np.int64(2))
    assert sim.step_count == 2


def test_params_take_whole_floats_for_whole_number_fields():
    # Params(seed=3.0) was accepted and the run then failed in numpy's SeedSequence;
    # geodesic_refresh=3.0 was accepted by Params and refused by Simulation
    p = Params(seed=3.0, geodesic_refresh=3.0)
    assert type(p.seed) is int and type(p.geodesic_refresh) is int and p == Params(
        seed=3, geodesic_refresh=3)
    sim = Simulation.from_arrays(*make_shape("disk"), params=p)
    sim.run(max_steps=2)
    assert sim.step_count == 2
    with pytest.raises(ParameterError, match="seed must be a whole number"):
        Params(seed=3.5)


def test_the_bending_limit_allows_its_own_bound_and_names_the_value_over_it():
    # 0.1 * 0.05 is 0.005000000000000001 in floating point: the bound itself was refused
    assert Params(bending_stiffness=0.1, dt=0.05).dt == 0.05
    assert Params(bending_stiffness=0.2, dt=0.025).dt == 0.025
    with pytest.raises(ParameterError, match=r"^bending_stiffness \* dt = 0.0055 exceeds"):
        Params(bending_stiffness=0.11, dt=0.05)
    # a ramp's end over the limit is named, not the start
    with pytest.raises(ParameterError, match=r"^bending_stiffness_end \* dt = 0.01 exceeds"):
        Params(bending_stiffness_end=0.2, dt=0.05)


def test_snapshot_arrays_are_read_only():
    # a write into the published snapshot changed what every later reader (and grow's writer)
    # saw until the next step
    sim = Simulation.from_arrays(*make_shape("disk"))
    sim.step()
    snap = sim.snapshot()
    for name in ("V", "F", "growth", "sources", "picked", "ids", "boundary_edges"):
        with pytest.raises(ValueError, match="read-only"):
            getattr(snap, name)[0] = 1
    assert sim.snapshot().V[0, 0] == snap.V[0, 0]
    assert sim.checkpoint().snapshot().V.flags.writeable is False


def test_from_arrays_refuses_bad_arrays_picks_and_params_in_one_line():
    # fractional face indices were truncated (F + 0.7 accepted as F); strings, a dict of
    # parameters and a pick that is no id raised raw numpy or attribute errors
    V, F = make_shape("disk")
    with pytest.raises(MeshError, match="whole vertex indices"):
        Simulation.from_arrays(V, F + 0.7)
    with pytest.raises(MeshError, match="array of numbers"):
        Simulation.from_arrays([["a", "b", "c"]] * len(V), F)
    with pytest.raises(ParameterError, match="picked must be vertex ids"):
        Simulation.from_arrays(V, F, picked=["a"])
    with pytest.raises(ParameterError, match="params must be a Params"):
        Simulation.from_arrays(V, F, params={"dt": 0.01})
    # whole numbers in any container or dtype are fine
    sim = Simulation.from_arrays(V, F.astype(float), picked=np.array([1, 2]))
    assert sim.picked_ids == {1, 2}
    assert Simulation.from_arrays(V, F, picked={3}).picked_ids == {3}


def test_bad_picks_vectors_and_a_caller_s_arrays_in_a_snapshot():
    # a NaN pick escaped as a raw ValueError; a vector parameter given as an array stayed an
    # array (Params == and scene writing failed); a Snapshot made the caller's arrays read-only
    from cabbage.simulation import Snapshot

    V, F = make_shape("disk")
    for bad in (float("nan"), float("inf"), 2.5):
        with pytest.raises(ParameterError, match="picked must be vertex ids"):
            Simulation.from_arrays(V, F, picked=[bad])
    p = Params(torque_center=np.array([1.0, 0.0, 0.0]), gravity_direction=[np.float64(0), 0, -1])
    assert p == Params(torque_center=(1.0, 0.0, 0.0)) and type(p.torque_center) is tuple
    assert "torque_center" in Scene(params=p).to_toml()
    V2 = V.copy()
    snap = Snapshot(V2, F, np.zeros(len(V)), np.zeros(len(V), bool), np.zeros(len(V), bool),
                    np.arange(len(V)), np.zeros((0, 2), np.int64), 0)
    V2 += 1.0  # still the caller's to change
    with pytest.raises(ValueError, match="read-only"):
        snap.V[0, 0] = 0.0


def test_a_stall_names_the_settings_changed_from_the_defaults(monkeypatch):
    # k_split = 3 is in its range but never splits on the default disk; the stall said only
    # "growth stalled", which left the user to guess the setting
    import cabbage.simulation as simulation

    monkeypatch.setattr(simulation, "STALL_STEPS", 15)
    V, F = make_shape("disk")
    sim = Simulation.from_arrays(V, F, params=Params(k_split=3.0, steepness=0.4))
    with pytest.raises(SimulationError) as info:
        sim.run(max_vertices=5000)
    text = str(info.value)
    assert text.startswith("growth stalled") and "\n" not in text
    assert "settings changed from the defaults may hold it back: " in text
    assert "k_split = 3.0" in text and "steepness = 0.4" in text


def test_picks_and_callbacks_of_the_wrong_kind_are_refused_in_one_line():
    # pick("a") raised int()'s ValueError, pick(True) picked vertex 1, callback=5 ran a step
    # and then raised TypeError
    sim = Simulation.from_arrays(*make_shape("disk"))
    for bad in ("a", True, 1.5, None):
        for call in (sim.pick, sim.unpick, sim.toggle_pick):
            with pytest.raises(ParameterError, match="a vertex id is a whole number"):
                call(bad)
    assert not sim.picked_ids and sim.events == []
    sim.pick(np.int64(1))  # a numpy id is fine
    assert sim.picked_ids == {1}
    with pytest.raises(ParameterError, match="callback must be a function"):
        sim.run(max_steps=3, callback=5)
    assert sim.step_count == 0


def test_help_on_params_gives_every_field_with_its_default_range_and_meaning():
    # help(Params) showed no field's meaning or range: they were only in field_specs()
    doc = Params.__doc__
    for name, spec in Params.field_specs().items():
        assert f"\n    {name} : default {spec.default!r}" in doc
    assert "cutoff : default 0.5; [0.01, 0.99]\n        Cutoff p of the growth curve" in doc


def test_an_unknown_params_name_is_answered_with_the_close_names():
    # Params(foo=1) raised Python's bare TypeError; replace() and from_dict() said "did you mean"
    with pytest.raises(ParameterError, match=r"unknown parameter 'cutof' \(did you mean 'cutoff'"):
        Params(cutof=0.3)
    assert Params(cutoff=0.3) == Params().replace(cutoff=0.3)
