"""The paper's benchmark: many random initial meshes grown to a vertex target (its Table 3).

``evaluate`` builds ``count`` random initial surfaces spread evenly over the four topology
types (disk, annulus, Möbius band, punctured torus; run ``i`` gets topology ``SHAPES[i % 4]``
and seed ``seed0 + i``), grows each with the simulation (Cabbage-Shell by default,
Cabbage-Collision with the override ``method = "collision"``) until it has ``max_vertices``
vertices, and records per run:

* whether faces ever crossed: the simulation checks self-intersection exactly every
  ``monitor_interval`` steps (``Params.monitor_interval``) and the final mesh is checked once
  more, so ``self_intersection = 1`` if any of these checks found crossing faces;
* whether the run failed: a :class:`~cabbage.errors.SimulationError` from the stability guards
  or any other exception (the message goes into the ``error`` column; the evaluation goes on);
* the quality metrics of the final mesh (:func:`cabbage.metrics.mesh_metrics`): mean face
  quality ``2 r_in / r_circ``, mean squared dihedral angle (the **mean** of ``theta**2`` over
  interior edges, SPEC section 5), mean valence;
* wall time, steps and the time spent in each stage of the step.

Runs go through ``dask.distributed``: a local cluster of ``jobs`` single-threaded worker
processes by default, or an existing scheduler given by address (the same code then runs on a
real cluster whose workers have ``cabbage`` installed).  ``results.csv`` is rewritten
atomically after every finished run, so an interrupted evaluation keeps what finished and
``resume=True`` continues it.

The generic pieces (:class:`RunSpec`, :func:`run_one`, :func:`run_specs`, the CSV writer) are
reused by :mod:`cabbage.tradeoff`.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import logging
import math
import os
import re
import signal
import socket
import statistics
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cabbage.atomic import atomic_write_text, probe_folder
from cabbage.errors import ParameterError
from cabbage.mesh.shapes import SHAPES
from cabbage.params import Params

log = logging.getLogger("cabbage.evaluate")

#: The topology types, in the order runs cycle through them.
TOPOLOGIES: tuple[str, ...] = SHAPES

#: Seconds per run in: ``setup`` (initial mesh and :class:`Simulation` construction), the
#: stages of :attr:`cabbage.simulation.StepStats.stage_seconds`, and ``checks`` -- the rest of
#: the stepping loop (stability guards, self-intersection monitoring or strict checks).
STAGE_COLUMNS: tuple[str, ...] = (
    "t_setup", "t_geodesics", "t_split", "t_forces", "t_smoothing", "t_collision", "t_remesh",
    "t_crossing", "t_checks",
)
_STEP_STAGES = STAGE_COLUMNS[1:-1]

#: Columns of ``results.csv``, in order.
CSV_COLUMNS: tuple[str, ...] = (
    "run", "label", "topology", "seed", "target_vertices", "initial_vertices", "vertices",
    "faces", "steps", "seconds", "seconds_per_step", "cpu_seconds", "cpu_seconds_per_step",
    "reached_target", "self_intersection",
    "first_intersection_step", "final_self_intersecting_faces", "failed", "error",
    "face_quality_mean", "face_quality_min", "dihedral_sq_mean", "dihedral_abs_max",
    "valence_mean", "boundary_edges", "euler", "geodesic_solves", "strict_retries",
    "guard_rounds", "checked_states", "crossing_states",
    "metrics_seconds", *STAGE_COLUMNS, "worker", "code",
)

#: Columns ``resume`` needs in an existing ``results.csv`` to match its rows to planned runs.
KEY_COLUMNS: tuple[str, ...] = ("run", "topology", "seed", "target_vertices", "failed")

#: Parameters every run sets from its own spec, which an override would silently replace
#: (the results would still record the spec's values): the option to use instead.
PER_RUN_PARAMS: dict[str, str] = {
    "seed": "each run's seed is that of its mesh (run i: seed0 + i), which the results "
            "record; set seed0 (--seed0) instead",
    "monitor_interval": "each run checks every monitor_interval steps as the summary and "
                        "settings.json record it; set monitor_interval (--monitor-interval) "
                        "instead",
}

#: The paper's Table 3 row for Cabbage: (1) % runs with self-intersection, (2) % failed runs,
#: (3) mean face quality, (4) "squared sum of dihedral angle" (radians), (5) mean valence.
PAPER_TABLE3: dict[str, float] = {
    "self_intersection_pct": 0.0,
    "failed_pct": 0.0,
    "face_quality_mean": 0.95,
    "dihedral_sq_mean": 0.2,
    "valence_mean": 5.9,
}

#: How long to wait for a dask scheduler given by address.
CONNECT_TIMEOUT = "10s"

_ADDRESS = re.compile(r"^(tcp|tls|inproc|ucx|ws|wss)://[^\s/:]+(:\d{1,5})?/?$")


# --------------------------------------------------------------------------- one run


@dataclass(frozen=True)
class RunSpec:
    """What one benchmark run does (picklable, sent to a worker).

    Attributes
    ----------
    index : int
        Row number in the results.
    topology : str
        One of :data:`TOPOLOGIES`.
    seed : int
        Seed of the random initial mesh (``make_shape(topology, seed)``) and of the
        simulation's jitter (``Params.seed``).
    max_vertices : int
        Stop when the mesh has at least this many vertices.
    max_steps : int
        Give up (``reached_target = 0``, not a failure) after this many steps.
    monitor_interval : int
        Check self-intersection every this many steps (0: only the final mesh).
    params : tuple of (name, value) pairs
        Overrides of :class:`~cabbage.params.Params` fields.
    label : str
        A free tag copied into the ``label`` column (the trade-off study names knobs here).
    """

    index: int
    topology: str
    seed: int
    max_vertices: int = 3000
    max_steps: int = 5000
    monitor_interval: int = 10
    params: tuple[tuple[str, Any], ...] = ()
    label: str = ""

    def make_params(self) -> Params:
        """The validated :class:`Params` of this run (raises :class:`ParameterError`)."""
        changes = dict(self.params)
        changes.setdefault("seed", int(self.seed))
        changes.setdefault("monitor_interval", int(self.monitor_interval))
        return Params().replace(**changes)


def benchmark_specs(
    count: int = 120,
    max_vertices: int = 3000,
    seed0: int = 0,
    max_steps: int = 5000,
    monitor_interval: int = 10,
    params: dict[str, Any] | None = None,
    label: str = "",
    topologies: Sequence[str] = TOPOLOGIES,
) -> list[RunSpec]:
    """The runs of the benchmark: ``count`` meshes spread evenly over the four topologies.

    Run ``i`` has topology ``topologies[i % len(topologies)]`` and seed ``seed0 + i`` (so
    ``count = 120`` gives 30 of each type, every one a different random variant).

    Parameters
    ----------
    count : int
        Number of runs, >= 1.
    max_vertices : int
        Vertex target of every run, >= 4.
    seed0 : int
        First seed, >= 0.
    max_steps : int
        Step limit per run, >= 1.
    monitor_interval : int
        Self-intersection check interval in steps, >= 0.
    params : dict, optional
        :class:`Params` overrides applied to every run (validated here).  Not ``seed`` or
        ``monitor_interval``: every run sets them from its spec (``seed0 + i`` and
        ``monitor_interval``), which the results record (:func:`check_overrides`).
    label : str
        Tag for the ``label`` column.
    topologies : sequence of str
        The topology types to cycle through (default all four, :data:`TOPOLOGIES`).

    Returns
    -------
    list of RunSpec
    """
    _check_int("count", count, 1)
    _check_int("max_vertices", max_vertices, 4)
    _check_int("seed0", seed0, 0)
    _check_int("max_steps", max_steps, 1)
    _check_int("monitor_interval", monitor_interval, 0)
    check_overrides(params or {})
    topologies = tuple(topologies)
    if any(not str(t).strip() for t in topologies):
        raise ParameterError(f"topologies has an empty entry; allowed: {', '.join(TOPOLOGIES)}")
    bad = [t for t in topologies if t not in TOPOLOGIES]
    if bad or not topologies:
        raise ParameterError(f"unknown topology {bad[0] if bad else ''!r}; allowed: "
                             f"{', '.join(TOPOLOGIES)}")
    items = tuple(sorted((params or {}).items()))
    specs = [
        RunSpec(i, topologies[i % len(topologies)], seed0 + i, max_vertices, max_steps,
                monitor_interval, items, label)
        for i in range(count)
    ]
    specs[0].make_params()  # refuse bad overrides before any work starts
    return specs


def check_overrides(params: dict[str, Any],
                    names: Sequence[str] = tuple(PER_RUN_PARAMS)) -> None:
    """Refuse overrides of the parameters each run takes from its spec (:data:`PER_RUN_PARAMS`;
    ``names``: which of them this study refuses).

    Raises
    ------
    ParameterError
        When ``params`` sets one of ``names`` (``seed`` or ``monitor_interval``).
    """
    for name in names:
        if name in params:
            raise ParameterError(f"{name} cannot be a parameter override: "
                                 f"{PER_RUN_PARAMS[name]}")


def _check_int(name: str, value: Any, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ParameterError(f"{name} must be a whole number >= {low}, got {value!r}")


def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def empty_row(spec: RunSpec) -> dict[str, Any]:
    """A results row with the spec's columns filled in and every measurement empty."""
    row: dict[str, Any] = dict.fromkeys(CSV_COLUMNS)
    row.update(run=spec.index, label=spec.label, topology=spec.topology, seed=spec.seed,
               target_vertices=spec.max_vertices, failed=0, error="")
    return row


