"""The crossing guard in the growth step: no accepted state has crossing faces.

Each stage that moves vertices or changes faces gets a planted near-crossing that the unguarded
step accepts and the guarded one does not; long runs of punctured tori (the hardest shape) are
checked exactly after every step; a run without close pairs is the same with the guard and
without it, bit for bit; a surface that cannot move without crossing stops with a clear
SimulationError.  The judge is always ``cabbage.intersect`` (independent of the guard).
"""

from __future__ import annotations

import numpy as np
import pytest

import cabbage.simulation as simulation
from cabbage.errors import MeshError, ParameterError, SimulationError
from cabbage.intersect import self_intersecting_faces
from cabbage.mesh.shapes import make_shape
from cabbage.params import Params
from cabbage.simulation import Simulation


def _crossing(sim: Simulation) -> int:
    m = sim.mesh
    return int(self_intersecting_faces(m.V[: m.nv], m.F[: m.nf]).sum())


def _two_sheets(gap: float = 0.2):
    """A disk and a smaller copy ``gap`` L0 above it (two pieces)."""
    V, F = make_shape("disk", seed=1)
    L = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean()
    top = V.copy()
    top[:, 2] += gap * L
    top[:, :2] *= 0.6
    return np.concatenate([V, top]), np.concatenate([F, F + len(V)])


def _push_top_sheet(V):
    """Plant: push every vertex of the upper sheet 0.3 L0 down, through the lower one."""
    top = V[:, 2] > 0.1
    V[top, 2] -= 0.3


@pytest.mark.parametrize("stage", ["forces", "smoothing", "collision"])
def test_a_stage_that_would_cross_is_held_back(monkeypatch, stage):
    V, F = _two_sheets()
    if stage == "forces":
        real = simulation.add_stretch_forces

        def planted(Vs, E, L0, k, force):
            real(Vs, E, L0, k, force)
            top = Vs[:, 2] > 0.1
            force[top, 2] -= 0.3 / Params().dt  # one Euler step moves them 0.3 L0 down

        monkeypatch.setattr(simulation, "add_stretch_forces", planted)
    elif stage == "smoothing":
        real_smooth = simulation.smooth

        def planted(*args):
            out = real_smooth(*args)
            _push_top_sheet(out)
            return out

        monkeypatch.setattr(simulation, "smooth", planted)
    else:
        real_collision = simulation.corrective_collision

        def planted(*args, **kwargs):
            res = real_collision(*args, **kwargs)
            _push_top_sheet(res.V_new)
            return res

        monkeypatch.setattr(simulation, "corrective_collision", planted)
    for guard in (False, True):
        sim = Simulation.from_arrays(V, F, params=Params(crossing_guard=guard, jitter=0.0))
        stats = sim.step()
        if guard:
            assert _crossing(sim) == 0
            assert stats.guard_rounds >= 1 and stats.guard_frozen > 0
            assert sim.step_count == 1 and sim.n_vertices > V.shape[0]  # it still grows
        else:
            assert _crossing(sim) > 0


def _flip_through_a_third_face():
    """A quad folded 90 degrees whose Delaunay flip would put its new diagonal through a small
    triangle that floats inside the fold (and touches neither of the quad's faces)."""
    a, b = [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]
    c, d = [1.0, 0.2, 0.0], [1.0, 0.0, 0.2]  # angles at c and d sum to about 314 degrees
    m = np.array([1.0, 0.1, 0.1])  # the middle of the flipped edge cd
    w = np.array([0.0, 1.0, 1.0]) / np.sqrt(2.0)
    x = np.array([1.0, 0.0, 0.0])
    tri = [m + 0.05 * (x - 0.3 * w), m + 0.05 * (-x - 0.3 * w), m + 0.05 * 0.7 * w]
    e, f = [-0.8, 0.3, 0.3], [2.8, 0.3, 0.3]  # wings at a and b: valence 4, so they may flip
    V = np.array([a, b, c, d, *tri, e, f])
    F = np.array([[0, 1, 2], [0, 3, 1], [4, 5, 6], [0, 2, 7], [0, 7, 3], [1, 8, 2], [1, 3, 8]])
    return V, F


def test_a_flip_whose_faces_would_cross_is_refused():
    V, F = _flip_through_a_third_face()
    still = dict(stretch_stiffness=0.0, bending_stiffness=0.0, alpha=0.0, boundary_smoothing=0.0,
                 collision=False, k_split=4.0, k_collapse=0.0, flip_fold_cos=-1.0, jitter=0.0,
                 sources="picked",
                 fold_limit=3.1416)
    assert not self_intersecting_faces(V, F).any()
    loose = Simulation.from_arrays(V, F, params=Params(crossing_guard=False, **still))
    stats = loose.step()
    assert stats.flips >= 1 and _crossing(loose) > 0  # the unguarded flip crosses
    safe = Simulation.from_arrays(V, F, params=Params(crossing_guard=True, **still))
    stats = safe.step()
    assert stats.guard_rounds >= 1 and _crossing(safe) == 0
    assert stats.flips < loose.last_stats.flips  # the crossing flip was not done


