"""Cabbage-Shell: the simulation step as the ordered list of SPEC section 1's stages.

``Simulation.step()`` runs, in this order (one commented line each in :meth:`Simulation._step`):
sources -> growth factors -> splits -> forces -> integration -> smoothing -> corrective collision
-> remeshing -> guards.  Everything inside works in units of the rest edge length ``L0``
(SPEC section 0): the input is scaled so that its mean edge length is 1, and snapshots are
scaled back.

Thread safety: :meth:`Simulation.step` holds :attr:`Simulation.lock` while it works; commands
(:meth:`set_params`, :meth:`pick`, ...) take the same lock; :meth:`snapshot` returns the
immutable snapshot published at the end of the last step and never waits.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit, prange

from cabbage.collision.corrective import corrective_collision, shell_normal_radius
from cabbage.errors import MeshError, ParameterError, SimulationError
from cabbage.forces.bending import _edge_theta, add_bending_forces, hinge_vectors
from cabbage.forces.external import add_gravity, add_torque
from cabbage.forces.stretch import add_stretch_forces
from cabbage.growth import GeodesicCache, growth_factor, normalised_closeness
from cabbage.mesh import ops
from cabbage.mesh.adjacency import (
    boundary_neighbours,
    boundary_vertex_mask,
    csr_one_ring,
    csr_vertex_faces,
    vertex_normals,
)
from cabbage.mesh.surface import (
    COLLAPSE_MAX,
    COLLAPSE_MEAN,
    SPLIT_MEAN,
    SPLIT_ZERO,
    SurfaceMesh,
    boundary_edges_from_corners,
    edges_from_corners,
)
from cabbage.params import Params
from cabbage.smoothing import smooth

log = logging.getLogger("cabbage.simulation")

STAGES = ("geodesics", "split", "forces", "smoothing", "collision", "remesh", "guards")


@dataclass(frozen=True)
class Snapshot:
    """An immutable copy of the simulation state, in the input's units.

    Attributes
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    growth : (n,) float64 -- growth factor g in [0, 1]
    sources : (n,) bool -- the growth sources of the last step (boundary and/or picked)
    picked : (n,) bool -- user-picked sources
    ids : (n,) int64 -- persistent vertex ids
    boundary_edges : (b, 2) int64
    step : int
    """

    V: np.ndarray
    F: np.ndarray
    growth: np.ndarray
    sources: np.ndarray
    picked: np.ndarray
    ids: np.ndarray
    boundary_edges: np.ndarray
    step: int

    @property
    def n_vertices(self) -> int:
        """Number of vertices."""
        return int(self.V.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of faces."""
        return int(self.F.shape[0])


@dataclass
class StepStats:
    """What one step did and what it cost."""

    step: int
    n_vertices: int
    n_faces: int
    n_sources: int
    n_picked: int
    splits: int = 0
    flips: int = 0
    collapses: int = 0
    ears: int = 0
    collision_pairs: int = 0
    fold_reverts: int = 0
    geodesics_refreshed: bool = False
    dt: float = 0.0
    retries: int = 0
    self_intersections: int = -1  # -1: not checked this step
    seconds: float = 0.0
    stage_seconds: dict[str, float] = field(default_factory=dict)


class _Tables:
    """Adjacency of the current (compact) mesh, derived once per topology phase."""

    def __init__(self, m: SurfaceMesh) -> None:
        n, nf = m.nv, m.nf
        self.V = m.V[:n]
        self.F = m.F[:nf]
        self.E, self.EF, self.EO = edges_from_corners(m.F, m.O, np.int64(nf))
        self.vb = boundary_vertex_mask(self.E, self.EF, np.int64(n))
        self._n = n
        self._bnbr: np.ndarray | None = None
        self._ring: tuple[np.ndarray, np.ndarray] | None = None
        self._vf: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def bnbr(self) -> np.ndarray:
        if self._bnbr is None:
            self._bnbr = boundary_neighbours(self.E, self.EF, np.int64(self._n))
        return self._bnbr

    @property
    def ring(self) -> tuple[np.ndarray, np.ndarray]:
        if self._ring is None:
            self._ring = csr_one_ring(self.E, np.int64(self._n))
        return self._ring

    @property
    def vf(self) -> tuple[np.ndarray, np.ndarray]:
        if self._vf is None:
            self._vf = csr_vertex_faces(self.F, np.int64(self._n))
        return self._vf