def run_one(spec: RunSpec, observer: Any = None) -> dict[str, Any]:
    """Grow one random initial mesh and measure it; never raises.

    Parameters
    ----------
    spec : RunSpec
    observer : callable, optional
        ``observer(sim, stats)`` after every step (a measurement of the trade-off study).  Its
        wall time is left out of ``seconds`` and ``seconds_per_step``; if it has a
        ``results()`` method, the dict it returns is merged into the row.

    Returns
    -------
    dict
        One row keyed by :data:`CSV_COLUMNS`.  ``failed = 1`` and ``error`` holds the message
        when building the mesh, a step or the metrics raised; the measurements then describe
        the last good state the simulation rolled back to (when there is one).
    """
    from cabbage.mesh.shapes import make_shape
    from cabbage.metrics import mesh_metrics
    from cabbage.simulation import Simulation

    row = empty_row(spec)
    row["worker"] = _worker_name()
    sim = None
    observed = 0.0
    observed_cpu = 0.0
    start = time.perf_counter()
    cpu_start = time.process_time()
    loop_start = start
    cpu_loop_start = cpu_start
    try:
        params = spec.make_params()
        V, F = make_shape(spec.topology, seed=spec.seed)
        row["initial_vertices"] = int(V.shape[0])
        sim = Simulation.from_arrays(V, F, params)
        loop_start = time.perf_counter()
        cpu_loop_start = time.process_time()
        callback = None
        if observer is not None:
            def callback(stats: Any) -> None:
                nonlocal observed, observed_cpu
                t, c = time.perf_counter(), time.process_time()
                observer(sim, stats)
                observed += time.perf_counter() - t
                observed_cpu += time.process_time() - c
        sim.run(max_vertices=spec.max_vertices, max_steps=spec.max_steps, callback=callback)
    except Exception as err:  # a failed run is a result, not a crash of the evaluation
        row["failed"] = 1
        row["error"] = _one_line(err)
    end = time.perf_counter() - observed
    cpu_end = time.process_time() - observed_cpu
    row["seconds"] = end - start
    row["cpu_seconds"] = cpu_end - cpu_start
    row["t_setup"] = loop_start - start
    if observer is not None and hasattr(observer, "results"):
        row.update(observer.results())
    if sim is None:
        return row
    _fill_from_simulation(row, sim, spec, end - loop_start)
    if row["steps"]:
        row["cpu_seconds_per_step"] = (cpu_end - cpu_loop_start) / row["steps"]
    t0 = time.perf_counter()
    try:
        if row["failed"]:
            # the state the simulation rolled back to (the mesh itself: the snapshot and the
            # mesh agree after any failure, read here as before)
            mesh = sim.mesh
            Vf, Ff = mesh.V[: mesh.nv] * sim.L0, mesh.F[: mesh.nf]
        else:
            snap = sim.snapshot()
            Vf, Ff = snap.V, snap.F
        m = mesh_metrics(Vf, Ff)
        final_bad = int(m["self_intersecting_faces"])
        row.update(
            faces=m["faces"], final_self_intersecting_faces=final_bad,
            face_quality_mean=m["face_quality_mean"], face_quality_min=m["face_quality_min"],
            dihedral_sq_mean=m["dihedral_sq_mean"], dihedral_abs_max=m["dihedral_abs_max"],
            valence_mean=m["valence_mean"], boundary_edges=m["boundary_edges"],
            euler=m["euler"],
        )
        if final_bad and row["first_intersection_step"] is None:
            row["first_intersection_step"] = int(sim.step_count)
        row["self_intersection"] = int(row["first_intersection_step"] is not None)
    except Exception as err:
        row["failed"] = 1
        row["error"] = (row["error"] + " | " if row["error"] else "") + "metrics: " + \
            _one_line(err)
    row["metrics_seconds"] = time.perf_counter() - t0
    return row