STILL = dict(stretch_stiffness=0.0, bending_stiffness=0.0, alpha=0.0, boundary_smoothing=0.0,
             collision=False, jitter=0.0, fold_limit=3.1416, k_collapse=0.0)


def _triangle_at(p, normal, size=0.06):
    """A small triangle centred at ``p`` in the plane normal to ``normal``."""
    normal = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(normal, u)
    return [p + size * u, p + size * (-0.5 * u + 0.87 * w), p + size * (-0.5 * u - 0.87 * w)]


def test_a_split_whose_loop_point_would_cross_is_held_at_the_midpoint():
    # two faces folded along edge (a, b); the Loop point of that edge lies 1/8 of the way to
    # the apexes' midpoint, off the surface, and a small triangle floats exactly there
    a, b = np.array([0.0, 0.0, 0.0]), np.array([4.0, 0.0, 0.0])
    c, d = np.array([2.0, 0.9, 0.9]), np.array([2.0, -0.9, 0.9])
    loop = 0.375 * (a + b) + 0.125 * (c + d)  # (2, 0, 0.225); the midpoint is (2, 0, 0)
    tri = _triangle_at(loop, [0.0, 0.0, 1.0], size=0.05)  # horizontal, around the Loop point
    V = np.array([a, b, c, d, *tri])
    F = np.array([[0, 1, 2], [0, 3, 1], [4, 5, 6]])
    assert not self_intersecting_faces(V, F).any()
    # no sources (g = 0): only edge (a, b), longer than k_split L0, splits
    params = dict(STILL, k_split=2.0, sources="picked", flip_fold_cos=1.0)
    loose = Simulation.from_arrays(V, F, params=Params(crossing_guard=False, **params))
    stats = loose.step()
    assert stats.splits == 1 and _crossing(loose) > 0
    safe = Simulation.from_arrays(V, F, params=Params(crossing_guard=True, **params))
    stats = safe.step()
    assert stats.splits == 1 and stats.guard_rounds >= 1 and _crossing(safe) == 0
    snap = safe.snapshot()
    m = snap.V[snap.ids == V.shape[0]][0]  # the new vertex, held at the midpoint of its edge
    np.testing.assert_allclose(m, 0.5 * (a + b), atol=1e-12)


def test_a_collapse_whose_faces_would_cross_is_refused():
    # two fans around a short edge (a, b), a lifted and b lowered; collapsing the edge flattens
    # them into the plane z = 0, through a small triangle tucked under a's fan
    ring = [np.array([np.cos(t), np.sin(t), 0.0]) for t in np.linspace(0, 2 * np.pi, 7)[:-1]]
    a = np.array([-0.05, 0.0, 0.1])
    b = np.array([0.05, 0.0, -0.1])  # |ab| = 0.22, under k_collapse L0
    tri = [np.array([0.35, 0.25, -0.02]), np.array([0.65, 0.25, -0.02]),
           np.array([0.5, 0.45, 0.015])]  # edges of 0.25-0.3: not collapsible
    V = np.array([a, b, *ring, *tri])
    F = np.array([[0, 2, 3], [0, 3, 4], [0, 4, 5], [0, 5, 1], [1, 5, 6], [1, 6, 7], [1, 7, 2],
                  [0, 1, 2], [8, 9, 10]])
    assert not self_intersecting_faces(V, F).any()
    params = dict(STILL, k_split=4.0, sources="picked", k_collapse=0.28, flip_fold_cos=1.0)
    loose = Simulation.from_arrays(V, F, params=Params(crossing_guard=False, **params))
    stats = loose.step()
    assert stats.collapses == 1 and _crossing(loose) > 0
    safe = Simulation.from_arrays(V, F, params=Params(crossing_guard=True, **params))
    stats = safe.step()
    assert stats.collapses == 0 and stats.guard_rounds >= 1 and _crossing(safe) == 0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [27, 63, 91])
def test_punctured_tori_never_accept_a_crossing(seed):
    """Seeds that crossed without the guard in earlier evaluations, checked every step."""
    V, F = make_shape("punctured-torus", seed=seed)
    sim = Simulation.from_arrays(V, F, params=Params(seed=seed))
    while sim.n_vertices < 3000:
        sim.step()
        assert _crossing(sim) == 0, f"step {sim.step_count}"


def test_without_close_pairs_the_guard_changes_nothing():
    V, F = make_shape("disk", seed=4)
    runs = []
    for guard in (False, True):
        sim = Simulation.from_arrays(V, F, params=Params(seed=4, crossing_guard=guard))
        stats = sim.run(max_vertices=1500)
        if guard:
            assert all(s.guard_rounds == 0 for s in stats)
        runs.append(sim.snapshot())
    assert np.array_equal(runs[0].V, runs[1].V) and np.array_equal(runs[0].F, runs[1].F)
    assert np.array_equal(runs[0].ids, runs[1].ids)


