"""``cabbage grow``: run a growth simulation from a shape, a mesh file or a scene."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from pathlib import Path

from cabbage.atomic import writable_problem
from cabbage.errors import MeshError, ParameterError, SimulationError
from cabbage.params import Params, coerce, preset, unknown_parameter

#: keys ``--set`` documents first (any Params field is accepted)
MAIN_KEYS = ("method", "bending_stiffness", "stretch_stiffness", "collision_stiffness", "dt",
             "steepness", "cutoff")


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "grow",
        help="grow a surface and write the result",
        description="Grow a surface by differential growth and write the result (.ply keeps "
        "the growth factor and source flags as vertex properties). The default method is "
        "Cabbage-Shell (stretch and bending forces); --set method=collision grows with "
        "Cabbage-Collision (vertex-vertex repulsion within L0, growth_collision_stiffness and "
        "growth_collision_threshold).",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--init", metavar="SHAPE",
                     help="built-in initial shape: disk, annulus, mobius, punctured-torus")
    src.add_argument("--mesh", metavar="FILE", help="initial mesh file (.obj .ply .stl .off .glb)")
    src.add_argument("--scene", metavar="FILE.toml", help="scene file with the whole setup")
    p.add_argument("--seed", type=int, default=None,
                   help="random variation of the --init shape and seed of the initial jitter")
    p.add_argument("--vertices", type=int, default=None,
                   help="approximate vertex count of the --init shape")
    p.add_argument("--preset", default=None, metavar="NAME",
                   help="start from a recommended parameter set: preview (faster, for "
                        "exploring) or final (adds strict mode: a second, independent whole-mesh "
                        "check of every state; the default crossing guard already accepts no "
                        "crossing faces); --set values win over it")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help=f"set a parameter, e.g. {', '.join(MAIN_KEYS)} (repeatable)")
    p.add_argument("--max-vertices", type=int, default=None,
                   help="stop at this many vertices (default 3000 unless --max-steps is given)")
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many steps")
    p.add_argument("--out", required=True, metavar="FILE",
                   help="output mesh (.ply keeps growth factors and sources, .glb colours them; "
                        ".obj .off .stl: the surface only)")
    p.add_argument("--save-scene", metavar="FILE.toml", default=None,
                   help="also write the scene that reproduces the result")
    p.add_argument("--summary", metavar="FILE.json", default=None,
                   help="also write what the run did as JSON: how it ended, steps, time, the "
                   "mesh's metrics, the parameters, the start, the code's version (for "
                   "datasets)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar, summary or notes, except the notes that the run "
                   "will differ from what was asked (a scene's mesh file changed since it was "
                   "saved, picks that do not grow)")
    p.set_defaults(func=run)
    return p


def parse_sets(items: list[str]) -> dict[str, object]:
    """``["k=v", ...]`` -> validated-type dict; unknown keys name what is allowed."""
    out: dict[str, object] = {}
    names = Params.names()
    for item in items:
        if "=" not in item:
            raise ParameterError(f"--set expects KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        key = key.strip().replace("-", "_")
        if key not in names:
            raise ParameterError(unknown_parameter(key, " in --set"))
        out[key] = coerce(key, value)
    return out


def _check_out(path: str) -> Path:
    out = Path(path)
    if out.is_dir():
        raise ParameterError(f"--out '{path}': it is a folder; give a file in it, e.g. "
                             f"{out / 'grown.ply'}")
    from cabbage.mesh.io import WRITE_FORMATS

    if out.suffix.lower() not in WRITE_FORMATS:
        raise ParameterError(f"--out '{path}': unsupported format; allowed: "
                             f"{', '.join(WRITE_FORMATS)}")
    problem = writable_problem(out)
    if problem is not None:
        raise ParameterError(f"--out '{path}': {problem}")
    return out


def _check_precision(sim, out: Path, given: str) -> None:
    """Refuse, before the run, a 32-bit output format that cannot hold the start's shape."""
    from cabbage.mesh.io import SINGLE_PRECISION_FORMATS, single_precision_problem

    ext = out.suffix.lower()
    if ext in SINGLE_PRECISION_FORMATS:
        snap = sim.snapshot()  # in the input's units
        problem = single_precision_problem(snap.V, snap.F, ext)
        if problem:
            raise ParameterError(f"--out '{given}': {problem}")