class Simulation:
    """A Cabbage-Shell growth simulation of one open surface.

    Parameters
    ----------
    mesh : SurfaceMesh
        The initial surface in the caller's units (it is copied and rescaled to L0 units).
    params : Params, optional
        Defaults to ``Params()`` (the paper's values).
    picked : iterable of int, optional
        Persistent vertex ids to mark as growth sources from the start.

    Raises
    ------
    MeshError
        For a mesh without edges, or a closed surface with no way to get sources.
    """

    def __init__(
        self, mesh: SurfaceMesh, params: Params | None = None, picked: Any = ()
    ) -> None:
        self.lock = threading.RLock()
        self._params = (params or Params()).validate()
        m = mesh.copy()
        m.compact()
        self._initial_arrays = (m.V[: m.nv].copy(), m.F[: m.nf].copy())
        V = m.V[: m.nv]
        E, _, _ = edges_from_corners(m.F, m.O, np.int64(m.nf))
        lengths = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
        L0 = float(lengths.mean()) if lengths.size else 0.0
        if not (math.isfinite(L0) and L0 > 0.0):
            raise MeshError("the mesh has no edge of positive length")
        self.L0 = L0
        shell_normal_radius(self._params.rn_factor, self._params.shell_thickness, L0)  # in range
        m.V[: m.nv] /= L0
        if self._params.jitter > 0:
            # break the symmetry of a flat sheet: a seeded displacement along the normals
            Fm = m.F[: m.nf]
            fptr, fidx = csr_vertex_faces(Fm, np.int64(m.nv))
            normals = vertex_normals(m.V[: m.nv], Fm, fptr, fidx)
            rng = np.random.default_rng(self._params.seed)
            m.V[: m.nv] += self._params.jitter * rng.standard_normal(m.nv)[:, None] * normals
        for name, sr, cr in (
            ("closeness", SPLIT_MEAN, COLLAPSE_MEAN),
            ("growth", SPLIT_MEAN, COLLAPSE_MEAN),
            ("picked", SPLIT_ZERO, COLLAPSE_MAX),
            ("source", SPLIT_ZERO, COLLAPSE_MAX),
        ):
            if name not in m.attr_names:
                m.add_attribute(name, sr, cr, 0.0)
        self.mesh = m
        self._col = {name: m.attribute_index(name) for name in m.attr_names}
        self.step_count = 0
        self.first_intersection_step: int | None = None
        self.last_stats: StepStats | None = None
        self.history: list[StepStats] = []
        self._geo = GeodesicCache(
            self._params.geodesic_refresh, self._params.geodesic_growth_tol
        )
        self._sources_changed = True
        self._topology_changes = 0
        #: False for a closed surface: growth then needs picked sources
        self.has_boundary = bool(_Tables(m).vb.any())
        #: scheduled events by step (see :mod:`cabbage.scene`), and the commands received so far
        self.schedule: dict[int, list[dict[str, Any]]] = {}
        self.events: list[dict[str, Any]] = []
        self.origin: Any = None  # the Scene this simulation was built from, if any
        self._initial_params = self._params
        self._initial_picked = [int(v) for v in picked]
        for vid in picked:
            self._set_pick(int(vid), True)
        self._snapshot = self._make_snapshot()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_arrays(
        cls, V: np.ndarray, F: np.ndarray, params: Params | None = None, picked: Any = ()
    ) -> Simulation:
        """Start from plain arrays ``V`` (n, 3) and ``F`` (m, 3)."""
        return cls(SurfaceMesh.from_arrays(V, F), params=params, picked=picked)

    # ------------------------------------------------------------------ commands
    @property
    def params(self) -> Params:
        """The parameters in effect for the next step."""
        return self._params

    def set_params(self, **changes: Any) -> Params:
        """Change parameters (validated; :class:`ParameterError` names field and range).

        Takes effect from the next step and is recorded in :attr:`events`.
        """
        new = self._params.replace(**changes)
        shell_normal_radius(new.rn_factor, new.shell_thickness, self.L0)  # in range for L0
        with self.lock:
            self._install(new)
            self.events.append({"step": self.step_count, "set": dict(changes)})
        return new

    def _install(self, new: Params) -> None:
        if new.sources != self._params.sources:
            self._sources_changed = True
        self._geo.geodesic_refresh = new.geodesic_refresh
        self._geo.geodesic_growth_tol = new.geodesic_growth_tol
        self._params = new

    def _force_params(self, params: Params) -> None:
        """Install parameters WITHOUT validation (tests that force an instability)."""
        with self.lock:
            self._params = params

    def _slot(self, vertex_id: int) -> int:
        slot = self.mesh.index_of_id(int(vertex_id))
        if slot < 0:
            raise ParameterError(f"no vertex with id {vertex_id} (it may have been removed)")
        return slot

    def _set_pick(self, vertex_id: int, on: bool) -> None:
        self.mesh.attr[self._slot(vertex_id), self._col["picked"]] = 1.0 if on else 0.0
        self._sources_changed = True

    def pick(self, vertex_id: int) -> None:
        """Mark the vertex with persistent id ``vertex_id`` as a growth source."""
        with self.lock:
            self._set_pick(vertex_id, True)
            self.events.append({"step": self.step_count, "pick": [int(vertex_id)]})
            self._refresh_snapshot_flags()

    def unpick(self, vertex_id: int) -> None:
        """Remove the vertex with id ``vertex_id`` from the picked sources."""
        with self.lock:
            self._set_pick(vertex_id, False)
            self.events.append({"step": self.step_count, "unpick": [int(vertex_id)]})
            self._refresh_snapshot_flags()

    def toggle_pick(self, vertex_id: int) -> bool:
        """Toggle the pick of ``vertex_id``; returns whether it is now picked."""
        with self.lock:
            now = self.mesh.attr[self._slot(vertex_id), self._col["picked"]] < 0.5
            if now:
                self.pick(vertex_id)
            else:
                self.unpick(vertex_id)
            return bool(now)

    def clear_picks(self) -> None:
        """Drop every picked source."""
        with self.lock:
            ids = sorted(self.picked_ids)
            for vid in ids:
                self._set_pick(vid, False)
            if ids:
                self.events.append({"step": self.step_count, "unpick": ids})
            self._refresh_snapshot_flags()

    def schedule_events(self, events: list[dict[str, Any]]) -> None:
        """Queue scene events (``{"step": N, "set"|"pick"|"unpick": ...}``), applied before
        step ``N + 1`` runs."""
        with self.lock:
            for e in events:
                self.schedule.setdefault(int(e["step"]), []).append(e)

    def _apply_scheduled(self) -> None:
        for e in self.schedule.get(self.step_count, ()):
            if "set" in e:
                self._install(self._params.replace(**e["set"]))
            for vid in e.get("pick", ()):
                self._set_pick(int(vid), True)
            for vid in e.get("unpick", ()):
                self._set_pick(int(vid), False)

    def scene(self) -> Any:
        """A :class:`~cabbage.scene.Scene` that reproduces this run up to now.

        The initial surface, parameters and picks, plus every scheduled event and every
        command received (:attr:`events`) at the step it took effect.
        """
        from cabbage.scene import Scene

        with self.lock:
            base = self.origin
            if base is None:
                base = Scene(shape=None, mesh_data=self._initial_arrays)
            sched = [e for step in sorted(self.schedule) for e in self.schedule[step]]
            merged = sorted(sched + list(self.events), key=lambda e: e["step"])
            return Scene(
                shape=base.shape, shape_seed=base.shape_seed, vertices=base.vertices,
                mesh=base.mesh, mesh_data=base.mesh_data, params=self._initial_params,
                picked=list(self._initial_picked), schedule=merged,
                max_vertices=base.max_vertices, max_steps=base.max_steps,
                base_dir=base.base_dir,
            )

    @property
    def picked_ids(self) -> frozenset[int]:
        """Persistent ids of the picked sources."""
        with self.lock:
            m = self.mesh
            mask = m.attr[: m.nv, self._col["picked"]] > 0.5
            return frozenset(int(i) for i in m.vid[: m.nv][mask])

    @property
    def n_vertices(self) -> int:
        """Current number of vertices."""
        return self.mesh.nv

    # ------------------------------------------------------------------ state
    def snapshot(self) -> Snapshot:
        """The state published at the end of the last step (never blocks)."""
        return self._snapshot

    def _make_snapshot(self) -> Snapshot:
        """The current state; ``sources`` are the sources the next step will use."""
        m = self.mesh
        n, nf = m.nv, m.nf
        boundary = boundary_edges_from_corners(m.F, m.O, nf)
        picked = m.attr[:n, self._col["picked"]] > 0.5
        mode = self._params.sources
        sources = np.zeros(n, dtype=bool)
        if mode != "picked":
            sources[boundary.ravel()] = True
        if mode != "boundary":
            sources = sources | picked
        return Snapshot(
            V=m.V[:n] * self.L0,
            F=m.F[:nf].copy(),
            growth=m.attr[:n, self._col["growth"]].copy(),
            sources=sources,
            picked=picked,
            ids=m.vid[:n].copy(),
            boundary_edges=boundary,
            step=self.step_count,
        )

    def _refresh_snapshot_flags(self) -> None:
        if self._snapshot.n_vertices == self.mesh.nv:
            self._snapshot = self._make_snapshot()

    def _save(self) -> tuple[Any, ...]:
        m = self.mesh
        return (
            m.V[: m.nv].copy(), m.F[: m.nf].copy(), m.vid[: m.nv].copy(), m.attr[: m.nv].copy(),
            m.next_id, self.step_count, self._geo.distance, self._geo.last_solve_step,
            self._geo._n_at_solve, self._geo._changes_since_solve,
        )

    def _restore(self, saved: tuple[Any, ...]) -> None:
        V, F, vid, attr, next_id, step, dist, last, n_at, changes = saved
        m = SurfaceMesh.from_arrays(V, F, ids=vid)
        for name, sr, cr in zip(self.mesh.attr_names, self.mesh.split_rules,
                                self.mesh.collapse_rules, strict=True):
            m.add_attribute(name, int(sr), int(cr), 0.0)
        m.attr[: m.nv] = attr
        m.next_id = next_id
        self.mesh = m
        self.step_count = step
        g = self._geo
        g.distance, g.last_solve_step, g._n_at_solve, g._changes_since_solve = (
            dist, last, n_at, changes)

    # ------------------------------------------------------------------ stepping
    def step(self) -> StepStats:
        """Advance one step.

        Raises
        ------
        SimulationError
            When a guard fails; the simulation is back at its last good state and the message
            names the step, the check and the likely cause.
        """
        with self.lock:
            self._apply_scheduled()
            params = self._params
            # the state to roll back to: taken now, so that picks made since the last step and
            # scheduled events just applied survive a rollback or a strict-mode retry
            saved = self._save()
            dt = params.dt
            retries = 0
            while True:
                try:
                    with np.errstate(all="ignore"):
                        stats = self._step(params, dt)
                    problem = self._guard(params)
                except (FloatingPointError, ValueError, ZeroDivisionError, IndexError) as err:
                    problem = ("exception", f"{type(err).__name__}: {err}", "dt")
                    stats = None
                if problem is None and params.strict and stats is not None:
                    n_bad = self._count_intersections()
                    stats.self_intersections = n_bad
                    if n_bad:
                        if retries < params.strict_retries:
                            self._restore(saved)
                            retries += 1
                            dt *= 0.5
                            continue
                        problem = ("self-intersection",
                                   f"{n_bad} faces cross even with dt = {dt:.3g}",
                                   "collision_stiffness")
                if problem is None:
                    break
                check, detail, cause = problem
                step_no = saved[5] + 1
                self._restore(saved)
                self._refresh_snapshot_flags()
                raise SimulationError(
                    f"step {step_no} failed the {check} check ({detail}); rolled back to step "
                    f"{saved[5]}; likely cause: {cause} = {getattr(params, cause)}",
                    step=step_no, check=check, cause=cause,
                )
            assert stats is not None
            # publish only a state that passed every check (strict mode included)
            self._snapshot = self._make_snapshot()
            stats.retries = retries
            stats.dt = dt
            if (params.monitor_interval and not params.strict
                    and self.step_count % params.monitor_interval == 0):
                stats.self_intersections = self._count_intersections()
            if stats.self_intersections > 0 and self.first_intersection_step is None:
                self.first_intersection_step = self.step_count
            self.last_stats = stats
            self.history.append(stats)
            log.debug(
                "step %d: %d vertices, %d faces, %d splits, %d flips, %d collapses, "
                "%d ears, %d collision pairs, %.1f ms",
                stats.step, stats.n_vertices, stats.n_faces, stats.splits, stats.flips,
                stats.collapses, stats.ears, stats.collision_pairs, 1e3 * stats.seconds,
            )
            return stats

    def run(
        self,
        max_vertices: int | None = None,
        max_steps: int | None = None,
        callback: Callable[[StepStats], Any] | None = None,
    ) -> list[StepStats]:
        """Step until ``max_vertices`` is reached or ``max_steps`` steps ran.

        ``callback(stats)`` is called after every step; returning ``False`` stops the run.
        """
        if max_vertices is None and max_steps is None:
            raise ParameterError("run needs max_vertices or max_steps")
        if max_vertices is not None and max_vertices < 4:
            raise ParameterError(f"max_vertices must be at least 4, got {max_vertices}")
        if max_steps is not None and max_steps < 0:
            raise ParameterError(f"max_steps must be >= 0, got {max_steps}")
        out = []
        n = 0
        while True:
            if max_steps is not None and n >= max_steps:
                break
            if max_vertices is not None and self.mesh.nv >= max_vertices:
                break
            stats = self.step()
            out.append(stats)
            n += 1
            if callback is not None and callback(stats) is False:
                break
        return out

    def _sources(self, t: _Tables, mode: str) -> np.ndarray:
        m = self.mesh
        picked = m.attr[: m.nv, self._col["picked"]] > 0.5
        if mode == "boundary":
            return t.vb.copy()
        if mode == "picked":
            return picked
        return t.vb | picked

    def _step(self, p: Params, dt: float) -> StepStats:
        m = self.mesh
        clock = time.perf_counter
        t0 = clock()
        st: dict[str, float] = {}
        col = self._col
        t = _Tables(m)
        # 1. growth sources: boundary vertices (re-assigned every step) and/or picked ones
        sources = self._sources(t, p.sources)
        m.attr[: m.nv, col["source"]] = sources
        # 2. growth factors g(v) from heat-method geodesics, refreshed when due
        refreshed = False
        interval = p.geodesic_refresh
        if p.geodesic_refresh_vertices:
            interval = max(interval, m.nv // p.geodesic_refresh_vertices)
        self._geo.geodesic_refresh = interval
        if sources.any() and self._geo.needs_refresh(
            self.step_count, m.nv, self._sources_changed, self._topology_changes
        ):
            d = self._geo.solve(t.V, t.F, sources, self.step_count)
            m.attr[: m.nv, col["closeness"]] = normalised_closeness(d)
            refreshed = True
            self._sources_changed = False
        elif not sources.any():
            m.attr[: m.nv, col["closeness"]] = 0.0
        self._topology_changes = 0
        m.attr[: m.nv, col["growth"]] = growth_factor(
            m.attr[: m.nv, col["closeness"]], p.cutoff, p.steepness
        )
        t1 = clock()
        st["geodesics"] = t1 - t0
        # 3. growth-driven edge splits (storage order, one pass)
        splits = ops.mesh_split_pass(m, p.k_split, 1.0, growth="growth")
        t = _Tables(m) if splits else t
        t2 = clock()
        st["split"] = t2 - t1
        # 4. forces: stretch + bending (+ gravity, torque when on)
        V = t.V
        V_start = V.copy() if p.fold_limit < np.pi else V
        force = np.zeros_like(V)
        if p.stretch_stiffness > 0:
            add_stretch_forces(V, t.E, 1.0, p.stretch_stiffness, force)
        kb = p.bending_at(self.step_count)
        if kb > 0:
            add_bending_forces(V, t.E, t.EO, kb, 1.0, force)
        g = m.attr[: m.nv, col["growth"]]
        if p.gravity > 0:
            add_gravity(g, p.gravity, np.asarray(p.gravity_direction, dtype=float), force)
        if p.torque > 0:
            add_torque(V, g, p.torque, np.asarray(p.torque_center, dtype=float),
                       np.asarray(p.torque_axis, dtype=float), force)
        # 5. overdamped explicit Euler
        V += dt * force
        t3 = clock()
        st["forces"] = t3 - t2
        # 6. feature-aware smoothing (boundary toward neighbours' midpoint, interior ODT)
        fptr, fidx = t.vf
        if p.alpha > 0 or p.boundary_smoothing > 0:
            V[:] = smooth(V, t.F, t.vb, t.bnbr, fptr, fidx, p.alpha, p.boundary_smoothing)
        t4 = clock()
        st["smoothing"] = t4 - t3
        # 7. corrective collision between vertices that share no edge
        pairs = 0
        if p.collision:
            ptr, idx = t.ring
            res = corrective_collision(
                V, t.F, t.E, ptr, idx, fptr, fidx,
                shell_normal_radius(p.rn_factor, p.shell_thickness, self.L0), p.rt_factor,
                p.collision_stiffness, rim_spheres=p.rim_spheres,
            )
            V[:] = res.V_new
            pairs = res.n_pairs
        # 7b. fold guard: a hinge may not fold past fold_limit within a step
        reverted = 0
        if p.fold_limit < np.pi:
            moved = np.zeros(m.nv, dtype=np.bool_)
            reverted = _fold_guard(V_start, V, t.E, t.EO, p.fold_limit, moved)
        t5 = clock()
        st["collision"] = t5 - t4
        # 8. remeshing: Delaunay flips, short-edge collapses, ear removal
        flips = ops.mesh_flip_pass(m, p.flip_fold_cos)
        collapses = ops.mesh_collapse_pass(m, p.k_collapse, keep="picked") if p.k_collapse else 0
        ears = ops.mesh_ear_pass(m)
        if collapses or ears:
            m.compact()
        self._topology_changes += splits + collapses + ears
        t6 = clock()
        st["remesh"] = t6 - t5
        self.step_count += 1
        stats = StepStats(
            step=self.step_count, n_vertices=m.nv, n_faces=m.nf,
            n_sources=int(sources.sum()),
            n_picked=int((m.attr[: m.nv, col["picked"]] > 0.5).sum()),
            splits=splits, flips=flips, collapses=collapses, ears=ears,
            collision_pairs=pairs, geodesics_refreshed=refreshed, dt=dt,
            fold_reverts=reverted,
        )
        stats.stage_seconds = st
        stats.seconds = clock() - t0
        return stats

    def _guard(self, p: Params) -> tuple[str, str, str] | None:
        """Stability guards; returns (check, detail, likely cause) or None when all pass."""
        t0 = time.perf_counter()
        m = self.mesh
        bad, shortest, longest, worst = _guard_scan(m.V, m.F, np.int64(m.nv), np.int64(m.nf))
        if bad:
            return ("non-finite", f"{bad} vertices have NaN or infinite positions", "dt")
        if longest > p.max_edge:
            return ("exploding-edge",
                    f"an edge is {longest:.3g} L0 long, the limit is {p.max_edge}", "dt")
        if shortest < 1e-6:
            return ("vanishing-edge", f"an edge is {shortest:.2g} L0 long",
                    "collision_stiffness")
        if not worst >= p.min_face_quality:
            return ("degenerate-face", f"a face has quality {worst:.2g} (2r/R)", "dt")
        self._guard_seconds = time.perf_counter() - t0
        return None

    def _count_intersections(self) -> int:
        from cabbage.intersect import self_intersecting_faces

        m = self.mesh
        return int(self_intersecting_faces(m.V[: m.nv], m.F[: m.nf]).sum())


@njit(cache=True, parallel=True)
def _fold_candidates(V, E, EO, cos_limit, flag):  # pragma: no cover - compiled
    """Flag the interior edges whose hinge may be folded past the limit; returns their count.

    ``|theta| > limit`` is ``cos(theta) < cos(limit)``, tested as ``N1 . N2 < cos_limit |N1||N2|``
    on the same face normals as ``_edge_theta`` (no arctangent), with a small margin so that no
    edge the exact test would catch is missed (an exactly degenerate hinge is not flagged: its
    exact angle is NaN, which never counts as folded).  One gather per edge, in parallel.
    """
    m = E.shape[0]
    for i in prange(m):
        flag[i] = False
        d = EO[i, 1]
        if d < 0:
            continue
        _, _, _, n1x, n1y, n1z, n2x, n2y, n2z, _, _, _, _, _ = hinge_vectors(
            V, E[i, 0], E[i, 1], EO[i, 0], d)
        dot = n1x * n2x + n1y * n2y + n1z * n2z
        nn = math.sqrt((n1x * n1x + n1y * n1y + n1z * n1z) * (n2x * n2x + n2y * n2y + n2z * n2z))
        if not dot >= (cos_limit + 1e-6) * nn:
            flag[i] = True
    return np.count_nonzero(flag)


@njit(cache=True)
def _fold_revert(V0, V, E, EO, limit, flag, moved, touched, round_id):  # pragma: no cover
    """Undo this step's motion of the four vertices of every hinge folded past ``limit``.

    A hinge (interior edge with its two wings) whose dihedral angle |theta| exceeds ``limit`` and
    grew during the step gets its vertices put back to ``V0`` (their positions at the start of
    the step's motion).  Adjacent faces then never fold onto each other, which vertex-vertex
    collision cannot prevent because it ignores neighbours.  Edges are visited in order; an edge
    is tested when ``_fold_candidates`` flagged it or when one of its vertices was put back
    earlier in this round (``touched[v] == round_id``), the only way its hinge can have changed
    since the flags were computed, so a round gives the same result as testing every edge.
    Returns the number undone.
    """
    count = 0
    for i in range(E.shape[0]):
        c = EO[i, 0]
        d = EO[i, 1]
        if d < 0:
            continue
        a = E[i, 0]
        b = E[i, 1]
        if not flag[i] and not (touched[a] == round_id or touched[b] == round_id
                                or touched[c] == round_id or touched[d] == round_id):
            continue
        new = abs(_edge_theta(V, a, b, c, d))
        if not new > limit:
            continue
        old = abs(_edge_theta(V0, a, b, c, d))
        if old >= new:
            continue
        for v in (a, b, c, d):
            for k in range(3):
                V[v, k] = V0[v, k]
            moved[v] = True
            touched[v] = round_id
        count += 1
    return count


def _fold_guard(V0, V, E, EO, limit, moved, passes=3):
    """Fold guard (stage 7b): up to ``passes`` rounds of candidate flagging and exact reverts.

    Returns the number of hinges undone.  A round that undoes nothing ends the loop.
    """
    flag = np.empty(E.shape[0], dtype=np.bool_)
    touched = np.full(V.shape[0], -1, dtype=np.int64)
    cos_limit = math.cos(limit)
    total = 0
    for round_id in range(passes):
        if _fold_candidates(V, E, EO, cos_limit, flag) == 0:
            break
        r = _fold_revert(V0, V, E, EO, limit, flag, moved, touched, np.int64(round_id))
        total += r
        if r == 0:
            break
    return total


@njit(cache=True)
def _guard_scan(V, F, nv, nf):  # pragma: no cover - compiled
    """(non-finite vertex count, shortest edge, longest edge, worst face quality 2r/R)."""
    bad = 0
    for v in range(nv):
        if not (np.isfinite(V[v, 0]) and np.isfinite(V[v, 1]) and np.isfinite(V[v, 2])):
            bad += 1
    shortest = np.inf
    longest = 0.0
    worst = 1.0
    if bad:
        return bad, shortest, longest, worst
    for f in range(nf):
        i, j, k = F[f, 0], F[f, 1], F[f, 2]
        a = np.sqrt((V[j, 0] - V[k, 0]) ** 2 + (V[j, 1] - V[k, 1]) ** 2 + (V[j, 2] - V[k, 2]) ** 2)
        b = np.sqrt((V[k, 0] - V[i, 0]) ** 2 + (V[k, 1] - V[i, 1]) ** 2 + (V[k, 2] - V[i, 2]) ** 2)
        c = np.sqrt((V[i, 0] - V[j, 0]) ** 2 + (V[i, 1] - V[j, 1]) ** 2 + (V[i, 2] - V[j, 2]) ** 2)
        shortest = min(shortest, a, b, c)
        longest = max(longest, a, b, c)
        den = a * b * c
        q = (b + c - a) * (c + a - b) * (a + b - c) / den if den > 0 else 0.0
        worst = min(worst, q)
    return bad, shortest, longest, worst