def _fill_from_simulation(row: dict[str, Any], sim: Any, spec: RunSpec, loop: float) -> None:
    hist = sim.history
    steps = len(hist)
    row["vertices"] = int(sim.n_vertices)
    row["steps"] = steps
    row["reached_target"] = int(sim.n_vertices >= spec.max_vertices)
    row["seconds_per_step"] = loop / steps if steps else None
    row["first_intersection_step"] = sim.first_intersection_step
    row["geodesic_solves"] = sum(1 for h in hist if h.geodesics_refreshed)
    row["strict_retries"] = sum(h.retries for h in hist)
    row["guard_rounds"] = sum(h.guard_rounds for h in hist)
    # accepted states checked exactly (every monitor_interval steps; 1 = every state) and how
    # many of them had crossing faces
    row["checked_states"] = sum(1 for h in hist if h.self_intersections >= 0)
    row["crossing_states"] = sum(1 for h in hist if h.self_intersections > 0)
    stage_total = 0.0
    for col in _STEP_STAGES:
        s = sum(h.stage_seconds.get(col[2:], 0.0) for h in hist)
        row[col] = s
        stage_total += s
    # everything else inside the stepping loop: guards, monitoring / strict checks, retries
    row["t_checks"] = max(loop - stage_total, 0.0)


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return f"{type(err).__name__}: {text}"[:500]


# --------------------------------------------------------------------------- execution


def check_scheduler_address(address: str) -> str:
    """Return ``address`` if it looks like a dask scheduler address, else raise.

    Parameters
    ----------
    address : str
        For example ``tcp://10.0.0.5:8786``.

    Raises
    ------
    ParameterError
        When the address is not ``PROTOCOL://HOST[:PORT]`` with a known protocol.
    """
    text = str(address).strip()
    match = _ADDRESS.match(text)
    port_ok = True
    if match and match.group(2):
        port_ok = 0 < int(match.group(2)[1:]) < 65536
    if not match or not port_ok:
        raise ParameterError(
            f"scheduler address {address!r} is not of the form tcp://HOST:PORT "
            "(protocols: tcp, tls, inproc, ucx, ws, wss)"
        )
    return text


def _probe() -> str:
    import cabbage

    return f"{_worker_name()} cabbage {getattr(cabbage, '__version__', '?')}"


def _open_client(jobs: int, scheduler: str | None) -> tuple[Any, Any]:
    """A dask client (and the local cluster it owns, or None)."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as err:  # pragma: no cover - dask[distributed] is a dependency
        raise ParameterError("dask.distributed is not installed; use in_process=True") from err
    if scheduler:
        address = check_scheduler_address(scheduler)
        try:
            client = Client(address, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as err:
            raise ParameterError(
                f"cannot connect to the dask scheduler at {address}: {_one_line(err)}"
            ) from None
        cluster = None
    else:
        # the engine's kernels are parallel: share the cores among the worker processes
        # instead of letting every worker start a thread per core
        threads = max(1, (os.cpu_count() or 1) // jobs)
        # silence_logs: a worker closed while it is busy (on a Ctrl-C) logs a traceback at
        # ERROR level when its heartbeat meets its own closing connections; anything that
        # matters reaches this process anyway (a task's exception, a worker that died) and
        # becomes a failed row
        cluster = client = None
        try:
            with _sigint_blocked():  # the workers are started with SIGINT blocked
                cluster = LocalCluster(
                    n_workers=jobs, threads_per_worker=1, processes=True,
                    dashboard_address=":0", silence_logs=logging.CRITICAL,
                    env={"NUMBA_NUM_THREADS": str(threads), "OMP_NUM_THREADS": str(threads)},
                )
                client = Client(cluster)
        except BaseException:  # the workers must not outlive this process
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
            raise
    try:
        client.submit(_probe, pure=False).result(timeout=120)
    except BaseException as err:
        client.close()
        if cluster is not None:
            cluster.close()
        if not isinstance(err, Exception):  # KeyboardInterrupt: closed, passed on
            raise
        raise ParameterError(
            f"the dask workers cannot run cabbage ({_one_line(err)}); install cabbage on every "
            "worker"
        ) from None
    return client, cluster


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """Block SIGINT in this thread while the local cluster starts its worker processes.

    A Ctrl-C in a terminal goes to the whole process group.  The worker processes should not
    act on it: this process handles it (KeyboardInterrupt) and closes the cluster, which stops
    them; a worker that took it itself would die printing tracebacks.  A thread's signal mask
    passes to the threads it starts and through ``fork`` and ``exec`` to new processes, so
    the cluster's threads, started now, and the worker processes they spawn (now, or later to
    replace one) keep SIGINT blocked for their whole life; it never reaches them.  This
    process still takes a Ctrl-C during the start at once: threads started before (numpy's
    own) keep SIGINT open, the kernel hands it to one of them, and Python raises
    KeyboardInterrupt in the main thread.  The mask is restored when the cluster is up.
    """
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - not POSIX
        yield
        return
    # multiprocessing's resource tracker, started the first time a worker process is, blocks
    # and then *unblocks* SIGINT in the thread that starts it: start it now, before blocking
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def warm_up() -> str:
    """Load (or compile) every numba kernel a run uses: a few steps of each topology with
    monitoring and the final metrics, with either growth method.  Returns the worker's name."""
    for i, topology in enumerate(TOPOLOGIES):
        run_one(RunSpec(i, topology, 0, max_vertices=600, max_steps=3, monitor_interval=1))
    run_one(RunSpec(0, TOPOLOGIES[0], 0, max_vertices=600, max_steps=3, monitor_interval=1,
                    params=(("method", "collision"),)))
    return _worker_name()


