"""The speed/accuracy trade-off of the simulation's knobs, measured (issue 4, part 4).

Three studies, all on the same seeded initial meshes (``meshes_per_topology`` of each of the
four topologies, seeds ``seed0 + i``):

1. **Knob sweeps** (:func:`knob_specs`, :func:`knob_run`).  From the defaults (or from base
   overrides such as ``method = "collision"``), one knob at a time: the geodesic refresh
   interval, the time step ``dt``, the corrective collision (off, its stiffness and its normal
   radius), the growth method, and the growth-driving collision of Cabbage-Collision (its
   stiffness and threshold, run with ``method = "collision"``; the ``method=collision`` row
   is their baseline).  Each run grows to the vertex target with
   self-intersection monitoring and records wall time per step and per run, the
   self-intersection events and the final-mesh quality metrics, like ``cabbage evaluate``.
2. **Staleness of the growth field** (:class:`GrowthStaleness`).  Between geodesic refreshes the
   growth factors are carried through splits and collapses by interpolation.  For every run of
   the refresh sweep, every ``sample_every`` steps, the carried field is compared with a fresh
   heat-method solve on the same mesh with the current boundary as sources -- the field a
   refresh in the next step would have used.  When the next step does refresh, the error that
   step actually used is 0, and it is counted as 0.
3. **Geodesic solver accuracy** (:func:`geodesic_accuracy`).  On the initial mesh and on the
   grown mesh at two sizes: the heat method (potpourri3d, the engine's default, and the own
   scipy implementation) and the edge-graph Dijkstra distance against the exact polyhedral
   geodesic distance (Mitchell-Mount-Papadimitriou, through the optional package
   ``pygeodesic``), as distance errors and as growth-factor errors, with their times.

The engine computes in float64 only; there is no single-precision mode to trade.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cabbage.atomic import atomic_write_text
from cabbage.errors import ParameterError
from cabbage.evaluate import (
    CSV_COLUMNS,
    TOPOLOGIES,
    RunSpec,
    _check_int,
    _mean,
    _one_line,
    _pyplot,
    _worker_name,
    check_overrides,
    code_version,
    prepare_out_dir,
    run_one,
    run_specs,
    write_csv_atomic,
)
from cabbage.params import PRESETS, Params, preset

#: The sweeps: knob -> values tried (the default of each is in the list and is the baseline).
KNOBS: dict[str, tuple[Any, ...]] = {
    "geodesic_refresh": (1, 2, 5, 10, 20, 50),
    "geodesic_growth_tol": (0.1, 0.3, 1.0, 10.0),
    "dt": (0.0025, 0.005, 0.01, 0.02, 0.03),
    "collision": (True, False),
    "collision_stiffness": (0.1, 0.25, 0.5, 1.0),
    "rn_factor": (0.1, 0.25, 0.5),
    "crossing_guard": (True, False),
    "method": ("shell", "collision"),
    "growth_collision_stiffness": (1.0, 2.0, 4.0),
    "growth_collision_threshold": (0.0, 0.1, 0.3),
}

#: Parameters held fixed while a knob is swept, so that its values mean what they say:
#: ``geodesic_refresh_vertices`` would otherwise lengthen the refresh interval on large meshes,
#: and the knobs of the growth-driving collision only act with the collision method.
COMPANIONS: dict[str, dict[str, Any]] = {
    "geodesic_refresh": {"geodesic_refresh_vertices": 0},
    "growth_collision_stiffness": {"method": "collision"},
    "growth_collision_threshold": {"method": "collision"},
}

#: Extra columns of ``tradeoff.csv`` (after :data:`CSV_COLUMNS`).
KNOB_COLUMNS: tuple[str, ...] = (
    "knob", "value", "growth_err_mean", "growth_err_max", "growth_err_samples",
)

#: Knobs a sweep cannot vary: the seed of every run is its mesh's seed (``seed`` column),
#: which a knob would silently replace for the jitter.  (``monitor_interval`` can be a knob:
#: the ``preview`` preset changes it too, and the ``label`` of the row says so.)
FIXED_KNOBS: dict[str, str] = {"seed": "the seeds are seed0, seed0 + 1, ... (--seed0)"}

#: Every file a study writes into its output folder (a folder holding any of them is refused).
STUDY_FILES: tuple[str, ...] = (
    "tradeoff.csv", "tradeoff.md", "geodesics.csv", "geodesics_scaling.csv",
    "tradeoff_knobs.png", "tradeoff_refresh.png", "tradeoff_geodesics.png",
)

#: Columns of ``geodesics.csv``.
GEODESIC_COLUMNS: tuple[str, ...] = (
    "topology", "seed", "stage", "vertices", "sources", "method", "seconds", "dist_max",
    "dist_err_mean", "dist_err_max", "growth_err_mean", "growth_err_max", "error",
)


# --------------------------------------------------------------------------- study 2


class GrowthStaleness:
    """Observer for :func:`cabbage.evaluate.run_one`: error of the carried growth field.

    Parameters
    ----------
    sample_every : int
        Compare every this many steps (>= 1).

    Notes
    -----
    After step ``k`` (a sampled one) the carried field ``g_k`` (the snapshot's growth, which
    step ``k + 1`` uses unless it refreshes) is compared with ``g*`` from a fresh heat-method
    solve on the snapshot mesh with its boundary vertices as sources.  After step ``k + 1``
    the sample is recorded as ``|g_k - g*|`` if that step did not refresh, else as 0.
    """

    def __init__(self, sample_every: int = 5) -> None:
        _check_int("sample_every", sample_every, 1)
        self.sample_every = sample_every
        self._pending: tuple[float, float] | None = None
        self.means: list[float] = []
        self.maxes: list[float] = []

    def __call__(self, sim: Any, stats: Any) -> None:
        from cabbage.growth import GeodesicSolver, growth_factor, normalised_closeness

        if self._pending is not None:
            mean, mx = (0.0, 0.0) if stats.geodesics_refreshed else self._pending
            self.means.append(mean)
            self.maxes.append(mx)
            self._pending = None
        if stats.step % self.sample_every:
            return
        snap = sim.snapshot()
        if snap.boundary_edges.size == 0:
            return
        p = sim.params
        d = GeodesicSolver(snap.V, snap.F).distance(np.unique(snap.boundary_edges))
        fresh = growth_factor(normalised_closeness(d), p.cutoff, p.steepness)
        err = np.abs(snap.growth - fresh)
        self._pending = (float(err.mean()), float(err.max()))

    def results(self) -> dict[str, Any]:
        """``growth_err_mean`` (mean over samples of the mean absolute error),
        ``growth_err_max`` (largest error seen), ``growth_err_samples``."""
        if not self.means:
            return {"growth_err_mean": None, "growth_err_max": None, "growth_err_samples": 0}
        return {"growth_err_mean": statistics.fmean(self.means),
                "growth_err_max": max(self.maxes), "growth_err_samples": len(self.means)}


# --------------------------------------------------------------------------- study 1


def _label(knob: str, value: Any) -> str:
    return f"{knob}={value}"


def knob_specs(
    knobs: dict[str, Sequence[Any]] | None = None,
    meshes_per_topology: int = 1,
    max_vertices: int = 3000,
    seed0: int = 1000,
    max_steps: int = 5000,
    monitor_interval: int = 10,
    presets: Sequence[str] = (),
    params: dict[str, Any] | None = None,
) -> list[RunSpec]:
    """One run per (knob value, mesh); the baseline (all defaults) is run once per mesh.

    Parameters
    ----------
    knobs : dict, optional
        Knob name -> values (default :data:`KNOBS`); names are :class:`Params` fields.
    meshes_per_topology : int
        Initial meshes of each topology (seeds ``seed0``, ``seed0 + 1``, ...).
    max_vertices, max_steps, monitor_interval
        As in :func:`cabbage.evaluate.benchmark_specs`.
    seed0 : int
        First seed.
    presets : sequence of str
        Names in :data:`PRESETS` to run as whole parameter sets too (label ``preset:NAME``).
    params : dict, optional
        Base overrides of every run (e.g. ``{"method": "collision"}``): the baseline is
        ``Params`` with them, and each knob changes one value from there.  Not ``seed`` (see
        :func:`cabbage.evaluate.check_overrides`); a ``monitor_interval`` applies to every run.

    Returns
    -------
    list of RunSpec
        ``label`` is ``"default"`` for the baseline, else ``"knob=value"``; ``params`` holds
        the base overrides, the knob and its :data:`COMPANIONS`.  A knob at the baseline's
        value is not run again (``growth_collision_stiffness=2`` is the ``method=collision``
        setting).
    """
    knobs = dict(KNOBS if knobs is None else knobs)
    _check_int("meshes_per_topology", meshes_per_topology, 1)
    _check_int("max_vertices", max_vertices, 4)
    _check_int("seed0", seed0, 0)
    base = dict(params or {})
    # a base monitor_interval is fine here: the study's files record the overrides, and every
    # run, the baseline's included, uses it (RunSpec.make_params lets an override win)
    check_overrides(base, names=("seed",))
    # what the baseline runs use (validated): the spec's monitoring, unless overridden
    defaults = Params().replace(**{"monitor_interval": monitor_interval, **base})
    variants: list[tuple[str, tuple[tuple[str, Any], ...]]] = [
        ("default", tuple(sorted(base.items())))]
    for knob, values in knobs.items():
        if knob not in Params.names():
            raise ParameterError(f"unknown knob {knob!r}; knobs are Params fields: "
                                 f"{', '.join(Params.names())}")
        if knob in FIXED_KNOBS:
            raise ParameterError(f"{knob} cannot be a knob: {FIXED_KNOBS[knob]}")
        companions = COMPANIONS.get(knob, {})
        for value in values:
            fixed = {**base, **companions, knob: value}
            checked = Params().replace(**fixed)  # validates
            if getattr(checked, knob) == getattr(defaults, knob):
                # the baseline's value: run as the baseline (or, for the knobs of the
                # collision method, as the method=collision setting)
                continue
            fixed[knob] = getattr(checked, knob)
            variants.append((_label(knob, fixed[knob]), tuple(sorted(fixed.items()))))
    for name in presets:
        changes = {**base, **preset(name)}  # refuses an unknown name
        Params().replace(**changes)  # validates
        variants.append((f"preset:{name}", tuple(sorted(changes.items()))))
    meshes = [(t, seed0 + j * len(TOPOLOGIES) + i) for j in range(meshes_per_topology)
              for i, t in enumerate(TOPOLOGIES)]
    specs = []
    for label, params in variants:
        for topology, seed in meshes:
            specs.append(RunSpec(len(specs), topology, seed, max_vertices, max_steps,
                                 monitor_interval, params, label))
    return specs


def knob_run(spec: RunSpec) -> dict[str, Any]:
    """:func:`cabbage.evaluate.run_one` plus the knob columns; refresh-sweep runs (and the
    baseline) also measure the growth-field staleness (:class:`GrowthStaleness`)."""
    knob, _, _ = spec.label.partition("=")
    value = dict(spec.params).get(knob, "")
    if spec.label.startswith("preset:"):
        knob, value = "preset", spec.label.partition(":")[2]
    observer = None
    if knob in ("default", "geodesic_refresh", "geodesic_growth_tol", "preset"):
        observer = GrowthStaleness(5)
    row = run_one(spec, observer=observer)
    row["knob"] = knob
    row["value"] = value
    return row


# --------------------------------------------------------------------------- study 3


def _exact_distance(V: np.ndarray, F: np.ndarray, sources: np.ndarray) -> np.ndarray:
    import pygeodesic.geodesic as pg

    algo = pg.PyGeodesicAlgorithmExact(np.ascontiguousarray(V, dtype=np.float64),
                                       np.ascontiguousarray(F, dtype=np.int32))
    d, _ = algo.geodesicDistances(np.asarray(sources, dtype=np.int32), None)
    return np.asarray(d, dtype=np.float64)


def _dijkstra_distance(V: np.ndarray, F: np.ndarray, sources: np.ndarray) -> np.ndarray:
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    from cabbage.mesh.adjacency import edge_table

    E = edge_table(F, V.shape[0]).E
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    n = V.shape[0]
    g = sp.csr_matrix((w, (E[:, 0], E[:, 1])), shape=(n, n))
    return dijkstra(g, directed=False, indices=sources, min_only=True)


def _compare(V: np.ndarray, F: np.ndarray, sources: np.ndarray, params: Params,
             base: dict[str, Any]) -> list[dict[str, Any]]:
    from cabbage.growth import GeodesicSolver, growth_factor, normalised_closeness

    def g_of(d: np.ndarray) -> np.ndarray:
        return growth_factor(normalised_closeness(d), params.cutoff, params.steepness)

    methods: list[tuple[str, Any]] = [
        ("exact (MMP, pygeodesic)", lambda: _exact_distance(V, F, sources)),
        ("heat, potpourri3d",
         lambda: GeodesicSolver(V, F, backend="potpourri3d").distance(sources)),
        ("heat, own scipy", lambda: GeodesicSolver(V, F, backend="scipy").distance(sources)),
        ("Dijkstra on edges", lambda: _dijkstra_distance(V, F, sources)),
    ]
    results = []
    for name, fn in methods:
        row = dict(base, method=name, vertices=int(V.shape[0]), sources=int(sources.size))
        t = time.process_time()
        try:
            d = fn()
            row["seconds"] = time.process_time() - t
            row["_d"] = d
        except Exception as err:  # pygeodesic missing or refusing the mesh
            row["error"] = _one_line(err)
        results.append(row)
    ref = results[0].get("_d")
    if ref is None:  # no exact reference: compare against potpourri3d's heat method
        ref = results[1].get("_d")
    if ref is not None:
        scale = float(ref.max())
        g_ref = g_of(ref)
        for row in results:
            d = row.pop("_d", None)
            if d is None:
                continue
            err = np.abs(d - ref) / scale
            gerr = np.abs(g_of(d) - g_ref)
            row.update(dist_max=float(d.max()), dist_err_mean=float(err.mean()),
                       dist_err_max=float(err.max()), growth_err_mean=float(gerr.mean()),
                       growth_err_max=float(gerr.max()))
    for row in results:
        row.pop("_d", None)
    return results


def geodesic_accuracy(spec: RunSpec) -> dict[str, Any]:
    """Solver comparison on one initial mesh and its grown states (a dask task).

    The mesh grows with default parameters; comparisons are made on the initial mesh, after
    the growth passes ``spec.max_vertices // 3`` vertices, and at ``spec.max_vertices``.
    Distances are in the simulation's units (the mesh is rescaled so its mean initial edge
    length is 1).  Sources are the boundary vertices.

    Returns
    -------
    dict
        ``{"rows": [...]}`` with one row per (stage, method), keyed by
        :data:`GEODESIC_COLUMNS`, plus ``failed``/``error`` when growing failed.
    """
    from cabbage.mesh.shapes import make_shape
    from cabbage.simulation import Simulation

    rows: list[dict[str, Any]] = []
    out: dict[str, Any] = {"run": spec.index, "label": spec.label, "failed": 0, "error": "",
                           "rows": rows, "worker": _worker_name()}
    try:
        params = spec.make_params()
        V, F = make_shape(spec.topology, seed=spec.seed)
        sim = Simulation.from_arrays(V, F, params)
        targets = [("initial", 0), (f"mid-growth (>= {spec.max_vertices // 3} vertices)",
                                    spec.max_vertices // 3),
                   (f"final (>= {spec.max_vertices} vertices)", spec.max_vertices)]
        for stage, target in targets:
            if target:
                sim.run(max_vertices=target, max_steps=spec.max_steps)
            snap = sim.snapshot()
            Vs = snap.V / sim.L0
            src = np.unique(snap.boundary_edges)
            base = {"topology": spec.topology, "seed": spec.seed, "stage": stage}
            rows.extend(_compare(Vs, snap.F, src, params, base))
    except Exception as err:
        out.update(failed=1, error=_one_line(err))
    return out


#: Columns of ``geodesics_scaling.csv``.
SCALING_COLUMNS: tuple[str, ...] = (
    "topology", "seed", "vertices", "sources", "method", "seconds", "dist_err_mean",
    "dist_err_max",
)


def geodesic_scaling(sizes: Sequence[int] = (3000, 10000, 30000),
                     topology: str = "punctured-torus", seed: int = 5) -> list[dict[str, Any]]:
    """Heat method and Dijkstra against the exact distance on finer and finer initial meshes.

    The grown meshes of :func:`geodesic_accuracy` are all near 3,000 vertices; this shows how
    the errors and the CPU cost per solve change with resolution on one isotropic initial
    surface (``make_shape(topology, seed, vertices=n)``), sources on its boundary.

    Returns
    -------
    list of dict
        One row per (size, method), keyed by :data:`SCALING_COLUMNS`; ``seconds`` is CPU time
        of build and solve, errors are relative to the largest exact distance.
    """
    from cabbage.growth import GeodesicSolver
    from cabbage.mesh.adjacency import edge_table
    from cabbage.mesh.shapes import make_shape

    rows = []
    for n in sizes:
        V, F = make_shape(topology, seed=seed, vertices=int(n))
        et = edge_table(F, V.shape[0])
        src = np.unique(et.E[et.EF[:, 1] < 0])
        found = {}
        for name in ("exact (MMP, pygeodesic)", "heat, potpourri3d", "Dijkstra on edges"):
            t = time.process_time()
            if name.startswith("exact"):
                d = _exact_distance(V, F, src)
            elif name.startswith("heat"):
                d = GeodesicSolver(V, F, backend="potpourri3d").distance(src)
            else:
                d = _dijkstra_distance(V, F, src)
            found[name] = (d, time.process_time() - t)
        ref = found["exact (MMP, pygeodesic)"][0]
        for name, (d, sec) in found.items():
            err = np.abs(d - ref) / float(ref.max())
            rows.append({"topology": topology, "seed": seed, "vertices": int(V.shape[0]),
                         "sources": int(src.size), "method": name, "seconds": sec,
                         "dist_err_mean": float(err.mean()), "dist_err_max": float(err.max())})
    return rows


# --------------------------------------------------------------------------- reporting


def _group(rows: Sequence[dict[str, Any]], key: str) -> dict[Any, list[dict[str, Any]]]:
    out: dict[Any, list[dict[str, Any]]] = {}
    for r in rows:
        out.setdefault(r[key], []).append(r)
    return out


def knob_table(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (knob, value): means over meshes, and time relative to the baseline.

    Returns
    -------
    list of dict
        Keys ``label``, ``knob``, ``value``, ``runs``, ``failed``, ``self_intersection`` (runs
        with an event), ``steps``, ``ms_per_step`` and ``seconds`` (per run) in CPU time,
        ``speedup_step`` and ``speedup_run`` (baseline CPU time / this CPU time, > 1 is
        faster), ``wall_seconds`` and ``geodesic_seconds`` (wall, per run), ``geodesic_solves``,
        ``face_quality_mean``, ``dihedral_sq_mean``, ``valence_mean``, ``growth_err_mean``,
        ``growth_err_max``, ``crossing_faces`` (mean final self-intersecting faces).
    """
    groups = _group(rows, "label")
    base = [r for r in groups.get("default", []) if not r.get("failed")]
    base_step = _mean(r.get("cpu_seconds_per_step") for r in base)
    base_run = _mean(r.get("cpu_seconds") for r in base)
    table = []
    for label, group in groups.items():
        ok = [r for r in group if not r.get("failed")]
        sps = _mean(r.get("cpu_seconds_per_step") for r in ok)
        secs = _mean(r.get("cpu_seconds") for r in ok)
        errs = [r.get("growth_err_max") for r in group if r.get("growth_err_max") is not None]
        table.append({
            "label": label, "knob": group[0].get("knob"), "value": group[0].get("value"),
            "runs": len(group), "failed": sum(int(r.get("failed") or 0) for r in group),
            "self_intersection": sum(int(r.get("self_intersection") or 0) for r in group),
            "crossing_faces": _mean(r.get("final_self_intersecting_faces") for r in group),
            "steps": _mean(r.get("steps") for r in ok),
            "ms_per_step": None if sps is None else 1e3 * sps,
            "seconds": secs,
            "wall_seconds": _mean(r.get("seconds") for r in ok),
            "geodesic_seconds": _mean(r.get("t_geodesics") for r in ok),
            "speedup_step": base_step / sps if base_step and sps else None,
            "speedup_run": base_run / secs if base_run and secs else None,
            "geodesic_solves": _mean(r.get("geodesic_solves") for r in ok),
            "face_quality_mean": _mean(r.get("face_quality_mean") for r in ok),
            "dihedral_sq_mean": _mean(r.get("dihedral_sq_mean") for r in ok),
            "valence_mean": _mean(r.get("valence_mean") for r in ok),
            "growth_err_mean": _mean(r.get("growth_err_mean") for r in group),
            "growth_err_max": max(errs) if errs else None,
        })
    order = {k: i for i, k in enumerate(["default", *KNOBS, "preset"])}
    table.sort(key=lambda t: (order.get(t["knob"], 99), str(type(t["value"])),
                              t["value"] if t["value"] != "" else 0))
    return table


