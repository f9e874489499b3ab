"""What self-intersection monitoring, strict mode and the crossing guard cost.

For one seeded mesh of each topology, grown to ``--max-vertices`` vertices, six modes (the
first four with the crossing guard off):

* ``off``        -- no self-intersection check during the run (``monitor_interval = 0``);
* ``monitor-10`` -- exact check every 10 steps, records the first step with crossing faces
  (what ``cabbage evaluate`` uses);
* ``monitor-1``  -- exact check every step (the same checks strict mode makes, no retries);
* ``strict``     -- exact check every step; a step that made faces cross is undone and retried
  with half the time step (``strict_retries`` times), so "no faces cross" holds by construction;
* ``guard``      -- the crossing guard (the default): an exact check of every step by local
  certificates, and a step that made faces cross is grown again with their vertices held back;
* ``guard + check every step`` -- the same, with the independent whole-mesh check of every
  accepted state on top (what the tests and ``cabbage evaluate --check-every-step`` do).

Modes run interleaved per mesh after a warm-up that compiles every kernel.

Then the same with a stressed setting (``--stress``, default ``collision=false``: corrective
collision off, where faces do cross) for ``monitor-1``, ``strict`` and the guard, to show what
strict mode and the guard buy and what their retries cost.  Finally, the cost of one exact
check against mesh size, timed on snapshots of the ``off`` runs.

Prints markdown tables; ``--out DIR`` also writes ``strict.csv``, ``check_cost.csv`` and
``strict.md`` there.  Times are CPU seconds of the process (wall time is shown too): other jobs
on a shared machine disturb them far less than wall time.

Usage::

    python benchmarks/bench_strict.py [--max-vertices 3000] [--seed0 2000] [--jobs 1]
                                      [--stress collision=false] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from cabbage.evaluate import (  # noqa: E402
    CSV_COLUMNS,
    TOPOLOGIES,
    RunSpec,
    code_version,
    parse_overrides,
    prepare_out_dir,
    run_one,
    run_specs,
    write_csv_atomic,
)

MODES = {
    "off": {"monitor_interval": 0, "crossing_guard": False},
    "monitor-10": {"monitor_interval": 10, "crossing_guard": False},
    "monitor-1": {"monitor_interval": 1, "crossing_guard": False},
    "strict": {"strict": True, "crossing_guard": False},
    "guard": {"monitor_interval": 0, "crossing_guard": True},
    "guard + check every step": {"monitor_interval": 1, "crossing_guard": True},
}


class CheckTimer:
    """Observer: every ``every`` steps, time one exact self-intersection check."""

    def __init__(self, every: int = 10) -> None:
        self.every = every
        self.samples: list[tuple[int, float, int]] = []

    def __call__(self, sim, stats) -> None:
        from cabbage.intersect import self_intersecting_faces

        if stats.step % self.every:
            return
        snap = sim.snapshot()
        t = time.process_time()
        bad = int(self_intersecting_faces(snap.V, snap.F).sum())
        self.samples.append((snap.n_vertices, time.process_time() - t, bad))

    def results(self) -> dict:
        return {"check_samples": json.dumps(self.samples)}


def timed_run(spec: RunSpec) -> dict:
    """run_one, with check timing on the ``off`` runs (module level: dask imports it)."""
    if spec.label == "off":
        return run_one(spec, observer=CheckTimer(10))
    return run_one(spec)


def specs_for(max_vertices: int, seed0: int, stress: dict, max_steps: int) -> list[RunSpec]:
    """Modes interleaved per mesh (off, monitor-10, ... for the disk, then the annulus, ...),
    so that a change of machine load affects every mode alike."""
    tag = ",".join(f"{k}={v}" for k, v in stress.items())
    plan = [(mode, params) for mode, params in MODES.items()]
    plan += [(f"{mode} [{tag}]", {**MODES[mode], **stress})
             for mode in ("monitor-1", "strict", "guard + check every step")]
    specs = []
    for i, topology in enumerate(TOPOLOGIES):
        for label, params in plan:
            p = dict(params)
            mi = p.pop("monitor_interval", 0)
            specs.append(RunSpec(len(specs), topology, seed0 + i, max_vertices, max_steps,
                                 monitor_interval=mi, params=tuple(sorted(p.items())),
                                 label=label))
    return specs


def _mean(vals):
    vals = [v for v in vals if v is not None]
    return statistics.fmean(vals) if vals else None


def _f(v, d=3):
    return "–" if v is None else f"{v:.{d}g}" if isinstance(v, float) else str(v)


def table(rows: list[dict]) -> str:
    labels = list(dict.fromkeys(r["label"] for r in rows))
    base = {r["topology"]: r for r in rows if r["label"] == "off" and not r["failed"]}
    lines = ["| mode | runs | failed | reached target | runs with crossing faces | "
             "final crossing faces (mean) | steps | CPU ms/step | CPU s/run | wall s/run | "
             "overhead/step vs off | strict retries (mean) | guard rounds (mean) |",
             "|---" * 13 + "|"]
    for label in labels:
        g = [r for r in rows if r["label"] == label]
        ok = [r for r in g if not r["failed"]]
        over = [r["cpu_seconds_per_step"] / base[r["topology"]]["cpu_seconds_per_step"] - 1.0
                for r in ok if r["topology"] in base and r.get("cpu_seconds_per_step")]
        lines.append(
            f"| {label} | {len(g)} | {sum(r['failed'] for r in g)} | "
            f"{sum(int(r['reached_target'] or 0) for r in g)} | "
            f"{sum(int(r['self_intersection'] or 0) for r in g)} | "
            f"{_f(_mean(r['final_self_intersecting_faces'] for r in g))} | "
            f"{_f(_mean(r['steps'] for r in ok))} | "
            f"{_f(1e3 * _mean(r['cpu_seconds_per_step'] for r in ok) if ok else None)} | "
            f"{_f(_mean(r['cpu_seconds'] for r in ok))} | "
            f"{_f(_mean(r['seconds'] for r in ok))} | "
            f"{'–' if not over or label == 'off' else f'{100 * statistics.fmean(over):+.0f} %'}"
            f" | {_f(_mean(r['strict_retries'] for r in ok))} | "
            f"{_f(_mean(r.get('guard_rounds') for r in ok))} |"
        )
    return "\n".join(lines)


def check_cost(rows: list[dict]) -> tuple[str, list[dict]]:
    samples = []
    for r in rows:
        if r["label"] == "off" and r.get("check_samples"):
            for n, sec, bad in json.loads(r["check_samples"]):
                samples.append({"topology": r["topology"], "vertices": n, "seconds": sec,
                                "crossing_faces": bad})
    bins = [(0, 1000), (1000, 2000), (2000, 3500), (3500, 10**9)]
    lines = ["| vertices | checks | CPU ms per exact check (mean) | CPU µs per vertex |",
             "|---|---|---|---|"]
    for lo, hi in bins:
        s = [x for x in samples if lo <= x["vertices"] < hi]
        if not s:
            continue
        ms = 1e3 * statistics.fmean(x["seconds"] for x in s)
        per = 1e6 * statistics.fmean(x["seconds"] / x["vertices"] for x in s)
        lines.append(f"| {lo}-{hi if hi < 10**9 else '∞'} | {len(s)} | {ms:.1f} | {per:.1f} |")
    return "\n".join(lines), samples


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--max-vertices", type=int, default=3000)
    ap.add_argument("--seed0", type=int, default=2000)
    ap.add_argument("--max-steps", type=int, default=1000,
                    help="step limit per run (a stalled strict run stops here)")
    ap.add_argument("--jobs", type=int, default=1,
                    help="parallel dask workers (default 1: sequential, in this process)")
    ap.add_argument("--stress", action="append", default=None, metavar="KEY=VALUE",
                    help="parameters of the stressed setting (default collision=false)")
    ap.add_argument("--out", default=None, metavar="DIR")
    args = ap.parse_args(argv)
    stress = parse_overrides(args.stress or ["collision=false"])
    specs = specs_for(args.max_vertices, args.seed0, stress, args.max_steps)
    out_dir = prepare_out_dir(args.out) if args.out else None
    t0 = time.perf_counter()
    rows = run_specs(specs, timed_run, jobs=args.jobs, in_process=args.jobs == 1,
                     desc="bench_strict", warm=True)
    wall = time.perf_counter() - t0
    cost_md, samples = check_cost(rows)
    text = "\n".join([
        f"# Cost of self-intersection monitoring and strict mode ({args.max_vertices} "
        f"vertices, step limit {args.max_steps}, seeds {args.seed0}-{args.seed0 + 3}, "
        f"{os.cpu_count()} CPUs, "
        f"load average {os.getloadavg()[0]:.1f} at the end, {wall:.0f} s, {code_version()})",
        "", table(rows), "", "Cost of one exact self-intersection check of the whole mesh:", "",
        cost_md, "",
    ])
    print(text)
    failed = [r for r in rows if r["failed"]]
    for r in failed:
        print(f"failed: {r['label']} {r['topology']}: {r['error']}")
    if out_dir is not None:
        write_csv_atomic(out_dir / "strict.csv", rows, (*CSV_COLUMNS, "check_samples"))
        write_csv_atomic(out_dir / "check_cost.csv", samples,
                         ("topology", "vertices", "seconds", "crossing_faces"))
        (out_dir / "strict.md").write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