def run_specs(
    specs: Sequence[RunSpec],
    fn: Callable[[RunSpec], dict[str, Any]] = run_one,
    jobs: int = 1,
    scheduler: str | None = None,
    in_process: bool = False,
    progress: bool = True,
    on_result: Callable[[dict[str, Any]], None] | None = None,
    desc: str = "runs",
    warm: bool = False,
) -> list[dict[str, Any]]:
    """Run ``fn(spec)`` for every spec, in parallel through dask, and collect the rows.

    Parameters
    ----------
    specs : sequence of RunSpec
    fn : callable
        A module-level function (workers import it by name) returning one row; it should
        not raise -- if it does (or its worker dies), the row is recorded as failed.
    jobs : int
        Worker processes of the local cluster, >= 1 (ignored with ``scheduler``).
    scheduler : str, optional
        Address of a running dask scheduler (``tcp://host:port``); its workers must have
        cabbage installed.
    in_process : bool
        Run sequentially in this process without dask (tests, debugging).
    progress : bool
        Show a tqdm progress bar of finished runs.
    on_result : callable, optional
        Called with each row as it arrives (in completion order).
    desc : str
        Progress bar label.
    warm : bool
        First run :func:`warm_up` on every worker (or here), so that no timed run pays for
        loading or compiling numba kernels.

    Returns
    -------
    list of dict
        Rows in the order of ``specs``.
    """
    _check_int("jobs", jobs, 1)
    from tqdm import tqdm

    rows: dict[int, dict[str, Any]] = {}
    bar = tqdm(total=len(specs), desc=desc, unit="run", disable=not progress, smoothing=0.1)
    failed = 0

    def accept(pos: int, row: dict[str, Any]) -> None:
        nonlocal failed
        rows[pos] = row
        failed += int(row.get("failed") or 0)
        bar.update(1)
        bar.set_postfix(failed=failed, refresh=False)
        if on_result is not None:
            on_result(row)

    try:
        if in_process or not specs:
            if warm and specs:
                warm_up()
            for pos, spec in enumerate(specs):
                accept(pos, _safe_call(fn, spec))
        else:
            from dask.distributed import as_completed

            client, cluster = _open_client(jobs, scheduler)
            try:
                if warm:
                    client.run(warm_up)
                futures = client.map(fn, list(specs), pure=False)
                where = {f.key: pos for pos, f in enumerate(futures)}
                for future in as_completed(futures):
                    pos = where[future.key]
                    try:
                        row = future.result()
                    except Exception as err:  # a worker died or fn raised
                        row = empty_row(specs[pos])
                        row.update(failed=1, error=_one_line(err))
                    accept(pos, row)
                    future.release()
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()
    finally:
        bar.close()
    return [rows[pos] for pos in sorted(rows)]


def _safe_call(fn: Callable[[RunSpec], dict[str, Any]], spec: RunSpec) -> dict[str, Any]:
    try:
        return fn(spec)
    except Exception as err:
        row = empty_row(spec)
        row.update(failed=1, error=_one_line(err))
        return row


# --------------------------------------------------------------------------- CSV


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return "" if math.isnan(v) else repr(v)
    return str(value)


def write_csv_atomic(path: str | os.PathLike[str], rows: Iterable[dict[str, Any]],
                     columns: Sequence[str] = CSV_COLUMNS) -> None:
    """Write ``rows`` as CSV to ``path`` through a temporary file and ``os.replace``.

    A reader (or an interrupted run) sees either the old file or the new one, never half.
    Missing keys become empty cells; keys not in ``columns`` are dropped.
    """
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(columns)
    for row in rows:
        w.writerow([_cell(row.get(c)) for c in columns])
    atomic_write_text(path, buf.getvalue())


def _parse(text: str) -> Any:
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


#: Columns read as text even when they look like numbers.
_TEXT_COLUMNS: tuple[str, ...] = ("label", "error", "worker", "topology", "code")