def _f(value: Any, digits: int = 3) -> str:
    if value is None or value == "":
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def tradeoff_markdown(rows: Sequence[dict[str, Any]], geo_rows: Sequence[dict[str, Any]],
                      meta: dict[str, Any] | None = None,
                      scaling: Sequence[dict[str, Any]] = ()) -> str:
    """The study as markdown tables (knob sweep, geodesic solvers, solver scaling)."""
    lines = ["# Speed/accuracy trade-off", ""]
    for key, value in (meta or {}).items():
        lines.append(f"- {key}: {value}")
    lines += ["", "## Knob sweep", "",
              "Means over the meshes (failed runs left out of times and quality). Times are "
              "CPU seconds of the worker process, which other jobs on a shared machine disturb "
              "far less than wall time; speed-up = baseline CPU time / this CPU time. "
              "Self-int. = runs with any self-intersection event (checked every monitor "
              "interval and on the final mesh). g err = growth-field error from carrying g "
              "between geodesic refreshes (mean |g - g_fresh| over samples; max over all).", "",
              "| setting | runs | failed | self-int. | crossing faces | steps | CPU ms/step | "
              "speed-up/step | CPU s/run | speed-up/run | geodesic solves | face quality | "
              "mean θ² | valence | g err mean | g err max |",
              "|---" * 16 + "|"]
    for t in knob_table(rows):
        lines.append(
            f"| {t['label']} | {t['runs']} | {t['failed']} | {t['self_intersection']} | "
            f"{_f(t['crossing_faces'])} | {_f(t['steps'])} | {_f(t['ms_per_step'])} | "
            f"{_f(t['speedup_step'], 2)} | {_f(t['seconds'])} | {_f(t['speedup_run'], 2)} | "
            f"{_f(t['geodesic_solves'])} | {_f(t['face_quality_mean'])} | "
            f"{_f(t['dihedral_sq_mean'])} | {_f(t['valence_mean'])} | "
            f"{_f(t['growth_err_mean'], 2)} | {_f(t['growth_err_max'], 2)} |"
        )
    bad = [r for r in rows if r.get("failed")]
    if bad:
        lines += ["", "Failed runs:", ""]
        lines += [f"- {r['label']}, {r['topology']} seed {r['seed']}: {r['error']}" for r in bad]
    if geo_rows:
        lines += ["", "## Geodesic distance: heat method against the exact distance", "",
                  "Distances from the boundary vertices, in units of the initial mean edge "
                  "length; errors relative to the largest exact distance; growth error = "
                  "|g(method) - g(exact)| with the default growth curve. Means over meshes.", "",
                  "| mesh state | vertices | method | CPU s | dist err mean | dist err max | "
                  "g err mean | g err max |", "|---" * 8 + "|"]
        keyed: dict[tuple[str, str], list[dict[str, Any]]] = {}
        for r in geo_rows:
            keyed.setdefault((r["stage"], r["method"]), []).append(r)
        for (stage, method), group in keyed.items():
            lines.append(
                f"| {stage} | {_f(_mean(r.get('vertices') for r in group), 4)} | {method} | "
                f"{_f(_mean(r.get('seconds') for r in group))} | "
                f"{_f(_mean(r.get('dist_err_mean') for r in group))} | "
                f"{_f(_mean(r.get('dist_err_max') for r in group))} | "
                f"{_f(_mean(r.get('growth_err_mean') for r in group))} | "
                f"{_f(_mean(r.get('growth_err_max') for r in group))} |"
            )
        errs = sorted({r["error"] for r in geo_rows if r.get("error")})
        if errs:
            lines += ["", "Solver errors: " + "; ".join(errs)]
    if scaling:
        lines += ["", "Finer initial meshes (one isotropic surface, boundary sources):", "",
                  "| vertices | method | CPU s | dist err mean | dist err max |",
                  "|---|---|---|---|---|"]
        lines += [f"| {r['vertices']} | {r['method']} | {_f(r['seconds'])} | "
                  f"{_f(r['dist_err_mean'])} | {_f(r['dist_err_max'])} |" for r in scaling]
    lines.append("")
    return "\n".join(lines)