def _check_output_file(path: str | None, option: str = "--save-scene",
                       suffix: str = ".toml", what: str = "a scene file") -> None:
    if path is None:
        return
    target = Path(path)
    if target.suffix.lower() != suffix:
        raise ParameterError(f"{option} '{path}': {what} ends in {suffix}")
    problem = writable_problem(target)
    if problem is not None:
        raise ParameterError(f"{option} '{path}': {problem}")




def build_simulation(args: argparse.Namespace):
    """The Simulation the arguments describe (validated)."""
    from cabbage.scene import Scene

    changes = preset(args.preset) if args.preset else {}
    changes.update(parse_sets(args.set))
    if args.seed is not None and args.seed < 0:
        raise ParameterError(f"--seed must be >= 0, got {args.seed}")
    if args.scene:
        if args.seed is not None or args.vertices is not None:
            raise ParameterError("--seed and --vertices go with --init (--seed also with "
                                 "--mesh), not --scene: a scene sets its own ([scene] shape_seed "
                                 "and vertices, [params] seed)")
        scene = Scene.load(args.scene)
        if changes:
            scene.params = scene.params.replace(**changes)
    elif args.mesh:
        if args.vertices is not None:
            raise ParameterError("--vertices goes with --init, not --mesh")
        scene = Scene(shape=None, mesh=str(Path(args.mesh).resolve()))
        if args.seed is not None:
            changes.setdefault("seed", args.seed)
        scene.params = Params().replace(**changes)
    else:
        from cabbage.mesh.shapes import SHAPES

        if args.init not in SHAPES:
            raise ParameterError(f"--init {args.init!r}: allowed shapes {', '.join(SHAPES)}")
        scene = Scene(shape=args.init, shape_seed=args.seed, vertices=args.vertices)
        if args.seed is not None:
            changes.setdefault("seed", args.seed)
        scene.params = Params().replace(**changes)
    max_vertices = args.max_vertices if args.max_vertices is not None else scene.max_vertices
    max_steps = args.max_steps if args.max_steps is not None else scene.max_steps
    if args.max_vertices is not None and args.max_steps is None:
        max_steps = None  # growing a saved scene bigger: its step limit would stop it at once
    if max_vertices is None and max_steps is None:
        max_vertices = 3000
    if max_vertices is not None and max_vertices < 4:
        raise ParameterError(f"--max-vertices must be at least 4, got {max_vertices}")
    if max_steps is not None and max_steps < 0:
        raise ParameterError(f"--max-steps must be >= 0, got {max_steps}")
    return scene.build(), max_vertices, max_steps


def write_result(sim, out: Path) -> None:
    """Write the simulation's current snapshot to ``out`` (atomic)."""
    from cabbage.mesh.io import write_mesh

    snap = sim.snapshot()
    write_mesh(out, snap.V, snap.F, growth=snap.growth, sources=snap.sources,
               shell_thickness=sim.params.shell_thickness)