def read_csv(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Rows of a results CSV, numbers parsed (ints, floats), empty cells as None.

    Raises
    ------
    ParameterError
        When the file is damaged (a line with more or fewer cells than the header, as a
        truncated or hand-edited file has; not UTF-8; not CSV), naming the file and the line.
    """
    advice = "move it away or choose another output directory"
    rows = []
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        try:
            header = next(reader, None)
            for cells in reader:
                if not cells:  # a blank line
                    continue
                if len(cells) != len(header or ()):
                    raise ParameterError(
                        f"{path}: line {reader.line_num} is damaged ({len(cells)} cells where "
                        f"the header has {len(header or ())}); {advice}")
                rows.append({k: v if k in _TEXT_COLUMNS else _parse(v)
                             for k, v in zip(header or (), cells, strict=True)})
        except csv.Error as err:
            raise ParameterError(f"{path}: line {reader.line_num} is not CSV ({err}); "
                                 f"{advice}") from None
        except UnicodeDecodeError:
            raise ParameterError(f"{path}: line {reader.line_num + 1} is not UTF-8 text; "
                                 f"{advice}") from None
    return rows


def prepare_out_dir(out: str | os.PathLike[str]) -> Path:
    """Create ``out`` if needed and check that files can be written there.

    Raises
    ------
    ParameterError
        When ``out`` is empty or blank (which would mean the current directory), or the
        directory cannot be created or written.
    """
    if not os.fspath(out).strip():
        raise ParameterError(f"the output directory name {os.fspath(out)!r} is blank (it would "
                             "mean the current directory); give a folder, e.g. results")
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe_folder(path)
    except OSError as err:
        raise ParameterError(f"cannot write to output directory {str(path)!r}: "
                             f"{err.strerror or err}") from None
    return path


# --------------------------------------------------------------------------- summary


def _mean(values: Iterable[Any]) -> float | None:
    vals = [float(v) for v in values if v is not None and v != ""]
    return statistics.fmean(vals) if vals else None


def _std(values: Iterable[Any]) -> float | None:
    vals = [float(v) for v in values if v is not None and v != ""]
    return statistics.pstdev(vals) if len(vals) > 1 else (0.0 if vals else None)


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The Table 3 numbers of a set of runs.

    Parameters
    ----------
    rows : sequence of dict
        Result rows (:func:`run_one`).

    Returns
    -------
    dict
        ``runs``; ``self_intersection_pct`` -- percent of runs in which any check found
        crossing faces; ``failed_pct`` -- percent of runs that failed; ``face_quality_mean``,
        ``dihedral_sq_mean``, ``valence_mean`` -- means over the runs that did not fail (None
        if every run failed), each with a ``*_std`` (population standard deviation over runs);
        ``reached_pct`` -- percent of runs that reached the vertex target;
        ``seconds_mean``, ``seconds_median``, ``steps_mean``, ``seconds_per_step_mean``.

    ``seconds`` is the wall time of one run including setup; ``seconds_per_step`` is the
    stepping loop's time divided by the steps; ``cpu_seconds*`` are the same in CPU time of
    the worker process (robust against other jobs on a shared machine).
    """
    n = len(rows)
    ok = [r for r in rows if not r.get("failed")]
    out: dict[str, Any] = {"runs": n, "ok_runs": len(ok)}
    if n == 0:
        return out
    out["self_intersection_pct"] = 100.0 * sum(int(r.get("self_intersection") or 0)
                                               for r in rows) / n
    out["failed_pct"] = 100.0 * sum(int(r.get("failed") or 0) for r in rows) / n
    out["reached_pct"] = 100.0 * sum(int(r.get("reached_target") or 0) for r in rows) / n
    for key in ("face_quality_mean", "dihedral_sq_mean", "valence_mean", "face_quality_min"):
        out[key] = _mean(r.get(key) for r in ok)
        out[key + "_std"] = _std(r.get(key) for r in ok)
    secs = [float(r["seconds"]) for r in rows if r.get("seconds") is not None]
    out["seconds_mean"] = _mean(secs)
    out["seconds_median"] = statistics.median(secs) if secs else None
    out["seconds_total"] = sum(secs)
    out["steps_mean"] = _mean(r.get("steps") for r in ok)
    out["seconds_per_step_mean"] = _mean(r.get("seconds_per_step") for r in ok)
    out["cpu_seconds_mean"] = _mean(r.get("cpu_seconds") for r in rows)
    out["cpu_seconds_total"] = sum(float(r["cpu_seconds"]) for r in rows
                                   if r.get("cpu_seconds") is not None)
    out["vertices_mean"] = _mean(r.get("vertices") for r in ok)
    for key in ("checked_states", "crossing_states", "guard_rounds"):
        out[key] = sum(int(r.get(key) or 0) for r in rows)
    return out


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if abs(value) < 1e4 else f"{value:.0f}"
    return str(value)


#: How the summary names the growth methods (``Params.method``).
METHOD_NAMES: dict[str, str] = {"shell": "Cabbage-Shell", "collision": "Cabbage-Collision"}


def summary_markdown(rows: Sequence[dict[str, Any]], meta: dict[str, Any] | None = None,
                     method: str = "shell") -> str:
    """A markdown report: the paper's Table 3 layout, then per-topology rows and timings.

    Parameters
    ----------
    rows : sequence of dict
        Result rows.
    meta : dict, optional
        Extra lines for the header (command, wall time, jobs, ...), printed as ``key: value``.
    method : str
        The growth method of the runs (``Params.method``), named in the Table 3 row.

    Returns
    -------
    str
    """
    total = summarize(rows)
    lines = ["# Cabbage benchmark results", ""]
    for key, value in (meta or {}).items():
        lines.append(f"- {key}: {value}")
    if meta:
        lines.append("")
    lines += [
        "Metrics as in the paper's Table 3: (1) % of runs with a self-intersection event "
        "(exact check every monitor interval and of the final mesh), (2) % of runs that "
        "failed, (3) mean face quality 2 r_in / r_circ, (4) **mean** of the squared dihedral "
        "angle over interior edges (rad²; the paper's \"squared sum\" is read as the mean, "
        "SPEC section 5), (5) mean vertex valence. (3)-(5) are averaged over the runs that "
        "did not fail.",
        "",
        "| Method | (1) ↓ | (2) ↓ | (3) ↑ | (4) ↓ | (5) ↓ |",
        "|---|---|---|---|---|---|",
    ]
    p = PAPER_TABLE3
    lines.append(
        f"| Cabbage (paper, 120 meshes) | {p['self_intersection_pct']:g} | {p['failed_pct']:g} "
        f"| {p['face_quality_mean']:g} | {p['dihedral_sq_mean']:g} | {p['valence_mean']:g} |"
    )

    def table_row(name: str, s: dict[str, Any]) -> str:
        if not s.get("runs"):
            return f"| {name} | – | – | – | – | – |"
        return (
            f"| {name} | {s['self_intersection_pct']:.1f} | {s['failed_pct']:.1f} | "
            f"{_fmt(s['face_quality_mean'])} | {_fmt(s['dihedral_sq_mean'])} | "
            f"{_fmt(s['valence_mean'])} |"
        )

    name = METHOD_NAMES.get(method, method)
    lines.append(table_row(f"**This implementation, {name}** ({total['runs']} meshes)", total))
    lines += ["", f"Accepted states checked exactly: {total['checked_states']:,} (plus every "
              f"final mesh); with crossing faces: {total['crossing_states']:,}. Steps the "
              f"crossing guard grew again: {total['guard_rounds']:,}."]
    lines += ["", "Per topology (mean ± standard deviation over runs):", "",
              "| Topology | runs | (1) % | (2) % | (3) face quality | (4) mean θ² | "
              "(5) valence | reached target % | steps | seconds / run | CPU s / run |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    groups = [(t, [r for r in rows if r.get("topology") == t]) for t in TOPOLOGIES]
    groups.append(("all", list(rows)))
    for name, group in groups:
        s = summarize(group)
        if not s.get("runs"):
            continue

        def pm(key: str, s: dict[str, Any] = s) -> str:
            if s.get(key) is None:
                return "–"
            return f"{s[key]:.3g} ± {s[key + '_std']:.2g}"

        lines.append(
            f"| {name} | {s['runs']} | {s['self_intersection_pct']:.1f} | "
            f"{s['failed_pct']:.1f} | {pm('face_quality_mean')} | {pm('dihedral_sq_mean')} | "
            f"{pm('valence_mean')} | {s['reached_pct']:.0f} | {_fmt(s['steps_mean'])} | "
            f"{_fmt(s['seconds_mean'])} | {_fmt(s.get('cpu_seconds_mean'))} |"
        )
    ok = [r for r in rows if not r.get("failed")]
    if ok:
        lines += ["", "Where the time goes (mean seconds per run, runs that did not fail):", "",
                  "| Topology | " + " | ".join(c[2:] for c in STAGE_COLUMNS) + " | total |",
                  "|---|" + "---|" * (len(STAGE_COLUMNS) + 1)]
        for name, group in groups:
            g = [r for r in group if not r.get("failed")]
            if not g:
                continue
            cells = [_fmt(_mean(r.get(c) for r in g), 2) for c in STAGE_COLUMNS]
            lines.append(f"| {name} | " + " | ".join(cells) +
                         f" | {_fmt(_mean(r.get('seconds') for r in g), 3)} |")
    bad = [r for r in rows if r.get("failed")]
    if bad:
        lines += ["", "Failed runs:", ""]
        for r in bad:
            lines.append(f"- run {r['run']} ({r['topology']}, seed {r['seed']}): {r['error']}")
    crossed = [r for r in rows if r.get("self_intersection")]
    if crossed:
        lines += ["", "Runs with a self-intersection event:", ""]
        for r in crossed:
            lines.append(
                f"- run {r['run']} ({r['topology']}, seed {r['seed']}): first seen at step "
                f"{r['first_intersection_step']}, {r['final_self_intersecting_faces']} crossing "
                "faces in the final mesh"
            )
    lines.append("")
    return "\n".join(lines)


# --------------------------------------------------------------------------- plots


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def plot_results(rows: Sequence[dict[str, Any]], out_dir: str | os.PathLike[str],
                 prefix: str = "eval_") -> list[Path]:
    """Plots of a benchmark: metric distributions and time per stage, per topology.

    Writes ``{prefix}metrics.png`` (face quality, mean θ², valence and seconds per run as box
    plots per topology) and ``{prefix}stages.png`` (mean seconds per stage, stacked, per
    topology).  Returns the paths written; empty when matplotlib is not installed.
    """
    plt = _pyplot()
    ok = [r for r in rows if not r.get("failed")]
    if plt is None or not ok:
        return []
    out = Path(out_dir)
    names = [t for t in TOPOLOGIES if any(r["topology"] == t for r in ok)]
    paths = []
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.6))
    panels = (("face_quality_mean", "face quality (3)", PAPER_TABLE3["face_quality_mean"]),
              ("dihedral_sq_mean", "mean θ² (rad²) (4)", None),
              ("valence_mean", "valence (5)", PAPER_TABLE3["valence_mean"]),
              ("seconds", "seconds per run", None))
    for ax, (key, title, ref) in zip(axes, panels, strict=True):
        data = [[float(r[key]) for r in ok if r["topology"] == t and r.get(key) is not None]
                for t in names]
        ax.boxplot(data, showmeans=True)
        ax.set_xticks(range(1, len(names) + 1), [t.replace("punctured-", "p.-") for t in names],
                      fontsize=8)
        ax.set_title(title, fontsize=10)
        if ref is not None:
            ax.axhline(ref, color="tab:red", lw=1, ls="--", label="paper")
            ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"{len(ok)} runs grown to {ok[0]['target_vertices']} vertices", fontsize=10)
    fig.tight_layout()
    p = out / f"{prefix}metrics.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(figsize=(7, 3.8))
    bottom = np.zeros(len(names))
    for col in STAGE_COLUMNS:
        vals = np.array([_mean(r.get(col) for r in ok if r["topology"] == t) or 0.0
                         for t in names])
        ax.bar(names, vals, bottom=bottom, label=col[2:])
        bottom += vals
    ax.set_ylabel("mean seconds per run")
    ax.set_title("time per stage (checks = guards + self-intersection monitoring)", fontsize=10)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    p = out / f"{prefix}stages.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


