"""The simulation step as the ordered list of SPEC section 1's stages.

``Simulation.step()`` runs, in this order (one commented line each in :meth:`Simulation._step`):
sources -> growth factors -> splits -> forces -> integration -> smoothing -> corrective collision
-> remeshing -> guards.  ``Params.method`` chooses the forces: ``shell`` (Cabbage-Shell, stretch
and bending) or ``collision`` (Cabbage-Collision, SPEC section 2: repulsion between vertices
closer than ``L0`` replaces them, :mod:`cabbage.forces.repulsion`; its spatial hash is reused
by the corrective collision).  Everything inside works in units of the rest edge length ``L0``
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
from cabbage.collision.crossing import crossing_faces, fan_tables, pair_radii, star_lengths
from cabbage.errors import MeshError, ParameterError, SimulationError
from cabbage.forces.bending import _edge_theta, add_bending_forces, hinge_vectors
from cabbage.forces.external import add_gravity, add_torque
from cabbage.forces.repulsion import add_repulsion_forces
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
from cabbage.params import Params, is_whole
from cabbage.smoothing import smooth

log = logging.getLogger("cabbage.simulation")

STAGES = ("geodesics", "split", "forces", "smoothing", "collision", "remesh", "crossing",
          "guards")

#: The crossing guard's slack for motion after the collision scan, units of L0: a vertex that
#: moved further after the scan (collision response, fold guard, a collapse) searches for its
#: close faces itself; the others use the pairs the scan recorded.
GUARD_SLACK = 0.03
#: The same for the growth of a vertex's class C radii (``half``, ``cover``) after the scan.
#: The scan records every pair within the radii plus 2 (GUARD_SLACK + GUARD_GROWTH).  The
#: split 0.03 / 0.01 leaves about a quarter fewer vertices to search than 0.02 / 0.02 on a
#: grown 30k disk (most of them moved in the collision response).
GUARD_GROWTH = 0.01
#: The mesh is renumbered along a space-filling curve (SurfaceMesh.reorder) whenever it has
#: grown by this factor since the last time: neighbourhood kernels then read memory in order.
REORDER_GROWTH = 1.1
#: Consecutive steps in which the crossing guard had to hold back every vertex before the run
#: stops with a SimulationError: the surface cannot move without crossing itself.
GUARD_STUCK_STEPS = 3


@dataclass(frozen=True)
class Snapshot:
    """An immutable copy of the simulation state, in the input's units (its arrays are
    read-only; copy one to change it).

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

    def __post_init__(self) -> None:
        # read-only: a snapshot may be shared (the published one, by every reader until the
        # next step), so a write into one must not change what the others see
        for name in ("V", "F", "growth", "sources", "picked", "ids", "boundary_edges"):
            a = getattr(self, name)
            if isinstance(a, np.ndarray) and a.flags.writeable:
                view = a.view()  # (the caller's own array stays writeable)
                view.flags.writeable = False
                object.__setattr__(self, name, view)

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
    #: Cabbage-Collision: (vertex, neighbour within L0) pairs of the growth-driving repulsion
    repulsion_pairs: int = 0
    fold_reverts: int = 0
    geodesics_refreshed: bool = False
    dt: float = 0.0
    retries: int = 0
    self_intersections: int = -1  # -1: not checked this step
    #: crossing guard: times the step was grown again, vertices held back in the accepted
    #: attempt, vertices that searched for close faces themselves, exact triangle tests
    guard_rounds: int = 0
    guard_frozen: int = 0
    guard_queried: int = 0
    guard_exact_tests: int = 0
    seconds: float = 0.0
    stage_seconds: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Checkpoint:
    """A complete, immutable copy of a simulation's state between two steps.

    :meth:`Simulation.checkpoint` takes one; :meth:`Simulation.restore` (or
    :meth:`Simulation.from_checkpoint`) goes back to it, after which the simulation grows on
    exactly -- bit for bit -- as it did from that state the first time, given the same
    parameters.  A checkpoint holds the mesh with its attributes and persistent ids, the step
    number, the parameters in effect, the geodesic cache, the scheduled events and the commands
    received so far (so :meth:`Simulation.scene` of a restored simulation reproduces the
    checkpoint's state), and what the run started from.

    Its arrays are read-only.  ``geodesic_distance`` and the initial mesh are shared with the
    other checkpoints of the same run that have the same ones, not copied: :attr:`nbytes`
    counts only the checkpoint's own arrays, :meth:`shared_arrays` lists the shared ones.

    Attributes
    ----------
    step : int
    params : Params
        The parameters the next step would use.
    V : (n, 3) float64
        Positions in units of ``L0`` (the simulation's internal units).
    F : (m, 3) int32
    ids : (n,) int64
        Persistent vertex ids.
    vcorner : (n,) int32
        One corner incident to each vertex (the mesh's own choice, kept for an exact restore).
    attr : (n, k) float64
        Per-vertex attributes, columns named by ``attr_names``.
    boundary_edges : (b, 2) int64
    L0 : float
        The rest edge length: world positions are ``V * L0``.
    """

    step: int
    params: Params
    V: np.ndarray
    F: np.ndarray
    ids: np.ndarray
    vcorner: np.ndarray
    attr: np.ndarray
    next_id: int
    attr_names: tuple[str, ...]
    split_rules: tuple[int, ...]
    collapse_rules: tuple[int, ...]
    boundary_edges: np.ndarray
    L0: float
    geodesic_distance: np.ndarray | None
    geodesic_state: tuple[int, int, int, int]  # last solve step, n at solve, changes, solves
    sources_changed: bool
    topology_changes: int
    schedule: tuple[tuple[int, tuple[dict[str, Any], ...]], ...]
    events: tuple[dict[str, Any], ...]
    history: tuple[StepStats, ...]
    first_intersection_step: int | None
    initial_arrays: tuple[np.ndarray, np.ndarray]
    initial_params: Params
    initial_picked: tuple[int, ...]
    has_boundary: bool
    origin: Any
    stuck_steps: int = 0  # consecutive steps the crossing guard froze every vertex
    nv_ordered: int = 0  # vertex count at the last memory reorder

    @property
    def n_vertices(self) -> int:
        """Number of vertices."""
        return int(self.V.shape[0])

    @property
    def nbytes(self) -> int:
        """Bytes of the checkpoint's own arrays (the shared ones not counted)."""
        return int(self.V.nbytes + self.F.nbytes + self.ids.nbytes + self.vcorner.nbytes
                   + self.attr.nbytes + self.boundary_edges.nbytes)

    def shared_arrays(self) -> tuple[np.ndarray, ...]:
        """The arrays this checkpoint may share with others of its run (geodesic distance,
        initial mesh), for a caller that counts memory once per array."""
        out = self.initial_arrays
        return out if self.geodesic_distance is None else (self.geodesic_distance, *out)

    def snapshot(self) -> Snapshot:
        """The state as :meth:`Simulation.snapshot` showed it (sources for the next step)."""
        n = self.n_vertices
        picked = self.attr[:, self.attr_names.index("picked")] > 0.5
        mode = self.params.sources
        sources = np.zeros(n, dtype=bool)
        if mode != "picked":
            sources[self.boundary_edges.ravel()] = True
        if mode != "boundary":
            sources = sources | picked
        return Snapshot(
            V=self.V * self.L0,
            F=self.F.astype(np.int64),
            growth=self.attr[:, self.attr_names.index("growth")].copy(),
            sources=sources,
            picked=picked,
            ids=self.ids,
            boundary_edges=self.boundary_edges,
            step=self.step,
        )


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
    """A growth simulation of one open surface (Cabbage-Shell or Cabbage-Collision).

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
        For a mesh without an edge of positive length.  (A closed surface with no picks is
        accepted; :meth:`run` aiming at ``max_vertices`` refuses it, see
        :meth:`nothing_grows`.)
    """

    def __init__(
        self, mesh: SurfaceMesh, params: Params | None = None, picked: Any = ()
    ) -> None:
        self.lock = threading.RLock()
        if params is not None and not isinstance(params, Params):
            raise ParameterError(
                f"params must be a Params, e.g. Params(dt=0.01) or Params(**values), got "
                f"{type(params).__name__} {params!r}"[:300])
        self._params = (params or Params()).validate()
        picked = _vertex_ids(picked)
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
        self._stuck_steps = 0  # consecutive steps the crossing guard froze every vertex
        self._nv_ordered = 0  # vertex count at the last SurfaceMesh.reorder
        #: False for a closed surface: growth then needs picked sources
        self.has_boundary = bool(_Tables(m).vb.any())
        #: scheduled events by step (see :mod:`cabbage.scene`), and the commands received so far
        self.schedule: dict[int, list[dict[str, Any]]] = {}
        self.events: list[dict[str, Any]] = []
        self.origin: Any = None  # the Scene this simulation was built from, if any
        if self._params.crossing_guard:
            n_bad = self._count_intersections()
            if n_bad:
                from cabbage.intersect import self_intersecting_faces

                # counted on the mesh as given, as `cabbage check` counts (the start's jitter
                # can add a few where faces touch); only the jitter's if it alone crosses
                given = int(self_intersecting_faces(*self._initial_arrays).sum())
                what = (f"{given} crossing faces" if given else
                        f"{n_bad} crossing faces once jittered by {self._params.jitter} L0 (its "
                        "sheets touch)")
                raise MeshError(
                    f"the initial surface has {what}; the crossing guard keeps a "
                    "surface from crossing itself but cannot undo crossings it starts with: "
                    "untangle the mesh in a modelling tool (cabbage prepare does not) or grow "
                    "it with crossing_guard = false"
                )
        self._initial_params = self._params
        self._initial_picked = [int(v) for v in picked]
        for vid in picked:
            self._set_pick(int(vid), True)
        self._snapshot = self._make_snapshot()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_arrays(
        cls, V: np.ndarray, F: np.ndarray, params: Params | None = None, picked: Any = (),
        check: bool = True,
    ) -> Simulation:
        """Start from plain arrays ``V`` (n, 3) and ``F`` (m, 3).

        Vertices that no face uses are left out; the others keep their index in ``V`` as their
        persistent id, so ``picked`` ids refer to rows of ``V`` either way.  ``check``: refuse
        what ``cabbage check`` refuses (:func:`cabbage.mesh.check.check_mesh`: non-finite
        positions, degenerate or repeated faces, non-manifold edges and vertices) and a
        triangle soup (an STL read without merging its vertices: most faces share no edge),
        with a one-line :class:`MeshError`; several pieces are allowed here.  False skips it
        for arrays already checked.
        """
        V, F = _input_arrays(V, F)
        used = np.zeros(V.shape[0] if V.ndim == 2 else 0, dtype=bool)
        if F.ndim == 2 and F.size and F.min() >= 0 and F.max() < used.size:
            used[F.ravel()] = True
        if used.size and F.size and not used.all() and used.any():
            from cabbage.mesh.check import drop_unreferenced

            V2, F2, kept = drop_unreferenced(V, F)
            if check:
                _check_arrays(V2, F2)  # the rows no face uses are left out, not checked
            sim = cls(SurfaceMesh.from_arrays(V2, F2, ids=kept), params=params, picked=picked)
            sim._initial_arrays = (V.copy(), F.copy())
            return sim
        if check:
            _check_arrays(V, F)
        return cls(SurfaceMesh.from_arrays(V, F), params=params, picked=picked)

    # ------------------------------------------------------------------ commands
    @property
    def params(self) -> Params:
        """The parameters in effect for the next step."""
        return self._params

    def set_params(self, **changes: Any) -> Params:
        """Change parameters (validated; :class:`ParameterError` names field and range).

        Takes effect from the next step and is recorded in :attr:`events`.  ``jitter`` and
        ``seed`` shape the initial surface only (applied when the simulation is made), so
        changing them later changes nothing.
        """
        new = self._params.replace(**changes)
        shell_normal_radius(new.rn_factor, new.shell_thickness, self.L0)  # in range for L0
        with self.lock:
            self._install(new)
            self.events.append({"step": self.step_count, "set": dict(changes)})
        return new

    def _install(self, new: Params) -> None:
        if new.crossing_guard and not self._params.crossing_guard:
            n_bad = self._count_intersections()
            if n_bad:
                raise ParameterError(
                    f"cannot turn the crossing guard on: the surface has {n_bad} crossing "
                    "faces already (the guard keeps a surface that does not cross from crossing)"
                )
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
        if not is_whole(vertex_id):  # pick("a") raised int()'s ValueError, pick(True) took 1
            raise ParameterError(f"a vertex id is a whole number, got {vertex_id!r}")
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

    def set_picked(self, vertex_ids: Any, on: bool = True) -> list[int]:
        """Pick (``on``) or unpick many vertices at once, recorded as one event.

        Returns
        -------
        list of int
            The ids whose state changed, ascending (ones already in that state are left out).

        Raises
        ------
        ParameterError
            Naming the first id that does not exist; nothing changes then.
        """
        with self.lock:
            m = self.mesh
            ids = np.unique(np.asarray(list(vertex_ids), dtype=np.int64))
            if ids.size == 0:
                return []
            vid = m.vid[: m.nv]
            order = np.argsort(vid, kind="stable")
            pos = np.minimum(np.searchsorted(vid, ids, sorter=order), len(vid) - 1)
            slots = order[pos]
            found = (vid[slots] == ids) & m.valive[: m.nv][slots]
            if not found.all():
                missing = int(ids[~found][0])
                raise ParameterError(f"no vertex with id {missing} (it may have been removed)")
            col = self._col["picked"]
            change = (m.attr[slots, col] > 0.5) != bool(on)
            if not change.any():
                return []
            m.attr[slots[change], col] = 1.0 if on else 0.0
            self._sources_changed = True
            changed = [int(i) for i in ids[change]]
            self.events.append({"step": self.step_count, "pick" if on else "unpick": changed})
            self._refresh_snapshot_flags()
            return changed

    def schedule_events(self, events: list[dict[str, Any]]) -> None:
        """Queue scene events (``{"step": N, "set"|"pick"|"unpick": ...}``), applied before
        step ``N + 1`` runs.

        Every event is checked first, as a scene file's ``[[schedule]]`` is (known keys, a
        whole step, parameter names and values), and nothing is queued when one is refused.

        Raises
        ------
        ParameterError
            For an event a scene file would refuse, one at a step that has already passed
            (it would never apply here, yet :meth:`scene` would replay it), or a
            ``shell_thickness`` too thick for this mesh (what ``set_params`` refuses would
            otherwise stop the run at that step).
        """
        from cabbage.params import coerce
        from cabbage.scene import check_event

        if not isinstance(events, (list, tuple)):
            raise ParameterError(
                f"events must be a list of events like {{'step': 10, 'set': {{'cutoff': 0.6}}}}, "
                f"got {type(events).__name__}")
        events = [check_event(e) for e in events]
        for e in events:
            t = e.get("set", {}).get("shell_thickness")
            t = None if t is None else coerce("shell_thickness", t)  # "none", "0.02": as set
            if t is not None:
                try:
                    shell_normal_radius(self._params.rn_factor, t, self.L0)
                except ParameterError as err:
                    raise ParameterError(f"[[schedule]] step {int(e['step'])}: {err}") from None
        with self.lock:  # (a step running meanwhile cannot make an event pass unapplied)
            for e in events:
                if e["step"] < self.step_count:
                    raise ParameterError(
                        f"[[schedule]] step {e['step']} has passed: the run is at step "
                        f"{self.step_count:,}, and an event at step N applies before step "
                        f"N + 1 runs; give a step of {self.step_count:,} or more")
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
        command received (:attr:`events`) at the step it took effect, with ``max_steps`` the
        current step count (and no ``max_vertices``), so that ``cabbage grow --scene`` stops
        where this run is now.  Before the first step it keeps the start's limits.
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
                mesh=base.mesh, mesh_data=base.mesh_data, mesh_sha256=base.mesh_sha256,
                params=self._initial_params,
                picked=list(self._initial_picked), schedule=merged,
                # a run that has not stepped keeps its start's limits
                max_vertices=base.max_vertices if not self.step_count else None,
                max_steps=base.max_steps if not self.step_count else self.step_count,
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

    def source_count(self) -> int:
        """Vertices that are growth sources now: the boundary and/or the picked ones, as
        ``Params.sources`` says."""
        with self.lock:
            return int(np.count_nonzero(self._sources(_Tables(self.mesh), self._params.sources)))

    def events_scheduled(self) -> bool:
        """Whether scheduled events are still to come (a run may grow again after them)."""
        with self.lock:
            return any(step >= self.step_count for step in self.schedule)

    def sources_scheduled(self) -> bool:
        """Whether a scheduled event still to come picks vertices or sets the source mode."""
        with self.lock:
            return any(e.get("pick") or "sources" in e.get("set", {})
                       for step, events in self.schedule.items() if step >= self.step_count
                       for e in events)

    def nothing_grows(self) -> str | None:
        """Why no growth can happen from here, or None: no vertex is a source and no scheduled
        event will make one (a closed surface with no picks, or ``sources = "picked"`` with
        none).  Splits then stop, and smoothing and the collapses slowly shrink the surface."""
        if self.mesh.nf == 1:
            return ("nothing can grow: a single triangle cannot grow (each split's new corner "
                    "is removed as an ear); start from two or more faces (a quad of two grows)")
        if self.source_count() or self.sources_scheduled():
            return None
        picked = len(self.picked_ids)
        if self._params.sources == "boundary" and not self.has_boundary and picked:
            return (f"nothing can grow: the surface is closed (it has no boundary to grow from) "
                    f"and sources = 'boundary' leaves out its {picked:,} picked "
                    f"{'vertex' if picked == 1 else 'vertices'}: set sources = 'picked' "
                    "to grow from them")
        if self._params.sources != "picked" and not self.has_boundary:
            return ("nothing can grow: the surface is closed (it has no boundary to grow from) "
                    "and no vertex is picked as a growth source")
        return (f"nothing can grow: sources = {self._params.sources!r} and no vertex is picked "
                "as a growth source")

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

    # ------------------------------------------------------------------ checkpoints
    def checkpoint(self) -> Checkpoint:
        """A complete copy of the current state (see :class:`Checkpoint`); O(n) copies."""
        with self.lock:
            m = self.mesh
            if not m.is_compact():  # never between steps; a restore needs dense arrays
                m.compact()
            n, nf = m.nv, m.nf
            g = self._geo

            def frozen(a: np.ndarray) -> np.ndarray:
                a.flags.writeable = False
                return a

            return Checkpoint(
                step=self.step_count,
                params=self._params,
                V=frozen(m.V[:n].copy()),
                F=frozen(m.F[:nf].astype(np.int32)),
                ids=frozen(m.vid[:n].copy()),
                vcorner=frozen(m.vcorner[:n].astype(np.int32)),
                attr=frozen(m.attr[:n].copy()),
                next_id=int(m.next_id),
                attr_names=tuple(m.attr_names),
                split_rules=tuple(int(r) for r in m.split_rules),
                collapse_rules=tuple(int(r) for r in m.collapse_rules),
                boundary_edges=frozen(boundary_edges_from_corners(m.F, m.O, nf)),
                L0=self.L0,
                geodesic_distance=g.distance,
                geodesic_state=(int(g.last_solve_step), int(g._n_at_solve),
                                int(g._changes_since_solve), int(g.n_solves)),
                sources_changed=bool(self._sources_changed),
                topology_changes=int(self._topology_changes),
                schedule=tuple((k, tuple(v)) for k, v in sorted(self.schedule.items())),
                events=tuple(self.events),
                history=tuple(self.history),
                first_intersection_step=self.first_intersection_step,
                initial_arrays=self._initial_arrays,
                initial_params=self._initial_params,
                initial_picked=tuple(self._initial_picked),
                has_boundary=self.has_boundary,
                origin=self.origin,
                stuck_steps=int(self._stuck_steps),
                nv_ordered=int(self._nv_ordered),
            )

    def restore(self, checkpoint: Checkpoint) -> None:
        """Go back (or over) to ``checkpoint``: its mesh, step, parameters, geodesic cache,
        schedule, commands and run origin.  Stepping on from here repeats what followed the
        checkpoint bit for bit, unless parameters or picks are changed first."""
        cp = checkpoint
        with self.lock:
            m = SurfaceMesh.from_arrays(cp.V, cp.F, ids=cp.ids)
            for name, sr, cr in zip(cp.attr_names, cp.split_rules, cp.collapse_rules,
                                    strict=True):
                m.add_attribute(name, sr, cr, 0.0)
            m.attr[: m.nv] = cp.attr
            m.vcorner[: m.nv] = cp.vcorner
            m.next_id = cp.next_id
            self.mesh = m
            self._col = {name: m.attribute_index(name) for name in m.attr_names}
            self.L0 = cp.L0
            self.step_count = cp.step
            self._params = cp.params
            g = self._geo
            g.geodesic_refresh = cp.params.geodesic_refresh
            g.geodesic_growth_tol = cp.params.geodesic_growth_tol
            g.distance = cp.geodesic_distance
            g.last_solve_step, g._n_at_solve, g._changes_since_solve, g.n_solves = (
                cp.geodesic_state)
            self._sources_changed = cp.sources_changed
            self._topology_changes = cp.topology_changes
            self.schedule = {k: list(v) for k, v in cp.schedule}
            self.events = list(cp.events)
            self.history = list(cp.history)
            self.last_stats = self.history[-1] if self.history else None
            self.first_intersection_step = cp.first_intersection_step
            self._initial_arrays = cp.initial_arrays
            self._initial_params = cp.initial_params
            self._initial_picked = list(cp.initial_picked)
            self.has_boundary = cp.has_boundary
            self.origin = cp.origin
            self._stuck_steps = cp.stuck_steps
            self._nv_ordered = cp.nv_ordered
            self._snapshot = self._make_snapshot()

    @classmethod
    def from_checkpoint(cls, checkpoint: Checkpoint) -> Simulation:
        """A new simulation at ``checkpoint`` (built from its run's start, then restored)."""
        V0, F0 = checkpoint.initial_arrays
        sim = cls.from_arrays(V0, F0, check=False, params=checkpoint.initial_params,
                              picked=checkpoint.initial_picked)
        sim.restore(checkpoint)
        return sim

    # ------------------------------------------------------------------ stepping
    def step(self) -> StepStats:
        """Advance one step.

        With ``crossing_guard`` on (the default) no state with crossing faces is accepted: when
        the checked step made faces cross, it is grown again from the same start with the
        vertices of those faces and their neighbours held back (they keep their positions and
        no remeshing touches them), until no face crosses (see :meth:`_step`).

        Raises
        ------
        SimulationError
            When a guard fails; the simulation is back at its last good state and the message
            names the step, the check and the likely cause.
        """
        with self.lock:
            self._apply_scheduled()
            # the state to roll back to: taken now, so that picks made since the last step and
            # scheduled events just applied survive a rollback or a retry
            saved = self._save()
            published = (self._snapshot, self.last_stats, self.first_intersection_step,
                         len(self.history), self._nv_ordered, self._stuck_steps,
                         self._topology_changes, self._sources_changed)
            try:
                return self._advance(saved)
            except BaseException as exc:
                # a failed step, Ctrl-C or an unexpected error in the middle of the step: the
                # simulation must not stay half-stepped (a step count ahead of its mesh, a mesh
                # mid-remesh, a snapshot of a step it no longer has).  The one rollback of
                # every failure.
                stuck = self._stuck_steps
                self._restore(saved)
                (self._snapshot, self.last_stats, self.first_intersection_step, n,
                 self._nv_ordered, self._stuck_steps, self._topology_changes,
                 self._sources_changed) = published
                if isinstance(exc, SimulationError):
                    self._stuck_steps = stuck  # (the failure's own count)
                del self.history[n:]
                self._refresh_snapshot_flags()
                raise

    def _advance(self, saved: tuple[Any, ...]) -> StepStats:
        """The body of :meth:`step` from the saved state ``saved`` (under the lock)."""
        params = self._params
        dt = params.dt
        retries = 0
        frozen: set[int] = set()
        freeze_all = False
        rounds = 0
        reuse = None
        while True:
            try:
                with np.errstate(all="ignore"):
                    stats, reuse, crossing = self._step(params, dt, frozen, freeze_all,
                                                        reuse)
                if crossing is not None:
                    # faces cross: grow the step again, holding back their vertices --
                    # unless the step blew up, which holding back does not mend
                    blown = self._guard(params, catastrophic_only=True)
                    if blown is not None:
                        raise _Blown(blown)
                    if freeze_all:
                        raise SimulationError(
                            f"step {saved[5] + 1}: faces cross even with every vertex held "
                            "back (an internal error of the crossing guard)",
                            step=saved[5] + 1, check="crossing-guard", cause="")
                    rounds += 1
                    frozen |= crossing
                    if rounds >= params.crossing_guard_rounds:
                        freeze_all = True
                    self._restore(saved)
                    continue
                problem = self._guard(params)
            except _Blown as blown:
                problem = blown.problem
                stats = None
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
                        frozen, freeze_all, rounds, reuse = set(), False, 0, None
                        continue
                    # what would have kept the sheets apart: the corrective collision,
                    # then the crossing guard, then a stiffer collision response
                    cause = ("collision" if not params.collision else "crossing_guard"
                             if not params.crossing_guard else "collision_stiffness")
                    problem = ("self-intersection",
                               f"{n_bad} faces cross even with dt = {dt:.3g}", cause)
            if problem is None:
                break
            check, detail, cause = problem
            step_no = saved[5] + 1
            text, blamed = _blame(params, cause)
            raise SimulationError(  # (step() rolls back to ``saved``)
                f"step {step_no} failed the {check} check ({detail}); rolled back to step "
                f"{saved[5]}; {text}",
                step=step_no, check=check, cause=blamed,
            )
        assert stats is not None
        self._stuck_steps = self._stuck_steps + 1 if freeze_all else 0
        if self._stuck_steps >= GUARD_STUCK_STEPS:
            step_no = saved[5] + 1
            self._stuck_steps = 0  # (kept through step()'s rollback to ``saved``)
            text, blamed = _blame(params, "dt")
            raise SimulationError(
                f"step {step_no}: the surface cannot move without crossing itself (the "
                f"crossing guard held back every vertex for {GUARD_STUCK_STEPS} steps in a "
                f"row); rolled back to step {saved[5]}; {text}",
                step=step_no, check="crossing-guard", cause=blamed,
            )
        if self.mesh.nv >= REORDER_GROWTH * self._nv_ordered:
            # keep what is near in space near in memory (see SurfaceMesh.reorder)
            self.mesh.reorder()
            self._nv_ordered = self.mesh.nv
        # publish only a state that passed every check (strict mode included)
        self._snapshot = self._make_snapshot()
        stats.retries = retries
        stats.dt = dt
        stats.guard_rounds = rounds
        if (params.monitor_interval and not params.strict
                and self.step_count % params.monitor_interval == 0):
            stats.self_intersections = self._count_intersections()
        if stats.self_intersections > 0 and self.first_intersection_step is None:
            self.first_intersection_step = self.step_count
        self.last_stats = stats
        self.history.append(stats)
        log.debug(
            "step %d: %d vertices, %d faces, %d splits, %d flips, %d collapses, "
            "%d ears, %d collision pairs, %d guard rounds, %.1f ms",
            stats.step, stats.n_vertices, stats.n_faces, stats.splits, stats.flips,
            stats.collapses, stats.ears, stats.collision_pairs, rounds, 1e3 * stats.seconds,
        )
        return stats

    def run(
        self,
        max_vertices: int | None = None,
        max_steps: int | None = None,
        callback: Callable[[StepStats], Any] | None = None,
    ) -> list[StepStats]:
        """Step until the mesh has ``max_vertices`` vertices or this call has run
        ``max_steps`` steps.

        ``max_steps`` counts the steps of this call (two calls with 5 end at step 10), where a
        scene's ``max_steps`` is the step number a run ends at.  ``callback(stats)`` is called
        after every step; returning ``False`` stops the run.

        Raises
        ------
        ParameterError
            ``max_vertices`` without ``max_steps`` where nothing can grow (``nothing_grows``).
        SimulationError
            A step failed (the state is the last good one), or, aiming at ``max_vertices``,
            the vertex count has not passed its largest in ``STALL_STEPS`` steps (growth has
            settled or the surface shrinks), so that such a run always ends.
        """
        if max_vertices is None and max_steps is None:
            raise ParameterError("run needs max_vertices or max_steps")
        if callback is not None and not callable(callback):
            raise ParameterError(f"callback must be a function of the step's stats (or None), "
                                 f"got {type(callback).__name__}")
        max_vertices = _whole("max_vertices", max_vertices, 4)
        max_steps = _whole("max_steps", max_steps, 0)
        watch = max_vertices is not None
        if watch and max_steps is None and self.mesh.nv < max_vertices:
            why = self.nothing_grows()
            if why is not None:
                todo = "" if self.picked_ids else ": pick sources, or give max_steps"
                raise ParameterError(f"{why}; max_vertices = {max_vertices:,} cannot be "
                                     f"reached{todo}")
        watch_growth = StallWatch(self.mesh.nv, self.step_count)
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
            if watch_growth.stalled(stats) and watch and not self.events_scheduled():
                peak, at = watch_growth.peak
                now = stats.n_vertices
                shrinking = (f"; it has shrunk to {now:,}: remeshing removes more than growth "
                             "adds" if now < 0.9 * peak else f"; {now:,} now")
                changed = _changed_list(self._params, "", only_dynamics=True)
                held = (f"; settings changed from the defaults may hold it back: {changed}"
                        if changed else "")
                raise SimulationError(
                    f"growth stalled: the vertex count has not passed {peak:,} (step "
                    f"{at}) in {STALL_STEPS} steps, aiming at {max_vertices:,}{shrinking}"
                    f"{held}", step=self.step_count, check="stall",
                    cause=",".join(_changed_names(self._params, "", only_dynamics=True)))
        return out

    def _sources(self, t: _Tables, mode: str) -> np.ndarray:
        m = self.mesh
        picked = m.attr[: m.nv, self._col["picked"]] > 0.5
        if mode == "boundary":
            return t.vb.copy()
        if mode == "picked":
            return picked
        return t.vb | picked

    def _step(self, p: Params, dt: float, frozen: set[int] = frozenset(),
              freeze_all: bool = False, reuse: Any = None) -> tuple[StepStats, Any, Any]:
        """One attempt at a step: the stages of SPEC section 1 in order, then the crossing guard.

        ``frozen`` (persistent ids) or ``freeze_all``: vertices held back -- they end the step
        where it started (a vertex split off in this step at the midpoint of its edge) and no
        flip or collapse changes a face with one of them.  ``reuse``: the growth factors of an
        earlier attempt at the same step (no second geodesic solve).

        Returns ``(stats, reuse, crossing)``: ``crossing`` is None when the guard is off or no
        face crosses, else the ids of the vertices to hold back in the next attempt (those of
        the crossing faces and their neighbours).  Holding back the vertices of every crossing
        pair always ends: faces whose vertices are all held back are faces of the last accepted
        state (or halves of them) where it had them, and that state had no crossing.
        """
        m = self.mesh
        clock = time.perf_counter
        t0 = clock()
        st: dict[str, float] = {}
        col = self._col
        t = _Tables(m)
        guard = p.crossing_guard
        # 1. growth sources: boundary vertices (re-assigned every step) and/or picked ones
        sources = self._sources(t, p.sources)
        m.attr[: m.nv, col["source"]] = sources
        # 2. growth factors g(v) from heat-method geodesics, refreshed when due
        refreshed = False
        interval = p.geodesic_refresh
        if p.geodesic_refresh_vertices:
            interval = max(interval, m.nv // p.geodesic_refresh_vertices)
        self._geo.geodesic_refresh = interval
        if reuse is not None:
            closeness, refreshed, geo_state, changed = reuse
            m.attr[: m.nv, col["closeness"]] = closeness
            g = self._geo
            g.distance, g.last_solve_step, g._n_at_solve, g._changes_since_solve = geo_state
            self._sources_changed = changed
        elif sources.any() and self._geo.needs_refresh(
            self.step_count, m.nv, self._sources_changed, self._topology_changes
        ):
            d = self._geo.solve(t.V, t.F, sources, self.step_count)
            m.attr[: m.nv, col["closeness"]] = normalised_closeness(d)
            refreshed = True
            self._sources_changed = False
        elif not sources.any():
            m.attr[: m.nv, col["closeness"]] = 0.0
        if guard and reuse is None:
            g = self._geo
            reuse = (m.attr[: m.nv, col["closeness"]].copy(), refreshed,
                     (g.distance, g.last_solve_step, g._n_at_solve, g._changes_since_solve),
                     self._sources_changed)
        self._topology_changes = 0
        m.attr[: m.nv, col["growth"]] = growth_factor(
            m.attr[: m.nv, col["closeness"]], p.cutoff, p.steepness
        )
        t1 = clock()
        st["geodesics"] = t1 - t0
        # 3. growth-driven edge splits (storage order, one pass)
        nv0 = m.nv
        parents: list[np.ndarray] = []
        splits = ops.mesh_split_pass(m, p.k_split, 1.0, growth="growth",
                                     parents=parents if guard else None)
        t = _Tables(m) if splits else t
        held = None
        if guard:
            # where the step started: a new vertex at the midpoint of the edge it split
            V_ref = t.V.copy()
            if splits:
                ab = parents[0]
                V_ref[nv0: nv0 + ab.shape[0]] = 0.5 * (t.V[ab[:, 0]] + t.V[ab[:, 1]])
            if freeze_all:
                held = np.ones(m.nv, dtype=np.bool_)
            elif frozen:
                held = np.isin(m.vid[: m.nv], np.fromiter(frozen, dtype=np.int64))
        t2 = clock()
        st["split"] = t2 - t1
        # 4. forces: stretch + bending, or with method "collision" the repulsion within L0
        # that replaces them (SPEC 2; its spatial hash serves stage 7 too) (+ gravity, torque)
        V = t.V
        V_start = V.copy() if p.fold_limit < np.pi else V
        force = np.zeros_like(V)
        g = m.attr[: m.nv, col["growth"]]
        grid = None  # Cabbage-Collision: the step's one spatial hash, shared with stage 7
        repulsion = 0
        if p.method == "collision":  # repulsion within L0 replaces the shell forces (SPEC 2)
            rep = add_repulsion_forces(V, g, p.growth_collision_stiffness,
                                       p.growth_collision_threshold, force)
            grid, repulsion = rep.grid, rep.n_pairs
        if p.stretch_stiffness > 0 and p.method == "shell":
            add_stretch_forces(V, t.E, 1.0, p.stretch_stiffness, force)
        kb = p.bending_at(self.step_count) if p.method == "shell" else 0.0
        if kb > 0:
            add_bending_forces(V, t.E, t.EO, kb, 1.0, force)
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
        # 7. corrective collision between vertices that share no edge; with the crossing
        # guard its scan also records the pairs of non-neighbours close enough to matter
        pairs = 0
        ptr, idx = t.ring
        pre = None
        if guard:
            half0, cover0, _ = pair_radii(*star_lengths(V, t.F, ptr, idx, fptr, fidx))
            pre = (V.copy(), m.vid[: m.nv].copy(), half0, cover0, None, None)
        if p.collision:
            res = corrective_collision(
                V, t.F, t.E, ptr, idx, fptr, fidx,
                shell_normal_radius(p.rn_factor, p.shell_thickness, self.L0), p.rt_factor,
                p.collision_stiffness, rim_spheres=p.rim_spheres,
                record=(pre[2], pre[3], 2.0 * (GUARD_SLACK + GUARD_GROWTH)) if guard else None,
                grid=grid,
            )
            V[:] = res.V_new
            pairs = res.n_pairs
            if guard:
                pre = pre[:4] + (res.recorded, res.n_recorded)
        # 7b. fold guard: a hinge may not fold past fold_limit within a step
        reverted = 0
        if p.fold_limit < np.pi:
            moved = np.zeros(m.nv, dtype=np.bool_)
            reverted = _fold_guard(V_start, V, t.E, t.EO, p.fold_limit, moved)
        if held is not None:
            V[held] = V_ref[held]
        t5 = clock()
        st["collision"] = t5 - t4
        # 8. remeshing: Delaunay flips, short-edge collapses, ear removal
        touched = np.zeros(m.nv, dtype=np.bool_) if guard else None
        flips = ops.mesh_flip_pass(m, p.flip_fold_cos, locked=held, touched=touched)
        collapses = (ops.mesh_collapse_pass(m, p.k_collapse, keep="picked", locked=held,
                                            touched=touched) if p.k_collapse else 0)
        ears = ops.mesh_ear_pass(m, touched=touched)
        if collapses or ears:
            m.compact()
        self._topology_changes += splits + collapses + ears
        t6 = clock()
        st["remesh"] = t6 - t5
        # 9. crossing guard: an exact check of the new state
        crossing = None
        report = None
        if guard:
            report = self._crossing_check(pre, touched)
            if report is not None and report.faces.any():
                crossing = self._to_hold_back(report)
        t7 = clock()
        st["crossing"] = t7 - t6
        self.step_count += 1
        stats = StepStats(
            step=self.step_count, n_vertices=m.nv, n_faces=m.nf,
            n_sources=int(sources.sum()),
            n_picked=int((m.attr[: m.nv, col["picked"]] > 0.5).sum()),
            splits=splits, flips=flips, collapses=collapses, ears=ears,
            collision_pairs=pairs, geodesics_refreshed=refreshed, dt=dt,
            fold_reverts=reverted, repulsion_pairs=repulsion,
        )
        if held is not None:
            stats.guard_frozen = int(np.count_nonzero(held))
        if report is not None:
            stats.guard_queried = report.queried
            stats.guard_exact_tests = report.exact_tests
        stats.stage_seconds = st
        stats.seconds = clock() - t0
        return stats, reuse, crossing

    def _crossing_check(self, pre: tuple[Any, ...], touched: np.ndarray) -> Any:
        """Exact crossing check of the current (compact) mesh, or None when it is not finite.

        ``pre`` = (positions at the collision scan, their ids, the class C radii ``half`` and
        ``cover`` there, the recorded pairs of non-neighbours, their counts), ``touched`` (by
        pre-remesh index): the vertices whose faces remeshing changed.  Class C of
        :mod:`cabbage.collision.crossing` takes its pairs from the scan's record, which holds
        every pair within ``half + cover`` plus 2 (``GUARD_SLACK + GUARD_GROWTH``) at the scan.
        A pair within ``half + cover`` now was within that then unless one of its vertices moved
        more than ``GUARD_SLACK`` since, or its ``half`` or ``cover`` grew by more than
        ``GUARD_GROWTH``: such a vertex, and one
        whose faces remeshing changed or whose record was full, searches for its close faces
        itself.
        """
        m = self.mesh
        n = m.nv
        V1 = m.V[:n]
        F1 = m.F[: m.nf]
        if not np.isfinite(V1).all():
            return None  # the stability guards report this
        x_pre, ids_pre, half0, cover0, rec, nrec = pre
        tables = fan_tables(F1, m.O, m.vcorner, m.valence, n, V1)
        half1, cover1, _ = pair_radii(tables[7], tables[8])
        if rec is None:  # no collision scan this step: every vertex searches
            rec = np.zeros((0, 0), dtype=np.int64)
            nrec = np.zeros(0, dtype=np.int64)
        risky, pairs = _guard_pairs(V1, m.vid[:n], x_pre, ids_pre, half0, cover0, half1,
                                    cover1, touched, rec, nrec, GUARD_SLACK, GUARD_GROWTH)
        return crossing_faces(V1, F1, m.O, m.vcorner, m.valence, pairs=pairs,
                              query=np.flatnonzero(risky), tables=tables)

    def _to_hold_back(self, report: Any) -> set[int]:
        """Ids of the vertices of the crossing faces and of their neighbours."""
        m = self.mesh
        F1 = m.F[: m.nf]
        verts = np.unique(F1[report.faces])
        E, _, _ = edges_from_corners(m.F, m.O, np.int64(m.nf))
        near = np.isin(E, verts).any(axis=1)
        verts = np.union1d(verts, E[near].ravel())
        return {int(i) for i in m.vid[verts]}

    def _guard(self, p: Params, catastrophic_only: bool = False) -> tuple[str, str, str] | None:
        """Stability guards; returns (check, detail, likely cause) or None when all pass.

        ``catastrophic_only``: only non-finite positions and exploding edges (what the crossing
        guard asks before it grows a step again: no holding back mends an explosion).
        """
        t0 = time.perf_counter()
        m = self.mesh
        bad, shortest, longest, worst = _guard_scan(m.V, m.F, np.int64(m.nv), np.int64(m.nf))
        if bad:
            return ("non-finite", f"{bad} vertices have NaN or infinite positions", "dt")
        if longest > p.max_edge:
            return ("exploding-edge",
                    f"an edge is {longest:.3g} L0 long, the limit is {p.max_edge}", "dt")
        if catastrophic_only:
            return None
        if shortest < 1e-6:
            return ("vanishing-edge", f"an edge is {shortest:.2g} L0 long",
                    "collision_stiffness")
        if not worst >= p.min_face_quality:
            # faces of quality 0.2-0.3 are ordinary in growth: a threshold raised above the
            # default is then the likelier cause than the time step
            cause = "min_face_quality" if p.min_face_quality > _DEFAULTS.min_face_quality else "dt"
            return ("degenerate-face", f"a face has quality {worst:.2g} (2r/R)", cause)
        self._guard_seconds = time.perf_counter() - t0
        return None

    def _count_intersections(self) -> int:
        from cabbage.intersect import self_intersecting_faces

        m = self.mesh
        return int(self_intersecting_faces(m.V[: m.nv], m.F[: m.nf]).sum())


def _input_arrays(V: Any, F: Any) -> tuple[np.ndarray, np.ndarray]:
    """``V`` as float64 and ``F`` as int64 arrays, or a one-line MeshError: F must hold whole
    vertex indices (a float array of them is fine, 0.7 is not truncated to 0)."""
    try:
        V = np.asarray(V, dtype=np.float64)
    except (TypeError, ValueError):
        raise MeshError("V must be an (n, 3) array of numbers (vertex positions), got "
                        f"{type(V).__name__} {str(V)[:60]}") from None
    try:
        Fa = np.asarray(F)
        if Fa.dtype.kind not in "iuf" or (Fa.dtype.kind == "f" and not (
                np.isfinite(Fa).all() and (Fa == np.round(Fa)).all()
                and (np.abs(Fa) < 2.0**62).all())):
            raise ValueError
    except (TypeError, ValueError):
        raise MeshError("F must be an (m, 3) array of whole vertex indices (rows of V), got "
                        f"{str(np.asarray(F, dtype=object).ravel()[:6])[:60]}") from None
    return V, Fa.astype(np.int64)


def _vertex_ids(picked: Any) -> list[int]:
    """``picked`` as a list of persistent vertex ids, or a one-line ParameterError."""
    if isinstance(picked, np.ndarray):
        values = list(picked.ravel())
    elif isinstance(picked, (str, bytes)):
        values = [picked]
    else:
        try:
            values = list(picked)  # any iterable: a list, a set, a generator
        except TypeError:
            values = [picked]
    out = []
    for v in values:
        if not is_whole(v):
            raise ParameterError(f"picked must be vertex ids (whole numbers), got {v!r}")
        out.append(int(v))
    return out


def _is_number(value: Any) -> bool:
    """A Python or numpy number, not a bool."""
    return not isinstance(value, (bool, np.bool_)) and isinstance(
        value, (int, float, np.integer, np.floating))


def _whole(name: str, value: Any, low: int) -> int | None:
    """``value`` (None, or a whole number of at least ``low``) as an int; ParameterError else."""
    if value is None:
        return None
    if not _is_number(value):
        raise ParameterError(f"{name} must be a whole number of at least {low}, got {value!r}")
    if not is_whole(value) or value < low:
        raise ParameterError(f"{name} must be a whole number of at least {low}, got {value}")
    return int(value)


def _check_arrays(V: np.ndarray, F: np.ndarray) -> None:
    """What :meth:`Simulation.from_arrays` refuses (see there)."""
    from cabbage.mesh.check import check_mesh

    lone = check_mesh(V, F, single_component=False).lone_faces
    if F.shape[0] >= 4 and 2 * lone > F.shape[0]:
        raise MeshError(
            f"{lone:,} of the {F.shape[0]:,} faces share no edge with another face: an "
            "unwelded triangle soup (an STL read without merging its vertices?); weld it first "
            "(cabbage.mesh.io.read_mesh does, as does cabbage prepare)")


_DEFAULTS = Params()
#: Below this many times the start's vertex count, a vertex limit may be overshot in the first
#: steps (they refine about sevenfold: 3.6-3.8 times in the first, 6.3 in two); grow and the
#: app note it.
FIRST_REFINEMENT = 7
#: Steps without a new largest vertex count after which a run aiming at ``max_vertices`` stops
#: as stalled (:meth:`Simulation.run`).
STALL_STEPS = 500
#: Most changed parameters a failure message lists.
_CHANGED_SHOWN = 6


class StallWatch:
    """The largest vertex count of a run and the step it was reached at; :meth:`stalled` says
    when ``STALL_STEPS`` steps have passed without a larger one (:meth:`Simulation.run` and
    the app stop such a run: its settings let nothing grow)."""

    def __init__(self, n_vertices: int, step: int) -> None:
        self.peak = (int(n_vertices), int(step))

    def stalled(self, stats: StepStats) -> bool:
        """Take a step's stats in; a larger count, or a step at or before the peak's (a run
        taken back to an earlier state), starts the count of steps afresh."""
        peak, at = self.peak
        if stats.n_vertices > peak or stats.step <= at:
            self.peak = (stats.n_vertices, stats.step)
            return False
        return stats.step - at >= STALL_STEPS


def _blame(params: Params, cause: str) -> tuple[str, str]:
    """``("likely cause: dt = 0.04 (changed from the defaults: ...)", "dt")``: the text and the
    names blamed (``SimulationError.cause``; several comma-separated).  When the time step is
    named but is at or below its default and other settings were changed, those are the
    likelier cause (a run at the default dt that fails after k_split was changed was blamed
    on dt; a user who lowered dt and failed again would be told to lower it again)."""
    value = getattr(params, cause)
    changed = _changed_list(params, cause, only_dynamics=True)
    if cause == "dt" and value <= _DEFAULTS.dt and changed:
        where = ("its default" if value == _DEFAULTS.dt else
                 f"below its default {_DEFAULTS.dt} already")
        names = ",".join(_changed_names(params, cause, only_dynamics=True))
        return (f"likely cause: a setting changed from the defaults ({changed}), not dt = "
                f"{value}, {where}", names)
    return f"likely cause: {cause} = {value}{_changed_note(params, cause)}", cause


def _changed_note(params: Params, cause: str) -> str:
    """``" (changed from the defaults: k_split = 0.5, ...)"``: the growth parameters of the
    run that differ from the defaults, other than the ``cause`` named and the seed; empty when
    there are none."""
    changed = _changed_list(params, cause)
    return f" (changed from the defaults: {changed})" if changed else ""


#: Parameters that choose what is computed or reported, not how the surface moves: never the
#: likelier cause of an instability.
_NOT_DYNAMICS = frozenset({
    "sources", "geodesic_refresh", "geodesic_refresh_vertices", "geodesic_growth_tol",
    "shell_thickness", "seed", "monitor_interval", "crossing_guard", "crossing_guard_rounds",
    "strict", "strict_retries", "min_face_quality", "max_edge"})


def _plain(value: Any) -> Any:
    """A parameter value comparable with ``!=`` (a direction may be a tuple, list or array)."""
    if isinstance(value, (tuple, list, np.ndarray)):
        return tuple(float(x) for x in value)
    return value


def _changed_names(params: Params, cause: str, only_dynamics: bool = False) -> list[str]:
    """The parameters that differ from the defaults, other than ``cause`` and the seed; with
    ``only_dynamics``, only those that change how the surface moves."""
    return [name for name in Params.names()
            if name not in (cause, "seed")
            and not (only_dynamics and name in _NOT_DYNAMICS)
            and _plain(getattr(params, name)) != _plain(getattr(_DEFAULTS, name))]


def _changed_list(params: Params, cause: str, only_dynamics: bool = False) -> str:
    """``k_split = 0.5, ...``: :func:`_changed_names` with their values (at most
    ``_CHANGED_SHOWN``, then how many more)."""
    changed = [f"{name} = {_plain(getattr(params, name))}"
               for name in _changed_names(params, cause, only_dynamics)]
    if not changed:
        return ""
    more = len(changed) - _CHANGED_SHOWN
    return ", ".join(changed[:_CHANGED_SHOWN]) + (f" and {more} more" if more > 0 else "")


class _Blown(Exception):
    """A step whose result failed a catastrophic stability guard (carries the problem)."""

    def __init__(self, problem: tuple[str, str, str]) -> None:
        super().__init__(problem[1])
        self.problem = problem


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


@njit(cache=True)
def _guard_pairs(V1, ids, x_pre, ids_pre, half0, cover0, half1, cover1, touched, rec, nrec,
                 slack, growth):  # fmt: skip
    # pragma: no cover - compiled
    """The crossing guard's class C input (see ``Simulation._crossing_check``).

    ``risky`` (n,): the vertices that search for their close faces themselves -- moved by
    more than ``slack`` since the scan at ``x_pre`` (ids ``ids_pre``; remeshing only removes
    vertices), their faces changed by remeshing (``touched``, by scan index), ``half`` or
    ``cover`` grown by more than ``growth``, or their record full; all of them when there was no
    scan (``rec`` with no rows).  ``pairs`` (k, 2): the recorded pairs, both ends still there,
    in current indices, row by row of the record.
    """
    n = V1.shape[0]
    n0 = ids_pre.shape[0]
    top = 0
    for i in range(n0):
        top = max(top, ids_pre[i])
    for i in range(n):
        top = max(top, ids[i])
    where = np.full(top + 1, -1, dtype=np.int64)
    for i in range(n0):
        where[ids_pre[i]] = i
    now = np.full(n0, -1, dtype=np.int64)
    risky = np.zeros(n, dtype=np.bool_)
    scanned = rec.shape[0] > 0
    room = rec.shape[1]
    s2 = slack * slack
    for i in range(n):
        b = where[ids[i]]
        now[b] = i
        dx = V1[i, 0] - x_pre[b, 0]
        dy = V1[i, 1] - x_pre[b, 1]
        dz = V1[i, 2] - x_pre[b, 2]
        risky[i] = (not scanned or dx * dx + dy * dy + dz * dz > s2 or touched[b]
                    or half1[i] - half0[b] > growth or cover1[i] - cover0[b] > growth
                    or nrec[b] > room)
    k = 0
    if scanned:
        for r in range(n0):
            if now[r] < 0:
                continue
            for j in range(min(nrec[r], room)):
                if now[rec[r, j]] >= 0:
                    k += 1
    pairs = np.empty((k, 2), dtype=np.int64)
    k = 0
    if scanned:
        for r in range(n0):
            x = now[r]
            if x < 0:
                continue
            for j in range(min(nrec[r], room)):
                y = now[rec[r, j]]
                if y >= 0:
                    pairs[k, 0] = x
                    pairs[k, 1] = y
                    k += 1
    return risky, pairs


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