def run(args: argparse.Namespace) -> int:
    # (imported here: the engine's modules load numba, which every other command would pay for)
    from cabbage.mesh.check import CLOSED_NOTE
    from cabbage.mesh.io import SinglePrecisionError
    from cabbage.simulation import FIRST_REFINEMENT

    out = _check_out(args.out)
    _check_output_file(args.save_scene)
    _check_output_file(args.summary, "--summary", ".json", "a summary")
    sim, max_vertices, max_steps = build_simulation(args)
    source = sim.origin.mesh_path() if sim.origin is not None else None
    if source is not None and os.path.realpath(source) == os.path.realpath(out):
        raise ParameterError(f"--out {args.out} is the mesh the run starts from, which it would "
                             "overwrite: write the grown mesh to another file")
    _check_precision(sim, out, args.out)
    if max_vertices is not None and sim.n_vertices >= max_vertices:
        if sim.n_vertices <= 300:
            coarser = "start from a smaller mesh"  # (raising the limit is the answer)
        elif getattr(args, "mesh", None):
            coarser = (f"coarsen the mesh first (cabbage prepare {shlex.quote(args.mesh)} "
                       "--vertices 300 --out coarse.ply; growth starts from about 100-300)")
        elif getattr(args, "scene", None):
            coarser = ("start the scene from fewer vertices ([scene] vertices, or its mesh "
                       "coarsened with cabbage prepare; growth starts from about 100-300)")
        else:
            coarser = "start from fewer --vertices (growth starts from about 100-300)"
        raise ParameterError(
            f"the initial surface already has {sim.n_vertices:,} vertices, at or above "
            f"--max-vertices {max_vertices:,}: raise --max-vertices, or {coarser}")
    why = sim.nothing_grows()
    if why is not None:
        if sim.mesh.nf == 1:  # no source helps: the reason says what does
            raise ParameterError(why)
        if sim.picked_ids:  # the message says how to grow from them
            raise ParameterError(f"{why} (--set sources=picked)")
        raise ParameterError(
            f"{why}; pick sources in a scene file (picked = [vertex ids] or a [[schedule]] "
            "pick) or in the app (cabbage app); on a surface with a boundary, --set "
            "sources=boundary grows from its rim")
    if sim.origin is not None:
        for k, note in enumerate(sim.origin.load_notes):
            if note == CLOSED_NOTE and sim.source_count():
                continue  # it has picked sources
            # --quiet keeps the note that the run will not repeat the saved one (batch
            # scripts run quiet, and it matters there most)
            if not args.quiet or (k == 0 and sim.origin.mesh_changed):
                print(f"cabbage grow: note: {note}", file=sys.stderr)
    later = any("sources" in e.get("set", {}) for events in sim.schedule.values()
                for e in events)  # a schedule that changes the sources may make them grow
    if sim.picked_ids and sim.params.sources == "boundary" and not later:
        n = len(sim.picked_ids)
        print(f"cabbage grow: note: {n} picked {'vertex' if n == 1 else 'vertices'} will not "
              "grow: sources = boundary grows from the rim only (--set sources=both grows "
              "from both, sources=picked from the picks alone)", file=sys.stderr)
    if not args.quiet and max_vertices is not None and \
            FIRST_REFINEMENT * sim.n_vertices > max_vertices:
        print(f"cabbage grow: note: the first steps refine a start about sevenfold, so a "
              f"start of {sim.n_vertices:,} vertices may end above --max-vertices "
              f"{max_vertices:,} (the run stops after the step that reaches it)",
              file=sys.stderr)
    bar = None
    if not args.quiet and sys.stderr.isatty():
        from tqdm import tqdm

        total = max_vertices if max_vertices is not None else max_steps
        unit = "vertices" if max_vertices is not None else "steps"
        bar = tqdm(total=total, unit=f" {unit}", file=sys.stderr, dynamic_ncols=True,
                   initial=sim.n_vertices if max_vertices else 0)

    def progress(stats) -> None:
        if bar is None:
            return
        target = stats.n_vertices if max_vertices is not None else stats.step
        bar.n = min(target, bar.total)
        bar.set_postfix_str(f"step {stats.step}", refresh=False)
        bar.refresh()

    start = time.perf_counter()
    status = 0
    message = ""
    try:
        sim.run(max_vertices=max_vertices, max_steps=max_steps, callback=progress)
    except SimulationError as err:  # a failed step, or growth stalled (Simulation.run)
        status = 1
        message = str(err)
    except KeyboardInterrupt:
        status = 130
        message = f"interrupted at step {sim.step_count}"
    finally:
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - start
    run_status = status  # how the growth ended, before any trouble writing it
    written_note = ""
    try:
        try:
            write_result(sim, out)
        except SinglePrecisionError as err:
            # the grown mesh needs more precision than the start did: keep it as a .ply
            fallback = out.with_suffix(".ply")
            if fallback.exists():
                fallback = out.with_name(out.stem + ".grown.ply")
            out = fallback
            write_result(sim, fallback)
            written_note = f"{err}; wrote {fallback} instead"
            print(f"cabbage grow: {written_note}", file=sys.stderr)
            status = max(status, 1)
    except MeshError as err:
        # the disk filled up or the folder went away during the run: do not lose the growth
        return _write_elsewhere(sim, out, err, message, status)
    if args.save_scene:
        save_scene(sim, args.save_scene, max_vertices, max_steps)
    if message:
        print(f"cabbage grow: {message}; wrote the last good state to {out}", file=sys.stderr)
    if args.summary or not args.quiet:  # (the metrics' exact check costs time on big meshes)
        record = run_record(args, sim, seconds, out, run_status, message, written_note,
                            max_vertices, max_steps)
        if args.summary:
            import json

            from cabbage.atomic import atomic_write_text

            atomic_write_text(args.summary, json.dumps(record, indent=1) + "\n")
        if not args.quiet:
            print(summary(record))
    return status