# --------------------------------------------------------------------------- the benchmark


@dataclass
class EvaluationResult:
    """What :func:`evaluate` produced."""

    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    csv_path: Path
    summary_path: Path
    plots: list[Path]
    wall_seconds: float
    #: :func:`code_version` of the runs made now (the ``code`` of every row they wrote).
    code: str = ""
    #: How many rows were kept from an earlier evaluation (``resume``).
    kept: int = 0


def evaluate(
    out: str | os.PathLike[str],
    count: int = 120,
    max_vertices: int = 3000,
    jobs: int = 2,
    scheduler: str | None = None,
    seed0: int = 0,
    max_steps: int = 5000,
    monitor_interval: int = 10,
    params: dict[str, Any] | None = None,
    topologies: Sequence[str] = TOPOLOGIES,
    in_process: bool = False,
    resume: bool = False,
    progress: bool = True,
    plots: bool = True,
) -> EvaluationResult:
    """Run the benchmark and write ``out/results.csv``, ``out/summary.md`` and plots.

    Parameters
    ----------
    out : path
        Output directory (created).
    count, max_vertices, seed0, max_steps, monitor_interval, params, topologies
        See :func:`benchmark_specs`.
    jobs : int
        Local worker processes (ignored with ``scheduler``).
    scheduler : str, optional
        Address of a running dask scheduler.
    in_process : bool
        No dask: run sequentially here.
    resume : bool
        Keep the rows of an existing ``out/results.csv`` that match a planned run (same
        topology, seed and target, did not fail) and run only the others (failed runs are run
        again).  Kept rows keep their ``code``; rows of a CSV from before that column count as
        ``"unknown"``.
    progress : bool
        Show a progress bar.
    plots : bool
        Write ``eval_metrics.png`` and ``eval_stages.png`` (needs matplotlib).

    Returns
    -------
    EvaluationResult

    Raises
    ------
    ParameterError
        Bad counts, overrides (``seed`` and ``monitor_interval`` are options of their own),
        output directory or scheduler address; a damaged ``results.csv`` to resume.
    """
    _check_int("jobs", jobs, 1)
    if scheduler:
        check_scheduler_address(scheduler)
    specs = benchmark_specs(count, max_vertices, seed0, max_steps, monitor_interval, params,
                            topologies=topologies)
    out_dir = prepare_out_dir(out)
    csv_path = out_dir / "results.csv"
    settings_path = out_dir / SETTINGS_FILE
    settings = run_settings(specs, topologies)
    done: dict[int, dict[str, Any]] = {}
    if csv_path.exists() and not resume:
        raise ParameterError(
            f"{str(out_dir)!r} already holds the results of an evaluation (results.csv); "
            "continue it with --resume, or choose another output directory")
    if resume and csv_path.exists():
        _check_resumable(out_dir, settings_path, settings)
        rows = read_csv(csv_path)
        _check_result_rows(rows, csv_path)
        planned = {(s.topology, s.seed, s.max_vertices) for s in specs}
        extra = [r for r in rows
                 if (r.get("topology"), r.get("seed"), r.get("target_vertices")) not in planned]
        if extra:
            raise ParameterError(
                f"cannot resume {str(out_dir)!r}: its results.csv holds {len(extra)} runs this "
                f"evaluation does not plan (another --count or --seed0); resuming would drop "
                "them. Give the same --count and --seed0, or choose another output directory")
        old = {(r.get("topology"), r.get("seed"), r.get("target_vertices")): r
               for r in rows if not r.get("failed")}
        for spec in specs:
            r = old.get((spec.topology, spec.seed, spec.max_vertices))
            if r is not None:
                r["run"] = spec.index
                r["code"] = r.get("code") or UNKNOWN_CODE  # a CSV from before the column
                done[spec.index] = r
    atomic_write_text(settings_path, json.dumps(settings, indent=1, sort_keys=True) + "\n")
    todo = [s for s in specs if s.index not in done]
    kept = len(done)
    code = code_version()  # before the runs: the workers import the code as it is now
    start = time.perf_counter()

    def save(row: dict[str, Any]) -> None:
        row["code"] = code
        done[int(row["run"])] = row
        write_csv_atomic(csv_path, (done[k] for k in sorted(done)))

    if done:
        write_csv_atomic(csv_path, (done[k] for k in sorted(done)))
    run_specs(todo, run_one, jobs=jobs, scheduler=scheduler, in_process=in_process,
              progress=progress, on_result=save, desc="evaluate", warm=True)
    wall = time.perf_counter() - start
    rows = [done[k] for k in sorted(done)]
    write_csv_atomic(csv_path, rows)
    summary = summarize(rows)
    executor = ("in-process" if in_process else
                f"dask scheduler {scheduler}" if scheduler else f"dask LocalCluster, {jobs} "
                "worker processes x 1 thread")
    defaults = Params()
    changed = {k: v for k, v in dict(specs[0].params).items() if getattr(defaults, k) != v}
    meta = {
        "runs": f"{len(rows)} ({len(todo)} run now, {len(rows) - len(todo)} kept from an "
                "earlier run)" if len(todo) < len(rows) else str(len(rows)),
        "target": f"{max_vertices} vertices (step limit {max_steps})",
        "seeds": f"{seed0} .. {seed0 + count - 1}; run i: topology "
                 f"{'/'.join(topologies)}[i mod {len(tuple(topologies))}], "
                 "make_shape(topology, seed), Params(seed=seed)",
        "monitoring": f"exact self-intersection check every {monitor_interval} steps and "
                      "of the final mesh" if monitor_interval else "final mesh only",
        "parameter overrides": ", ".join(f"{k}={v}" for k, v in changed.items()) or
                               "none (Params defaults)",
        "executor": executor,
        "code": code_summary(rows),
        "wall time": f"{wall:.0f} s for the runs done now (sum of per-run wall times "
                     f"{summary.get('seconds_total', 0.0):.0f} s, of CPU times "
                     f"{summary.get('cpu_seconds_total', 0.0):.0f} s)",
    }
    summary_path = out_dir / "summary.md"
    text = summary_markdown(rows, meta, method=specs[0].make_params().method)
    atomic_write_text(summary_path, text)
    written = plot_results(rows, out_dir) if plots else []
    return EvaluationResult(rows, summary, csv_path, summary_path, written, wall, code, kept)