def plot_tradeoff(rows: Sequence[dict[str, Any]], geo_rows: Sequence[dict[str, Any]],
                  out_dir: str | os.PathLike[str], prefix: str = "tradeoff_") -> list[Path]:
    """``{prefix}knobs.png`` (time per step and per run against quality for every knob),
    ``{prefix}refresh.png`` (refresh interval vs growth-field error and time) and
    ``{prefix}geodesics.png`` (solver error vs time).  Empty list without matplotlib."""
    plt = _pyplot()
    if plt is None:
        return []
    out = Path(out_dir)
    paths = []
    table = knob_table(rows)
    base = next((t for t in table if t["label"] == "default"), None)
    # numeric knobs only (the method is a choice, in the table); a knob whose companions
    # change the method is drawn against the baseline of that method
    knobs = [k for k in KNOBS if any(t["knob"] == k for t in table)
             and all(isinstance(v, (int, float)) for v in KNOBS[k])]
    if knobs and base is not None:
        fig, axes = plt.subplots(3, len(knobs), figsize=(3.2 * len(knobs), 8.5), squeeze=False)
        for j, knob in enumerate(knobs):
            pts = [t for t in table if t["knob"] == knob]
            default_value = getattr(Params(), knob)
            own = COMPANIONS.get(knob, {}).get("method")
            ref = next((t for t in table if t["label"] == _label("method", own)), base) \
                if own else base
            pts.append(dict(ref, value=default_value))
            pts.sort(key=lambda t: float(t["value"]))
            xs = [float(t["value"]) for t in pts]
            ax = axes[0, j]
            ax.plot(xs, [t["ms_per_step"] for t in pts], "o-", label="CPU ms / step")
            ax2 = ax.twinx()
            ax2.plot(xs, [t["seconds"] for t in pts], "s--", color="tab:orange",
                     label="CPU s / run")
            ax2.set_ylim(bottom=0.0)
            ax.set_title(knob, fontsize=10)
            ax.set_ylabel("CPU ms / step", fontsize=8)
            ax2.set_ylabel("CPU s / run", fontsize=8, color="tab:orange")
            ax = axes[1, j]
            ax.plot(xs, [t["face_quality_mean"] for t in pts], "o-", label="face quality")
            ax.set_ylabel("face quality", fontsize=8)
            ax2 = ax.twinx()
            ax2.plot(xs, [t["dihedral_sq_mean"] for t in pts], "s--", color="tab:green")
            ax2.set_ylabel("mean θ²", fontsize=8, color="tab:green")
            ax = axes[2, j]
            ax.bar([str(t["value"]) for t in pts], [t["self_intersection"] for t in pts],
                   color="tab:red")
            ax.set_ylabel("runs with crossing faces", fontsize=8)
            ax.set_xlabel(knob, fontsize=8)
            axes[0, j].set_ylim(bottom=0.0)
            ax2.set_ylim(0.0, max(0.2, 1.2 * max(t["dihedral_sq_mean"] or 0.0 for t in pts)))
            axes[1, j].set_ylim(0.9, 0.97)
            for ax in axes[:2, j]:
                if knob in ("geodesic_refresh", "geodesic_growth_tol", "dt"):
                    ax.set_xscale("log")
                ax.set_xticks(xs, [str(t["value"]) for t in pts], fontsize=7)
                ax.minorticks_off()
                ax.axvline(float(default_value), color="grey", lw=0.8, ls=":")
        fig.tight_layout()
        p = out / f"{prefix}knobs.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    refresh = [t for t in table if t["knob"] == "geodesic_refresh"]
    if refresh and base is not None:
        pts = sorted(refresh + [dict(base, value=Params().geodesic_refresh)],
                     key=lambda t: float(t["value"]))
        xs = [float(t["value"]) for t in pts]
        fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 3.8))
        ax.plot(xs, [t["growth_err_mean"] for t in pts], "o-", label="mean |g - g_fresh|")
        ax.plot(xs, [t["growth_err_max"] for t in pts], "^-", label="max |g - g_fresh|")
        heat = [r for r in geo_rows if r["method"] == "heat, potpourri3d"
                and str(r["stage"]).startswith("final") and r.get("growth_err_mean") is not None]
        if heat:
            ax.axhline(_mean(r["growth_err_mean"] for r in heat), color="tab:blue", ls=":",
                       label="heat method vs exact, mean")
            ax.axhline(_mean(r["growth_err_max"] for r in heat), color="tab:orange", ls=":",
                       label="heat method vs exact, max")
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=1e-3)
        ax.set_ylim(bottom=0.0)
        ax.set_xticks(xs, [str(t["value"]) for t in pts])
        ax.minorticks_off()
        ax.set_xlabel("geodesic_refresh (steps)")
        ax.set_ylabel("growth-factor error")
        ax.legend(fontsize=7, loc="lower right")
        ax.set_title("error of carrying g between refreshes", fontsize=10)
        bx.plot(xs, [t["ms_per_step"] for t in pts], "s-", color="tab:grey",
                label="CPU ms / step")
        bx.set_xscale("log")
        bx.set_xticks(xs, [str(t["value"]) for t in pts])
        bx.minorticks_off()
        bx.set_ylim(bottom=0.0)
        bx.set_xlabel("geodesic_refresh (steps)")
        bx.set_ylabel("CPU ms / step")
        bx2 = bx.twinx()
        bx2.plot(xs, [t["geodesic_solves"] for t in pts], "o--", color="tab:purple")
        bx2.set_ylabel("geodesic solves per run", color="tab:purple")
        bx2.set_ylim(bottom=0.0)
        bx.set_title("cost", fontsize=10)
        fig.tight_layout()
        p = out / f"{prefix}refresh.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    if geo_rows:
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
        methods = sorted({r["method"] for r in geo_rows if not r["method"].startswith("exact")})
        for method in methods:
            g = [r for r in geo_rows if r["method"] == method and r.get("seconds") is not None
                 and r.get("dist_err_mean") is not None]
            axes[0].scatter([r["vertices"] for r in g], [r["dist_err_mean"] for r in g],
                            label=method, s=14)
            axes[1].scatter([r["seconds"] for r in g], [r["growth_err_max"] for r in g],
                            label=method, s=14)
        ex = [r for r in geo_rows if r["method"].startswith("exact") and r.get("seconds")]
        if ex:
            axes[1].scatter([r["seconds"] for r in ex], [1e-6] * len(ex), marker="x",
                            color="k", label="exact (error 0, drawn at 1e-6)")
        axes[0].set_xlabel("vertices")
        axes[0].set_ylabel("mean |d - d_exact| / max d_exact")
        axes[0].set_yscale("log")
        axes[1].set_xlabel("CPU seconds per solve (build + solve)")
        axes[1].set_ylabel("max |g - g_exact|")
        axes[1].set_xscale("log")
        axes[1].set_yscale("log")
        for ax in axes:
            ax.legend(fontsize=7)
        fig.tight_layout()
        p = out / f"{prefix}geodesics.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


