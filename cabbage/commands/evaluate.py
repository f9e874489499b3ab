"""``cabbage evaluate``: the paper's benchmark (its Table 3) on random initial meshes."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from cabbage.errors import ParameterError


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``evaluate`` subcommand to ``sub``."""
    p = sub.add_parser(
        "evaluate",
        help="the paper's 120-mesh benchmark (Table 3 metrics)",
        description="Grow random initial meshes, spread evenly over disk, annulus, Moebius band "
        "and punctured torus, to a vertex target with self-intersection monitoring, and write "
        "DIR/results.csv (one row per run), DIR/summary.md (the paper's Table 3 layout) and "
        "plots. Runs in parallel through dask.distributed: a local cluster by default, an "
        "existing one with --scheduler.",
    )
    p.add_argument("--count", type=int, default=120, help="number of runs (default 120)")
    p.add_argument("--max-vertices", type=int, default=3000,
                   help="vertex target of every run (default 3000)")
    p.add_argument("--max-steps", type=int, default=5000,
                   help="give up on a run after this many steps (default 5000)")
    p.add_argument("--jobs", type=int, default=2,
                   help="worker processes of the local dask cluster (default 2)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running dask scheduler, e.g. tcp://10.0.0.5:8786 "
                   "(its workers need cabbage installed)")
    p.add_argument("--in-process", action="store_true",
                   help="run sequentially in this process, without dask")
    p.add_argument("--seed0", type=int, default=0, help="seed of run 0; run i uses seed0 + i")
    p.add_argument("--topologies", default=None, metavar="LIST",
                   help="comma-separated topology types to cycle through (default all four: "
                   "disk,annulus,mobius,punctured-torus)")
    p.add_argument("--monitor-interval", type=int, default=10,
                   help="check self-intersection every N steps (default 10; 0 = final mesh "
                   "only)")
    p.add_argument("--check-every-step", action="store_true",
                   help="test mode: check every accepted state exactly (--monitor-interval 1); "
                   "results.csv counts the checked states and those with crossing faces")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a simulation parameter for every run (repeatable), e.g. "
                   "strict=true (not seed or monitor_interval: use --seed0 and "
                   "--monitor-interval)")
    p.add_argument("--resume", action="store_true",
                   help="keep finished runs of an existing DIR/results.csv, run the rest and the "
                   "failed ones again (the same options as the runs kept, as DIR/settings.json "
                   "records them; without --resume, a DIR that holds results is refused, not "
                   "overwritten)")
    p.add_argument("--no-plots", action="store_true", help="do not write plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; exit status 0 (even when some runs failed: they are results)."""
    from cabbage.evaluate import TOPOLOGIES, evaluate, parse_overrides

    if args.count < 1:
        raise ParameterError(f"--count must be at least 1, got {args.count}")
    if args.jobs < 1:
        raise ParameterError(f"--jobs must be at least 1, got {args.jobs}")
    if args.max_vertices < 4:
        raise ParameterError(f"--max-vertices must be at least 4, got {args.max_vertices}")
    if args.max_steps < 1:
        raise ParameterError(f"--max-steps must be at least 1, got {args.max_steps}")
    if args.monitor_interval < 0:
        raise ParameterError(f"--monitor-interval must be >= 0, got {args.monitor_interval}")
    if args.check_every_step:
        args.monitor_interval = 1
    if args.seed0 < 0:
        raise ParameterError(f"--seed0 must be >= 0, got {args.seed0}")
    check_out_option(args.out)
    overrides = parse_overrides(_dash_to_underscore(item) for item in args.set)
    topologies = TOPOLOGIES
    if args.topologies is not None:
        topologies = split_list("--topologies", args.topologies, TOPOLOGIES)
    note_jobs("evaluate", args.jobs, args.scheduler, args.in_process)
    try:
        result = evaluate(
            args.out, count=args.count, max_vertices=args.max_vertices, jobs=args.jobs,
            scheduler=args.scheduler, seed0=args.seed0, max_steps=args.max_steps,
            monitor_interval=args.monitor_interval, params=overrides, topologies=topologies,
            in_process=args.in_process, resume=args.resume,
            progress=not args.quiet and sys.stderr.isatty(), plots=not args.no_plots,
        )
    except KeyboardInterrupt:
        print(f"cabbage evaluate: {interrupted_message(Path(args.out), args.count)}",
              file=sys.stderr)
        return 130
    if args.resume and result.kept:
        other = [r for r in result.rows if r.get("code") != result.code]
        if other:
            from cabbage.evaluate import code_summary

            print(f"cabbage evaluate: note: {len(other)} of the {result.kept} runs kept were "
                  f"made by other code than this ({result.code}): {code_summary(other)}; "
                  "summary.md lists every version", file=sys.stderr)
    if not args.quiet:
        s = result.summary
        print(
            f"{s['runs']} runs in {result.wall_seconds:.0f} s: self-intersection "
            f"{s['self_intersection_pct']:.1f} %, failed {s['failed_pct']:.1f} %, face quality "
            f"{_f(s.get('face_quality_mean'))}, mean theta^2 {_f(s.get('dihedral_sq_mean'))}, "
            f"valence {_f(s.get('valence_mean'))}",
            file=sys.stderr,
        )
        print(f"wrote {result.csv_path}, {result.summary_path}"
              + "".join(f", {p}" for p in result.plots), file=sys.stderr)
    return 0


def interrupted_message(out: Path, count: int) -> str:
    """What an interrupted evaluation of ``count`` runs into ``out`` kept, in one line."""
    from cabbage.evaluate import read_csv

    csv_path = out / "results.csv"
    try:
        rows = read_csv(csv_path) if csv_path.exists() else []
    except (OSError, ParameterError):
        rows = []
    failed = sum(1 for r in rows if r.get("failed"))
    again = f" and runs the {failed} failed {_runs(failed)} again" if failed else ""
    if not rows:
        return "interrupted before any run finished"
    if len(rows) >= count:
        return (f"interrupted after all {count} runs finished: they are in {csv_path}, but "
                f"summary.md and the plots were not written; the same command with --resume "
                f"writes them{again}")
    ok = len(rows) - failed
    return (f"interrupted; {ok} finished {_runs(ok)} {'is' if ok == 1 else 'are'} in "
            f"{csv_path}: the same command with --resume runs the others{again}")


def _runs(n: int) -> str:
    return "run" if n == 1 else "runs"


def check_out_option(out: str) -> None:
    """Refuse an empty or blank ``--out`` (it would write into the current directory)."""
    if not out.strip():
        raise ParameterError(f"--out {out!r} names no folder (it would write into the current "
                             "directory); give one, e.g. --out results")


def split_list(option: str, text: str, allowed: tuple[str, ...] | None = None
               ) -> tuple[str, ...]:
    """``"a, b"`` -> ``("a", "b")``; an empty entry (``"a,,b"``, ``""``, ``"a,"``) is refused.

    Raises
    ------
    ParameterError
        Naming the option and, when given, the allowed names.
    """
    items = tuple(t.strip() for t in text.split(","))
    if any(not t for t in items):
        names = f"; allowed: {', '.join(allowed)}" if allowed else ""
        raise ParameterError(f"{option} {text!r} has an empty entry: give comma-separated "
                             f"names{names}")
    return items


def note_jobs(command: str, jobs: int, scheduler: str | None, in_process: bool) -> None:
    """A one-line note when a local cluster would have more workers than the machine cores."""
    cores = os.cpu_count() or 1
    if not scheduler and not in_process and jobs > cores:
        print(f"cabbage {command}: note: --jobs {jobs} is more than the {cores} cores of this "
              "machine; the runs will compete for them (each takes longer, and its times "
              "measure the crowding)", file=sys.stderr)


def _dash_to_underscore(item: str) -> str:
    key, sep, value = item.partition("=")
    return key.replace("-", "_") + sep + value


def _f(value: float | None) -> str:
    return "-" if value is None else f"{value:.3g}"