#: The ``code`` of a row that does not record it (a ``results.csv`` from before the column).
UNKNOWN_CODE = "unknown"


def code_summary(rows: Sequence[dict[str, Any]]) -> str:
    """The ``code`` versions of ``rows``: the one version, or every one with its count.

    Rows without a ``code`` count as :data:`UNKNOWN_CODE`; with several versions the most
    frequent comes first, e.g. ``"git 1a2b3c4 (6 runs), unknown (2 runs)"``.
    """
    counts = Counter(str(r.get("code") or UNKNOWN_CODE) for r in rows)
    if len(counts) <= 1:
        return next(iter(counts), UNKNOWN_CODE)
    return ", ".join(f"{name} ({n} run{'s' if n != 1 else ''})"
                     for name, n in counts.most_common())


def _check_result_rows(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """ParameterError unless every row of a ``results.csv`` to resume identifies its run."""
    missing = [c for c in KEY_COLUMNS if rows and c not in rows[0]]
    if missing:
        raise ParameterError(
            f"{path}: not a results.csv of cabbage evaluate (no column {missing[0]!r}); move it "
            "away or choose another output directory")
    for line, r in enumerate(rows, start=2):  # line 1 is the header
        ok = (all(isinstance(r.get(c), int) and not isinstance(r.get(c), bool)
                  for c in ("run", "seed", "target_vertices"))
              and r.get("topology") in TOPOLOGIES and r.get("failed") in (0, 1))
        if not ok:
            raise ParameterError(
                f"{path}: line {line} is damaged (its run, topology, seed, target_vertices or "
                "failed cell is not valid); move the file away or choose another output "
                "directory")


#: The file beside ``results.csv`` that records how its runs were made (for ``resume``).
SETTINGS_FILE = "settings.json"


def run_settings(specs: Sequence[RunSpec], topologies: Sequence[str]) -> dict[str, Any]:
    """What every run of an evaluation shares: target, step limit, monitoring, the topologies
    it cycles through and the parameters (all but the per-run seed), as plain JSON data."""
    first = specs[0]
    full = first.make_params()
    params = {k: (list(v) if isinstance(v, tuple) else v)
              for k in Params.names() if k != "seed" for v in (getattr(full, k),)}
    return {"max_vertices": first.max_vertices, "max_steps": first.max_steps,
            "monitor_interval": first.monitor_interval,
            "topologies": list(topologies), "params": params}


def _check_resumable(out_dir: Path, settings_path: Path, settings: dict[str, Any]) -> None:
    """ParameterError unless the evaluation in ``out_dir`` was made with ``settings``."""
    try:
        old = json.loads(settings_path.read_text())
    except FileNotFoundError:
        raise ParameterError(
            f"cannot resume {str(out_dir)!r}: it has no {SETTINGS_FILE} recording how its runs "
            "were made (evaluations before it was written), so they may not match this one; "
            "run into a new output directory") from None
    except (OSError, ValueError) as err:
        raise ParameterError(f"cannot resume {str(out_dir)!r}: its {SETTINGS_FILE} is "
                             f"unreadable ({err})") from None
    flat_old = {**{k: v for k, v in old.items() if k != "params"}, **old.get("params", {})}
    flat_new = {**{k: v for k, v in settings.items() if k != "params"}, **settings["params"]}
    diff = [f"{k} {flat_old.get(k)!r} then, {flat_new.get(k)!r} now"
            for k in sorted(set(flat_old) | set(flat_new)) if flat_old.get(k) != flat_new.get(k)]
    if diff:
        more = f" (and {len(diff) - 3} more)" if len(diff) > 3 else ""
        raise ParameterError(
            f"cannot resume {str(out_dir)!r}: its runs were made with other settings: "
            f"{'; '.join(diff[:3])}{more}; give the same options, or choose another output "
            "directory")


def code_version() -> str:
    """``git`` commit of the source tree and whether ``cabbage/`` has uncommitted changes."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, text=True,
                              capture_output=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "cabbage"], cwd=root,
                               text=True, capture_output=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
    n = len(dirty.splitlines())
    return f"git {head}" + (f" + uncommitted changes in {n} files under cabbage/" if n else "")


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    """``["dt=0.005", "strict=true"]`` -> validated ``{"dt": 0.005, "strict": True}``.

    Raises
    ------
    ParameterError
        For an item without ``=``, an unknown name or a value out of range.
    """
    changes: dict[str, Any] = {}
    for item in items:
        name, sep, value = str(item).partition("=")
        if not sep or not name.strip():
            raise ParameterError(f"parameter override {item!r} must look like NAME=VALUE")
        changes[name.strip()] = value
    validated = Params().replace(**changes)
    return {k: getattr(validated, k) for k in changes}


__all__ = [
    "CSV_COLUMNS", "KEY_COLUMNS", "PAPER_TABLE3", "PER_RUN_PARAMS", "STAGE_COLUMNS", "TOPOLOGIES",
    "UNKNOWN_CODE", "EvaluationResult", "RunSpec", "SETTINGS_FILE", "benchmark_specs",
    "check_overrides", "check_scheduler_address", "code_summary", "code_version", "empty_row",
    "evaluate", "parse_overrides", "plot_results", "prepare_out_dir", "read_csv", "run_one",
    "run_settings", "run_specs", "summarize", "summary_markdown", "warm_up", "write_csv_atomic",
]