# --------------------------------------------------------------------------- the study


@dataclass
class TradeoffResult:
    """What :func:`tradeoff` produced."""

    rows: list[dict[str, Any]]
    geodesic_rows: list[dict[str, Any]]
    table: list[dict[str, Any]]
    paths: list[Path]
    wall_seconds: float


def tradeoff(
    out: str | os.PathLike[str],
    knobs: dict[str, Sequence[Any]] | None = None,
    meshes_per_topology: int = 1,
    max_vertices: int = 3000,
    seed0: int = 1000,
    jobs: int = 2,
    scheduler: str | None = None,
    in_process: bool = False,
    geodesics: bool = True,
    progress: bool = True,
    plots: bool = True,
    presets: Sequence[str] = (),
    params: dict[str, Any] | None = None,
) -> TradeoffResult:
    """Run the three studies and write ``tradeoff.csv``, ``geodesics.csv``,
    ``geodesics_scaling.csv``, ``tradeoff.md`` and plots into ``out``.

    ``tradeoff.csv`` is rewritten atomically after every finished run, so an interrupted study
    keeps what finished; it is not resumed (run it again into another folder).

    Parameters
    ----------
    out : path
        Output directory (created); one that already holds any of :data:`STUDY_FILES` is
        refused.
    knobs : dict, optional
        Knob -> values (default :data:`KNOBS`).
    meshes_per_topology : int
        Initial meshes per topology.
    max_vertices : int
        Vertex target of every run.
    seed0 : int
        First mesh seed (default 1000: meshes the 120-mesh benchmark does not use).
    jobs, scheduler, in_process, progress
        As in :func:`cabbage.evaluate.run_specs`.
    geodesics : bool
        Also run the solver comparison (study 3).
    presets : sequence of str
        Also run these :data:`PRESETS` as whole parameter sets.
    plots : bool
        Write the plots (needs matplotlib).
    params : dict, optional
        Base overrides of every run, e.g. ``{"method": "collision"}`` (see :func:`knob_specs`).

    Returns
    -------
    TradeoffResult

    Raises
    ------
    ParameterError
        Bad knobs, presets, overrides (not ``seed``) or counts; an
        output directory that cannot be written or already holds a study.
    """
    _check_int("jobs", jobs, 1)
    specs = knob_specs(knobs, meshes_per_topology, max_vertices, seed0, presets=presets,
                       params=params)
    out_dir = prepare_out_dir(out)
    held = [name for name in STUDY_FILES if (out_dir / name).exists()]
    if held:
        raise ParameterError(
            f"{str(out_dir)!r} already holds a trade-off study ({', '.join(held)}); choose "
            "another output directory or remove it (a study is not resumed)")
    start = time.perf_counter()
    code = code_version()  # before the runs: the workers import the code as it is now
    columns = (*CSV_COLUMNS, *KNOB_COLUMNS)
    done: list[dict[str, Any]] = []

    def save(row: dict[str, Any]) -> None:
        if row.get("label") == "geodesics" or "rows" in row:
            return
        row["code"] = code
        done.append(row)
        write_csv_atomic(out_dir / "tradeoff.csv", sorted(done, key=lambda r: r["run"]),
                         columns)

    geo_specs = []
    if geodesics:
        geo_specs = [RunSpec(10_000 + s.index, s.topology, s.seed, max_vertices,
                             params=s.params, label="geodesics")
                     for s in specs if s.label == "default"]
    # the geodesic comparison first: its tasks are few and long
    rows = run_specs(geo_specs, geodesic_accuracy, jobs=jobs, scheduler=scheduler,
                     in_process=in_process, progress=progress, desc="geodesics", warm=True
                     ) if geo_specs else []
    geo_rows = [r for task in rows for r in task.get("rows", [])]
    geo_fail = [f"{t['run']}: {t['error']}" for t in rows if t.get("failed")]
    scaling: list[dict[str, Any]] = []
    if geo_rows:
        write_csv_atomic(out_dir / "geodesics.csv", geo_rows, GEODESIC_COLUMNS)
        try:
            scaling = geodesic_scaling()
        except Exception as err:  # pygeodesic missing
            geo_fail.append(f"scaling: {_one_line(err)}")
        if scaling:
            write_csv_atomic(out_dir / "geodesics_scaling.csv", scaling, SCALING_COLUMNS)
    run_specs(specs, knob_run, jobs=jobs, scheduler=scheduler, in_process=in_process,
              progress=progress, on_result=save, desc="knobs", warm=True)
    rows_sorted = sorted(done, key=lambda r: r["run"])
    write_csv_atomic(out_dir / "tradeoff.csv", rows_sorted, columns)
    wall = time.perf_counter() - start
    meta = {
        "meshes": f"{meshes_per_topology} per topology, seeds from {seed0}; grown to "
                  f"{max_vertices} vertices, self-intersection checked every 10 steps (unless "
                  "a setting changes monitor_interval: preset preview checks the final mesh "
                  "only)",
        "baseline": "Params defaults (method shell, geodesic_refresh 10, geodesic_growth_tol "
                    "0.3, dt 0.01, collision on, collision_stiffness 0.5, rn_factor 0.25)"
                    + (" with " + ", ".join(f"{k}={v}" for k, v in sorted(params.items()))
                       if params else "")
                    + "; the growth_collision_* knobs run with method=collision, whose row "
                    "is their baseline",
        "precision": "float64 only: the engine has no single-precision mode",
        "executor": f"dask scheduler {scheduler}" if scheduler else
                    "in-process" if in_process else f"dask LocalCluster, {jobs} workers",
        "wall time": f"{wall:.0f} s",
        "code": code,
    }
    if geo_fail:
        meta["geodesic study failures"] = "; ".join(geo_fail)
    text = tradeoff_markdown(rows_sorted, geo_rows, meta, scaling)
    atomic_write_text(out_dir / "tradeoff.md", text)
    paths = [out_dir / "tradeoff.csv", out_dir / "tradeoff.md"]
    if geo_rows:
        paths.append(out_dir / "geodesics.csv")
    if scaling:
        paths.append(out_dir / "geodesics_scaling.csv")
    if plots:
        paths += plot_tradeoff(rows_sorted, geo_rows, out_dir)
    return TradeoffResult(rows_sorted, geo_rows, knob_table(rows_sorted), paths, wall)


