"""``cabbage tradeoff``: measure what each speed/accuracy knob of the simulation trades."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from cabbage.errors import ParameterError


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``tradeoff`` subcommand to ``sub``."""
    p = sub.add_parser(
        "tradeoff",
        help="time per step against accuracy for the geodesic refresh, dt, collision and "
        "the growth method",
        description="Sweep one knob at a time from the defaults (geodesic refresh interval and "
        "growth tolerance, time step, corrective collision on/off, stiffness and radius, the "
        "crossing guard on/off, growth method and the growth-driving collision's stiffness "
        "and threshold) on "
        "seeded meshes of the four topologies, measuring time per step, self-intersections, "
        "quality metrics and the growth-field error of carrying g between geodesic refreshes; "
        "and compare the heat method with the exact geodesic distance (needs the optional "
        "package pygeodesic). Writes DIR/tradeoff.csv, DIR/geodesics.csv, "
        "DIR/geodesics_scaling.csv, DIR/tradeoff.md and plots; a DIR that already holds a "
        "study is refused (a study is not resumed).",
    )
    p.add_argument("--knobs", default=None, metavar="SPEC",
                   help="knobs and values, e.g. 'dt=0.005,0.02;geodesic_refresh=1,50' "
                   "(a bare name takes the built-in values; 'none': only the baseline and "
                   "--presets); default: all built-in sweeps")
    p.add_argument("--meshes-per-topology", type=int, default=1,
                   help="seeded initial meshes of each topology (default 1)")
    p.add_argument("--max-vertices", type=int, default=3000,
                   help="vertex target of every run (default 3000)")
    p.add_argument("--seed0", type=int, default=1000, help="first mesh seed (default 1000)")
    p.add_argument("--jobs", type=int, default=2, help="local dask workers (default 2)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running dask scheduler, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--in-process", action="store_true", help="run sequentially, without dask")
    p.add_argument("--presets", default=None, metavar="LIST",
                   help="also run these presets as whole parameter sets, e.g. preview,final")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a base parameter of every run (repeatable), e.g. method=collision "
                   "to sweep the knobs of Cabbage-Collision (not seed)")
    p.add_argument("--no-geodesics", action="store_true",
                   help="skip the heat-method vs exact geodesic comparison")
    p.add_argument("--no-plots", action="store_true", help="do not write plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run the study; exit status 0."""
    from cabbage.commands.evaluate import (
        _dash_to_underscore,
        check_out_option,
        note_jobs,
        split_list,
    )
    from cabbage.evaluate import check_scheduler_address, parse_overrides
    from cabbage.params import PRESETS
    from cabbage.tradeoff import parse_knobs, tradeoff

    if args.meshes_per_topology < 1:
        raise ParameterError(
            f"--meshes-per-topology must be at least 1, got {args.meshes_per_topology}")
    if args.jobs < 1:
        raise ParameterError(f"--jobs must be at least 1, got {args.jobs}")
    if args.max_vertices < 4:
        raise ParameterError(f"--max-vertices must be at least 4, got {args.max_vertices}")
    if args.seed0 < 0:
        raise ParameterError(f"--seed0 must be >= 0, got {args.seed0}")
    if args.scheduler:
        check_scheduler_address(args.scheduler)
    check_out_option(args.out)
    knobs = parse_knobs(args.knobs) if args.knobs is not None else None
    base = parse_overrides(_dash_to_underscore(item) for item in args.set)
    presets = split_list("--presets", args.presets, tuple(PRESETS)) \
        if args.presets is not None else ()
    note_jobs("tradeoff", args.jobs, args.scheduler, args.in_process)
    try:
        result = tradeoff(
            args.out, knobs=knobs, meshes_per_topology=args.meshes_per_topology,
            max_vertices=args.max_vertices, seed0=args.seed0, jobs=args.jobs,
            scheduler=args.scheduler, in_process=args.in_process,
            geodesics=not args.no_geodesics, progress=not args.quiet and sys.stderr.isatty(),
            plots=not args.no_plots, presets=presets, params=base,
        )
    except KeyboardInterrupt:
        print(f"cabbage tradeoff: {interrupted_message(Path(args.out))}", file=sys.stderr)
        return 130
    if not args.quiet:
        print(f"{len(result.rows)} runs in {result.wall_seconds:.0f} s; wrote "
              + ", ".join(str(p) for p in result.paths), file=sys.stderr)
    return 0


def interrupted_message(out: Path) -> str:
    """What an interrupted study in ``out`` kept, in one line."""
    from cabbage.evaluate import read_csv

    def rows(name: str) -> list[dict[str, Any]]:
        try:
            return read_csv(out / name) if (out / name).exists() else []
        except (OSError, ParameterError):
            return []

    runs = rows("tradeoff.csv")
    meshes = {(r.get("topology"), r.get("seed")) for r in rows("geodesics.csv")}
    kept = []
    if meshes:
        kept.append(f"the geodesic comparison of {len(meshes)} "
                    f"mesh{'es' if len(meshes) != 1 else ''} is in {out / 'geodesics.csv'}")
    if runs:
        kept.append(f"{len(runs)} finished knob run{'s' if len(runs) != 1 else ''} "
                    f"{'are' if len(runs) != 1 else 'is'} in {out / 'tradeoff.csv'}")
    if not kept:
        return "interrupted before any run finished"
    report = "the plots may be missing" if (out / "tradeoff.md").exists() else \
        "tradeoff.md and the plots were not written"
    return (f"interrupted; {' and '.join(kept)} ({report}); a study is not resumed: run it "
            "again into another folder")