def test_picks_survive_a_step_grown_again(monkeypatch):
    V, F = _two_sheets()
    real_smooth = simulation.smooth

    def planted(*args):
        out = real_smooth(*args)
        _push_top_sheet(out)
        return out

    monkeypatch.setattr(simulation, "smooth", planted)
    sim = Simulation.from_arrays(V, F, params=Params(jitter=0.0))
    sim.pick(5)
    stats = sim.step()
    assert stats.guard_rounds >= 1
    assert 5 in sim.picked_ids and sim.step_count == 1


def test_a_surface_that_cannot_move_stops_with_a_clear_error(monkeypatch):
    V, F = _two_sheets()
    real_smooth = simulation.smooth

    def planted(*args):
        out = real_smooth(*args)
        _push_top_sheet(out)
        return out

    monkeypatch.setattr(simulation, "smooth", planted)
    monkeypatch.setattr(simulation, "GUARD_STUCK_STEPS", 2)
    sim = Simulation.from_arrays(V, F, params=Params(jitter=0.0, crossing_guard_rounds=1))
    with pytest.raises(SimulationError) as info:
        for _ in range(10):
            sim.step()
    err = info.value
    assert err.check == "crossing-guard" and "cannot move without crossing" in str(err)
    assert "\n" not in str(err)
    assert _crossing(sim) == 0  # the last good state is kept


def test_a_start_that_already_crosses_is_refused():
    V, F = _two_sheets(gap=0.05)  # the disk is not flat: the sheets cut through each other
    assert self_intersecting_faces(V, F).any()
    with pytest.raises(MeshError, match="crossing faces") as info:
        Simulation.from_arrays(V, F)
    assert "crossing_guard" in str(info.value) and "\n" not in str(info.value)
    given = int(self_intersecting_faces(V, F).sum())  # what `cabbage check` counts
    assert f"the initial surface has {given} crossing faces;" in str(info.value)
    sim = Simulation.from_arrays(V, F, params=Params(crossing_guard=False))  # allowed off
    with pytest.raises(ParameterError, match="crossing faces"):
        sim.set_params(crossing_guard=True)


def _guard_pairs_reference(V1, ids, x_pre, ids_pre, half0, cover0, half1, cover1, touched, rec,
                           nrec, slack, growth):
    """The crossing guard's class C input, the slow obvious way (numpy masks)."""
    where = np.full(int(max(ids_pre.max(initial=0), ids.max(initial=0))) + 1, -1)
    where[ids_pre] = np.arange(len(ids_pre))
    before = where[ids]
    delta = np.linalg.norm(V1 - x_pre[before], axis=1)
    risky = ((delta > slack) | touched[before] | (half1 - half0[before] > growth)
             | (cover1 - cover0[before] > growth) | (nrec[before] > rec.shape[1]))
    now = np.full(len(ids_pre), -1)
    now[before] = np.arange(len(ids))
    room = np.arange(rec.shape[1])[None, :] < np.minimum(nrec, rec.shape[1])[:, None]
    rows, cols = np.nonzero(room)
    x, y = now[rows], now[rec[rows, cols]]
    keep = (x >= 0) & (y >= 0)
    return risky, np.stack([x[keep], y[keep]], axis=1)


@pytest.mark.parametrize("seed", range(5))
def test_guard_pair_list_matches_a_slow_reference(seed):
    # a scan of n0 vertices, some removed by remeshing and the rest renumbered, positions,
    # radii and records at random; the kernel and the numpy reference agree exactly
    rng = np.random.default_rng(seed)
    n0, room = 200, 6
    ids_pre = rng.permutation(400)[:n0]
    alive = rng.random(n0) > 0.2
    ids = rng.permutation(ids_pre[alive])
    x_pre = rng.random((n0, 3))
    where = {int(i): k for k, i in enumerate(ids_pre)}
    back = np.array([where[int(i)] for i in ids])
    V1 = x_pre[back] + rng.normal(scale=0.02, size=(len(ids), 3))
    half0, cover0 = rng.random(n0), rng.random(n0)
    half1 = half0[back] + rng.normal(scale=0.01, size=len(ids))
    cover1 = cover0[back] + rng.normal(scale=0.01, size=len(ids))
    touched = rng.random(n0) < 0.1
    nrec = rng.integers(0, room + 3, n0)
    rec = rng.integers(0, n0, (n0, room))
    args = (V1, ids, x_pre, ids_pre, half0, cover0, half1, cover1, touched, rec, nrec,
            simulation.GUARD_SLACK, simulation.GUARD_GROWTH)
    risky, pairs = simulation._guard_pairs(*args)
    risky_ref, pairs_ref = _guard_pairs_reference(*args)
    assert risky.any() and not risky.all() and len(pairs)
    np.testing.assert_array_equal(risky, risky_ref)
    np.testing.assert_array_equal(pairs, pairs_ref)
    # no scan (no record): every vertex searches, no pairs
    none = (np.zeros((0, 0), dtype=np.int64), np.zeros(0, dtype=np.int64))
    risky, pairs = simulation._guard_pairs(*args[:9], *none, *args[11:])
    assert risky.all() and pairs.shape == (0, 2)