def parse_knobs(text: str) -> dict[str, tuple[Any, ...]]:
    """``"dt=0.005,0.02;geodesic_refresh=1,50"`` -> knob dict (values validated); a bare
    name (``"dt"``) takes the values of :data:`KNOBS`; ``"none"`` gives no sweep (only the
    baseline and any presets).

    Raises
    ------
    ParameterError
        Unknown knob or a value out of range.
    """
    from cabbage.params import coerce

    knobs: dict[str, tuple[Any, ...]] = {}
    if text.strip().lower() == "none":
        return knobs
    for part in filter(None, (p.strip() for p in text.split(";"))):
        name, sep, values = part.partition("=")
        name = name.strip().replace("-", "_")
        if name not in Params.names():
            raise ParameterError(f"unknown knob {name!r}; knobs are Params fields, e.g. "
                                 f"{', '.join(KNOBS)}")
        if not sep:
            if name not in KNOBS:
                raise ParameterError(f"knob {name!r} needs values, e.g. {name}=1,2")
            knobs[name] = KNOBS[name]
            continue
        vals = tuple(coerce(name, v.strip()) for v in values.split(",") if v.strip())
        if not vals:
            raise ParameterError(f"knob {name!r} needs at least one value")
        for v in vals:
            Params().replace(**{name: v})
        knobs[name] = vals
    if not knobs:
        raise ParameterError("no knobs given; e.g. --knobs 'dt=0.005,0.02'")
    return knobs


__all__ = [
    "COMPANIONS", "FIXED_KNOBS", "GEODESIC_COLUMNS", "KNOBS", "KNOB_COLUMNS", "PRESETS",
    "SCALING_COLUMNS", "STUDY_FILES",
    "GrowthStaleness", "TradeoffResult", "geodesic_accuracy", "geodesic_scaling", "knob_run",
    "knob_specs", "knob_table", "parse_knobs", "plot_tradeoff", "tradeoff", "tradeoff_markdown",
]