def run_record(args: argparse.Namespace, sim, seconds: float, out: Path, status: int,
               message: str, written: str, max_vertices: int | None,
               max_steps: int | None) -> dict:
    """What the run did, as plain JSON data (``--summary``; the printed summary reads it).

    ``ended`` is how the growth ended (``done``, ``failed``, ``interrupted``; ``message``
    says why), ``params`` the parameters in effect at its end and ``params_at_start`` those
    it started with (a scene's schedule may change them in between), and ``written`` where
    the mesh went (the argument: a fallback's note, or empty when it went to ``out``).
    """
    from cabbage import __version__
    from cabbage.evaluate import code_version
    from cabbage.metrics import mesh_metrics

    snap = sim.snapshot()
    stage: dict[str, float] = {}
    for s in sim.history:
        for k, v in s.stage_seconds.items():
            stage[k] = stage.get(k, 0.0) + v
    ended = {0: "done", 1: "failed", 130: "interrupted"}.get(status, "failed")
    start = ({"scene": os.path.abspath(args.scene)} if args.scene else
             {"mesh": os.path.abspath(args.mesh)} if args.mesh else
             {"init": args.init, "seed": args.seed, "vertices": args.vertices})
    return {
        "out": os.path.abspath(out), "ended": ended, "message": message,
        "written": written or f"wrote {os.path.abspath(out)}",
        "reached_max_vertices": None if max_vertices is None else sim.n_vertices >= max_vertices,
        "max_vertices": max_vertices, "max_steps": max_steps, "steps": sim.step_count,
        "seconds": seconds, "stage_seconds": stage, "start": start,
        "metrics": mesh_metrics(snap.V, snap.F), "params": sim.params.to_dict(),
        "params_at_start": sim.origin.params.to_dict() if sim.origin is not None else None,
        "version": __version__, "code": code_version(),
    }


def _write_elsewhere(sim, out: Path, err: Exception, message: str, status: int) -> int:
    """After the grown mesh could not be written to ``out``: write it as a .ply to the temporary
    folder (often another file system) and say where, or that it is lost; exit status 1 (or
    the run's own, 130 after an interrupt)."""
    import tempfile

    why = str(err).split(": ", 1)[-1]
    state = f"{sim.n_vertices:,} vertices, step {sim.step_count}"
    if message:
        print(f"cabbage grow: {message}", file=sys.stderr)
    spare = Path(tempfile.gettempdir()) / f"cabbage-grown-{os.getpid()}.ply"  # (full precision)
    try:
        write_result(sim, spare)
    except (MeshError, OSError):
        print(f"cabbage grow: error: cannot write {out}: {why}; the grown mesh ({state}) could "
              f"not be saved in {spare.parent} either and is lost", file=sys.stderr)
        return max(status, 1)
    print(f"cabbage grow: error: cannot write {out}: {why}; wrote the grown mesh ({state}) "
          f"to {spare} instead", file=sys.stderr)
    return max(status, 1)


def save_scene(sim, path: str, max_vertices: int | None, max_steps: int | None) -> None:
    """Write the scene that reproduces the mesh just written: the run's start, settings and
    events, with the limits it ran to -- ``max_steps`` its step count when it ended for
    another reason than reaching ``max_vertices`` (interrupted, stalled, failed, or
    ``max_steps`` itself)."""
    import dataclasses

    reached = max_vertices is not None and sim.n_vertices >= max_vertices
    scene = dataclasses.replace(sim.scene(), max_vertices=max_vertices,
                                max_steps=max_steps if reached else sim.step_count)
    scene.save(path)


def summary(record: dict) -> str:
    """The one-screen summary printed after a run, from its :func:`run_record`."""
    m = record["metrics"]
    stage = record["stage_seconds"]
    total = sum(stage.values()) or 1.0
    seconds = record["seconds"]
    lines = [
        f"wrote {record['out']}",
        f"  method           {record['params']['method']}",
        f"  steps            {record['steps']}   ({seconds:.2f} s, "
        f"{record['steps'] / max(seconds, 1e-9):.0f} steps/s)",
        f"  vertices, faces  {m['vertices']:,}, {m['faces']:,}",
        f"  topology         euler {m['euler']}, {m['boundary_loops']} boundary loop(s)",
        f"  face quality     mean {m['face_quality_mean']:.3f}, min {m['face_quality_min']:.3f}",
        "  dihedral^2 mean  " + (f"{m['dihedral_sq_mean']:.4f} rad^2"
                                 if m["dihedral_sq_mean"] is not None
                                 else "- (no interior edge)"),
        f"  valence mean     {m['valence_mean']:.2f}",
        f"  self-intersecting faces {m['self_intersecting_faces']}",
        "  time per stage   " + ", ".join(
            f"{k} {100 * v / total:.0f}%" for k, v in sorted(stage.items(), key=lambda kv: -kv[1])
        ),
    ]
    return "\n".join(lines)
