"""Tests of the benchmark runner (``cabbage evaluate``): CSV, summary, failures, bad input."""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import stat

import numpy as np
import pytest

from cabbage.errors import ParameterError
from cabbage.evaluate import (
    CSV_COLUMNS,
    SETTINGS_FILE,
    TOPOLOGIES,
    RunSpec,
    benchmark_specs,
    check_scheduler_address,
    evaluate,
    parse_overrides,
    read_csv,
    run_one,
    run_specs,
    summarize,
    summary_markdown,
    write_csv_atomic,
)
from cabbage.mesh.shapes import make_shape

# Small target: the initial meshes have 150-300 vertices and refine about fourfold in the
# first steps, so 900 vertices means a few real steps per run.
TARGET = 900
DETERMINISTIC = ("topology", "seed", "initial_vertices", "vertices", "faces", "steps",
                 "self_intersection", "failed", "face_quality_mean", "dihedral_sq_mean",
                 "valence_mean", "geodesic_solves")


def assert_same_value(got, want, key):
    """Strings and booleans must match exactly; numbers to 12 significant digits."""
    if isinstance(want, (str, bool)) or isinstance(got, (str, bool)):
        assert got == want, key
    else:
        assert got == pytest.approx(want, rel=1e-12), key


@pytest.fixture(scope="module")
def small_eval(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    result = evaluate(out, count=4, max_vertices=TARGET, jobs=1, in_process=True,
                      progress=False)
    return out, result


def test_csv_is_well_formed(small_eval):
    out, result = small_eval
    with open(out / "results.csv", newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        body = list(reader)
    assert tuple(header) == CSV_COLUMNS
    assert len(body) == 4
    assert all(len(line) == len(header) for line in body)
    rows = read_csv(out / "results.csv")
    # one run of each topology, seeds 0..3, in run order
    assert [r["topology"] for r in rows] == list(TOPOLOGIES)
    assert [r["seed"] for r in rows] == [0, 1, 2, 3]
    assert [r["run"] for r in rows] == [0, 1, 2, 3]
    for r in rows:
        assert r["failed"] == 0 and r["error"] == ""
        assert r["reached_target"] == 1 and r["vertices"] >= TARGET
        assert r["vertices"] > r["initial_vertices"]
        assert r["steps"] >= 1 and r["seconds"] > 0 and r["cpu_seconds"] > 0
        assert r["cpu_seconds_per_step"] * r["steps"] <= r["cpu_seconds"] + 1e-9
        assert 0.0 < r["face_quality_mean"] <= 1.0
        assert r["face_quality_min"] <= r["face_quality_mean"]
        assert r["dihedral_sq_mean"] >= 0.0
        assert r["dihedral_sq_mean"] <= r["dihedral_abs_max"] ** 2 + 1e-12
        assert 3.0 <= r["valence_mean"] <= 7.0
        # Euler's formula with 3 F = 2 E - B: mean valence = 6 - (2 B + 6 chi) / V
        assert r["valence_mean"] == pytest.approx(
            6.0 - (2.0 * r["boundary_edges"] + 6.0 * r["euler"]) / r["vertices"], rel=1e-12)
        assert r["euler"] == {"disk": 1, "annulus": 0, "mobius": 0, "punctured-torus": -1}[
            r["topology"]]
        # self-intersection flag agrees with what the checks recorded
        crossed = r["first_intersection_step"] is not None
        assert r["self_intersection"] == int(crossed)
        if r["final_self_intersecting_faces"] > 0:
            assert r["self_intersection"] == 1
        # the stage times add up to (at most) the run's wall time
        stages = sum(r[c] for c in CSV_COLUMNS if c.startswith("t_"))
        assert stages <= r["seconds"] + 1e-6
    # the in-memory rows and the file agree
    assert [r["vertices"] for r in result.rows] == [r["vertices"] for r in rows]


def test_metrics_match_an_independent_rerun(small_eval):
    """Same seed, same run: a fresh run of spec 2 reproduces its row (and its mesh size)."""
    out, _ = small_eval
    rows = read_csv(out / "results.csv")
    spec = benchmark_specs(4, TARGET)[2]
    again = run_one(spec)
    for key in DETERMINISTIC:
        assert_same_value(again[key], rows[2][key], key)
    # the initial mesh is the seeded shape
    V, _ = make_shape(spec.topology, seed=spec.seed)
    assert again["initial_vertices"] == V.shape[0]


def test_summary_table_matches_rows(small_eval):
    out, result = small_eval
    rows = read_csv(out / "results.csv")
    s = summarize(rows)
    assert s["runs"] == 4
    assert s["face_quality_mean"] == pytest.approx(np.mean([r["face_quality_mean"]
                                                            for r in rows]))
    assert s["valence_mean"] == pytest.approx(np.mean([r["valence_mean"] for r in rows]))
    text = (out / "summary.md").read_text()
    assert "| Cabbage (paper, 120 meshes) | 0 | 0 | 0.95 | 0.2 | 5.9 |" in text
    assert f"| {s['face_quality_mean']:.3g} |" in text
    for t in TOPOLOGIES:
        assert f"| {t} | 1 |" in text
    assert "mean" in text and "SPEC section 5" in text


def test_dask_local_cluster_gives_the_same_rows(tmp_path, small_eval):
    """The dask path (one worker process) returns the rows the in-process path computed."""
    out, _ = small_eval
    ref = read_csv(out / "results.csv")
    specs = benchmark_specs(4, TARGET)[1:3]
    rows = run_specs(specs, jobs=1, progress=False)
    assert [r["run"] for r in rows] == [1, 2]
    assert all(r["worker"] != ref[0]["worker"] for r in rows)  # another process did them
    for r, want in zip(rows, ref[1:3], strict=True):
        for key in DETERMINISTIC:
            assert_same_value(r[key], want[key], key)


def test_failed_runs_are_rows_not_crashes(tmp_path, monkeypatch):
    # a degenerate-face guard that trips on the first step (no allowed parameter makes it
    # trip for sure): a SimulationError, recorded
    from cabbage.simulation import Simulation

    real = Simulation._guard
    monkeypatch.setattr(Simulation, "_guard", lambda self, p, catastrophic_only=False: (
        real(self, p, True) if catastrophic_only else
        ("degenerate-face", "a face has quality 0.01 (2r/R)", "dt")))
    bad_guard = RunSpec(0, "disk", 5, max_vertices=TARGET)
    bad_param = RunSpec(1, "annulus", 6, max_vertices=TARGET, params=(("dt", 1.0),))
    bad_shape = RunSpec(2, "klein-bottle", 7, max_vertices=TARGET)
    rows = run_specs([bad_guard, bad_param, bad_shape], in_process=True, progress=False)
    assert [r["failed"] for r in rows] == [1, 1, 1]
    assert rows[0]["error"].startswith("SimulationError") and "degenerate-face" in \
        rows[0]["error"]
    assert rows[1]["error"].startswith("ParameterError") and "dt" in rows[1]["error"]
    assert "klein-bottle" in rows[2]["error"]
    # the guard rolled the simulation back: the row describes the last good (initial) mesh
    assert rows[0]["steps"] == 0 and rows[0]["vertices"] == rows[0]["initial_vertices"]
    s = summarize(rows)
    assert s["failed_pct"] == 100.0 and s["face_quality_mean"] is None
    path = tmp_path / "r.csv"
    write_csv_atomic(path, rows)
    back = read_csv(path)
    assert [r["error"] for r in back] == [r["error"] for r in rows]
    assert "Failed runs:" in summary_markdown(rows)


def test_summarize_percentages_by_hand():
    rows = [
        {"topology": "disk", "self_intersection": 1, "failed": 0, "face_quality_mean": 0.9,
         "dihedral_sq_mean": 0.01, "valence_mean": 6.0, "seconds": 2.0, "reached_target": 1},
        {"topology": "disk", "self_intersection": 0, "failed": 1, "face_quality_mean": 0.1,
         "dihedral_sq_mean": 5.0, "valence_mean": 3.0, "seconds": 1.0, "reached_target": 0},
        {"topology": "annulus", "self_intersection": 0, "failed": 0, "face_quality_mean": 0.8,
         "dihedral_sq_mean": 0.03, "valence_mean": 5.0, "seconds": 3.0, "reached_target": 1},
        {"topology": "annulus", "self_intersection": 0, "failed": 0, "face_quality_mean": 1.0,
         "dihedral_sq_mean": 0.02, "valence_mean": 5.5, "seconds": 4.0, "reached_target": 1},
    ]
    s = summarize(rows)
    assert s["self_intersection_pct"] == 25.0
    assert s["failed_pct"] == 25.0
    assert s["reached_pct"] == 75.0
    # quality metrics over the three runs that did not fail
    assert s["face_quality_mean"] == pytest.approx(0.9)
    assert s["dihedral_sq_mean"] == pytest.approx(0.02)
    assert s["valence_mean"] == pytest.approx(5.5)
    assert s["face_quality_mean_std"] == pytest.approx(math.sqrt(0.02 / 3))
    assert s["seconds_median"] == 2.5


def test_resume_keeps_finished_runs(tmp_path, small_eval):
    out, _ = small_eval
    rows = read_csv(out / "results.csv")
    write_csv_atomic(tmp_path / "results.csv", rows[:3])  # as if interrupted after 3 runs
    shutil.copy(out / SETTINGS_FILE, tmp_path / SETTINGS_FILE)
    result = evaluate(tmp_path, count=4, max_vertices=TARGET, in_process=True, resume=True,
                      progress=False, plots=False)
    got = read_csv(tmp_path / "results.csv")
    assert len(got) == 4
    assert [r["worker"] for r in got[:3]] == [r["worker"] for r in rows[:3]]  # kept
    assert got[3]["vertices"] == rows[3]["vertices"]  # rerun, same result
    assert "1 run now, 3 kept" in result.summary_path.read_text()


def test_resume_refuses_other_settings_other_runs_and_unrecorded_ones(tmp_path, small_eval):
    # resuming with --set method=collision kept the shell runs and called them Cabbage-Collision;
    # a smaller --count or another target dropped the earlier rows without a word
    out, _ = small_eval
    rows = read_csv(out / "results.csv")
    write_csv_atomic(tmp_path / "results.csv", rows)
    shutil.copy(out / SETTINGS_FILE, tmp_path / SETTINGS_FILE)
    before = (tmp_path / "results.csv").read_bytes()
    kw = dict(in_process=True, resume=True, progress=False, plots=False)
    with pytest.raises(ParameterError, match="other settings: method 'shell' then, 'collision'"):
        evaluate(tmp_path, count=4, max_vertices=TARGET, params={"method": "collision"}, **kw)
    with pytest.raises(ParameterError, match="max_vertices"):
        evaluate(tmp_path, count=4, max_vertices=TARGET + 100, **kw)
    with pytest.raises(ParameterError, match="holds 2 runs this evaluation does not plan"):
        evaluate(tmp_path, count=2, max_vertices=TARGET, **kw)
    with pytest.raises(ParameterError, match="--resume"):  # and no silent overwrite either
        evaluate(tmp_path, count=4, max_vertices=TARGET, in_process=True, progress=False,
                 plots=False)
    assert (tmp_path / "results.csv").read_bytes() == before
    (tmp_path / SETTINGS_FILE).unlink()
    with pytest.raises(ParameterError, match="no settings.json"):
        evaluate(tmp_path, count=4, max_vertices=TARGET, **kw)
    settings = json.loads((out / SETTINGS_FILE).read_text())
    assert settings["max_vertices"] == TARGET and settings["params"]["method"] == "shell"
    assert "seed" not in settings["params"]


def test_csv_write_is_atomic_and_cleans_up(tmp_path):
    path = tmp_path / "x.csv"
    write_csv_atomic(path, [{"run": 1, "topology": "disk", "seconds": 0.5, "failed": False}])
    before = path.read_text()
    with pytest.raises(AttributeError):
        write_csv_atomic(path, [{"run": 1}, None])  # fails half-way through
    assert path.read_text() == before
    assert sorted(os.listdir(tmp_path)) == ["x.csv"]


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"count": 0}, "count"),
        ({"jobs": 0}, "jobs"),
        ({"max_vertices": 2}, "max_vertices"),
        ({"params": {"dt": 5.0}}, "dt"),
        ({"params": {"no_such_knob": 1}}, "no_such_knob"),
        ({"scheduler": "localhost:8786"}, "scheduler address"),
    ],
)
def test_bad_arguments_are_refused(tmp_path, kwargs, words):
    with pytest.raises(ParameterError, match=words):
        evaluate(tmp_path, **{"count": 4, "max_vertices": TARGET, **kwargs})
    assert not (tmp_path / "results.csv").exists()


def test_unwritable_output_dir(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(ParameterError, match="cannot write to output directory"):
        evaluate(blocker / "out", count=1, max_vertices=TARGET, in_process=True)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
    if os.access(ro, os.W_OK):  # root ignores permission bits
        return
    with pytest.raises(ParameterError, match="cannot write"):
        evaluate(ro, count=1, max_vertices=TARGET, in_process=True)


def test_unreachable_scheduler_is_a_parameter_error(monkeypatch):
    import cabbage.evaluate

    monkeypatch.setattr(cabbage.evaluate, "CONNECT_TIMEOUT", "2s")
    with pytest.raises(ParameterError, match="cannot connect to the dask scheduler"):
        run_specs(benchmark_specs(1, TARGET), scheduler="tcp://127.0.0.1:9", progress=False)


def test_topology_subset():
    specs = benchmark_specs(5, TARGET, seed0=7, topologies=("mobius", "disk"))
    assert [(s.topology, s.seed) for s in specs] == [
        ("mobius", 7), ("disk", 8), ("mobius", 9), ("disk", 10), ("mobius", 11)]
    with pytest.raises(ParameterError, match="unknown topology 'torus'"):
        benchmark_specs(2, TARGET, topologies=("torus",))


def test_scheduler_address_and_overrides_parsing():
    assert check_scheduler_address(" tcp://10.0.0.5:8786 ") == "tcp://10.0.0.5:8786"
    for bad in ("10.0.0.5:8786", "http://x:1", "tcp://", "tcp://h:99999", "tcp://a b:1"):
        with pytest.raises(ParameterError):
            check_scheduler_address(bad)
    assert parse_overrides(["dt=0.005", "strict=true", "geodesic_refresh=5"]) == {
        "dt": 0.005, "strict": True, "geodesic_refresh": 5}
    for bad in (["dt"], ["=3"], ["dt=abc"], ["geodesic_refresh=0"]):
        with pytest.raises(ParameterError):
            parse_overrides(bad)


def test_cli_bad_count_exits_2(tmp_path, capsys):
    from cabbage.cli import main

    assert main(["evaluate", "--count", "0", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--count" in err[0]
    assert main(["evaluate", "--count", "2", "--scheduler", "nonsense", "--out",
                 str(tmp_path)]) == 2
    assert "scheduler address" in capsys.readouterr().err


def test_check_every_step_counts_every_accepted_state(tmp_path, capsys):
    """Test mode: every accepted state is checked exactly; the guard lets none cross."""
    from cabbage.cli import main

    status = main(["evaluate", "--count", "2", "--max-vertices", "700", "--in-process",
                   "--check-every-step", "--no-plots", "--quiet", "--out", str(tmp_path)])
    assert status == 0
    rows = read_csv(tmp_path / "results.csv")
    for r in rows:
        assert r["checked_states"] == r["steps"] > 0
        assert r["crossing_states"] == 0 and r["self_intersection"] == 0
    text = (tmp_path / "summary.md").read_text()
    assert f"Accepted states checked exactly: {sum(r['steps'] for r in rows):,}" in text


# --------------------------------------------------------------------------- review findings


def test_seed_and_monitor_interval_are_not_overrides(tmp_path, capsys):
    """``--set seed=5`` replaced every run's seed while the CSV still said 0, 1, ...;
    ``--set monitor_interval=3`` applied while the summary said every 10 steps."""
    from cabbage.cli import main

    with pytest.raises(ParameterError, match=r"seed cannot be .*seed0 \(--seed0\)"):
        benchmark_specs(4, TARGET, params={"seed": 5})
    with pytest.raises(ParameterError, match=r"monitor_interval cannot .*--monitor-interval"):
        benchmark_specs(4, TARGET, params={"monitor_interval": 3})
    with pytest.raises(ParameterError, match="seed cannot be"):
        evaluate(tmp_path, count=1, max_vertices=TARGET, in_process=True, progress=False,
                 plots=False, params={"seed": 5, "dt": 0.01})
    assert not (tmp_path / "results.csv").exists()
    for item in ("seed=5", "monitor-interval=3"):
        status = main(["evaluate", "--count", "1", "--max-vertices", "500", "--in-process",
                       "--quiet", "--no-plots", "--set", item, "--out", str(tmp_path / "x")])
        err = capsys.readouterr().err.strip().splitlines()
        assert status == 2 and len(err) == 1 and "cannot be a parameter override" in err[0]
    assert not (tmp_path / "x" / "results.csv").exists()


def test_code_summary_by_hand():
    from cabbage.evaluate import code_summary

    assert code_summary([{"code": "git a"}, {"code": "git a"}]) == "git a"
    assert code_summary([{"code": "git a"}, {"code": ""}, {}, {"code": "git b"},
                         {"code": None}]) == "unknown (3 runs), git a (1 run), git b (1 run)"
    assert code_summary([]) == "unknown"


def test_every_row_records_its_code_and_resume_reports_mixed_code(tmp_path, small_eval,
                                                                  capsys):
    from cabbage.cli import main
    from cabbage.evaluate import code_version

    out, result = small_eval
    here = code_version()
    rows = read_csv(out / "results.csv")
    assert "code" in CSV_COLUMNS and result.code == here
    assert [r["code"] for r in rows] == [here] * 4
    assert f"- code: {here}\n" in (out / "summary.md").read_text()
    # two rows of other code, one of a CSV from before the column (an empty cell)
    old = [dict(r, code="git 0ld0ld0") for r in rows[:2]] + [dict(rows[2], code=None)]
    write_csv_atomic(tmp_path / "results.csv", old)
    shutil.copy(out / SETTINGS_FILE, tmp_path / SETTINGS_FILE)
    status = main(["evaluate", "--count", "4", "--max-vertices", str(TARGET), "--in-process",
                   "--resume", "--no-plots", "--quiet", "--out", str(tmp_path)])
    assert status == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "note: 3 of the 3 runs kept" in err[0]
    assert "git 0ld0ld0 (2 runs)" in err[0] and "unknown (1 run)" in err[0]
    got = read_csv(tmp_path / "results.csv")
    assert [r["code"] for r in got] == ["git 0ld0ld0", "git 0ld0ld0", "unknown", here]
    text = (tmp_path / "summary.md").read_text()
    code_line = next(line for line in text.splitlines() if line.startswith("- code: "))
    for part in ("git 0ld0ld0 (2 runs)", "unknown (1 run)", f"{here} (1 run)"):
        assert part in code_line
    # a results.csv from before the column: its rows are kept as "unknown"
    older = tmp_path / "older"
    older.mkdir()
    write_csv_atomic(older / "results.csv", rows[:3], [c for c in CSV_COLUMNS if c != "code"])
    shutil.copy(out / SETTINGS_FILE, older / SETTINGS_FILE)
    again = evaluate(older, count=4, max_vertices=TARGET, in_process=True, resume=True,
                     progress=False, plots=False)
    assert [r["code"] for r in read_csv(older / "results.csv")] == ["unknown"] * 3 + [here]
    assert again.kept == 3 and f"unknown (3 runs), {here} (1 run)" in \
        again.summary_path.read_text()


@pytest.mark.parametrize("damage", ["truncate", "short line", "garbage row"])
def test_resume_refuses_a_damaged_results_csv(tmp_path, small_eval, capsys, damage):
    from cabbage.cli import main

    out, _ = small_eval
    text = (out / "results.csv").read_text()
    lines = text.splitlines(keepends=True)
    if damage == "truncate":  # cut in the middle of the third run's line
        bad = "".join(lines[:3]) + lines[3][: len(lines[3]) // 2]
        line = 4
    elif damage == "short line":
        bad = text + "garbage,,,\n"
        line = 6
    else:  # as many cells as the header, but no run in them
        bad = text + "garbage" + "," * (len(CSV_COLUMNS) - 1) + "\n"
        line = 6
    (tmp_path / "results.csv").write_text(bad)
    shutil.copy(out / SETTINGS_FILE, tmp_path / SETTINGS_FILE)
    with pytest.raises(ParameterError, match=rf"results.csv: line {line} is damaged.*move"):
        evaluate(tmp_path, count=4, max_vertices=TARGET, in_process=True, resume=True,
                 progress=False, plots=False)
    status = main(["evaluate", "--count", "4", "--max-vertices", str(TARGET), "--in-process",
                   "--resume", "--no-plots", "--quiet", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1
    assert f"line {line}" in err[0] and "choose another output directory" in err[0]
    assert (tmp_path / "results.csv").read_text() == bad  # left as it was


def test_read_csv_names_the_line_of_a_damaged_file(tmp_path):
    path = tmp_path / "r.csv"
    path.write_text("run,topology\n0,disk\n1,annulus,extra\n")
    with pytest.raises(ParameterError, match=r"r.csv: line 3 is damaged \(3 cells where the "
                                             r"header has 2\)"):
        read_csv(path)
    path.write_bytes(b"run,topology\n0,disk\n1,\xff\n")
    with pytest.raises(ParameterError, match="not UTF-8"):
        read_csv(path)
    path.write_text("run,topology,label\n0,disk,007\n\n")  # a blank line is no row
    assert read_csv(path) == [{"run": 0, "topology": "disk", "label": "007"}]


def test_empty_out_is_refused(tmp_path, monkeypatch, capsys):
    from cabbage.cli import main

    monkeypatch.chdir(tmp_path)
    for out in ("", "  "):
        with pytest.raises(ParameterError, match="is blank"):
            evaluate(out, count=1, max_vertices=500, in_process=True, progress=False,
                     plots=False)
        status = main(["evaluate", "--count", "1", "--max-vertices", "500", "--in-process",
                       "--quiet", "--no-plots", "--out", out])
        err = capsys.readouterr().err.strip().splitlines()
        assert status == 2 and len(err) == 1 and "names no folder" in err[0]
    assert os.listdir(tmp_path) == []


def test_interrupt_after_every_run_finished_says_so(tmp_path, monkeypatch, capsys):
    """Interrupted while writing the summary: the message said '--resume runs the others'
    (there were none); it says that --resume writes the summary and plots, which it does."""
    import cabbage.evaluate
    from cabbage.cli import main

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    argv = ["evaluate", "--count", "2", "--max-vertices", "600", "--in-process", "--quiet",
            "--no-plots", "--out", str(tmp_path)]
    monkeypatch.setattr(cabbage.evaluate, "summary_markdown", interrupted)
    assert main(argv) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "all 2 runs finished" in err[0]
    assert "--resume writes them" in err[0] and "runs the others" not in err[0]
    assert not (tmp_path / "summary.md").exists()
    monkeypatch.undo()
    assert main([*argv, "--resume"]) == 0
    assert "0 run now, 2 kept" in (tmp_path / "summary.md").read_text()


def test_interrupt_message_counts_finished_runs(tmp_path, small_eval):
    from cabbage.commands.evaluate import interrupted_message

    out, _ = small_eval
    rows = read_csv(out / "results.csv")
    assert interrupted_message(tmp_path, 4) == "interrupted before any run finished"
    write_csv_atomic(tmp_path / "results.csv", [rows[0], dict(rows[1], failed=1)])
    text = interrupted_message(tmp_path, 4)
    assert "1 finished run is in" in text and "runs the others and runs the 1 failed run " \
        "again" in text


def test_local_workers_ignore_ctrl_c():
    """A Ctrl-C reaches the whole process group: the workers must leave it to this process
    (which closes the cluster) instead of dying with tracebacks."""
    import signal
    import time

    from cabbage.evaluate import _open_client

    client, cluster = _open_client(1, None)
    try:
        # this thread still takes Ctrl-C (the mask was restored after the start)
        assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, [])
        (pid,) = client.run(os.getpid).values()
        os.kill(pid, signal.SIGINT)
        time.sleep(1.0)
        assert list(client.run(os.getpid).values()) == [pid]  # the same process, alive
        assert client.submit(sum, [1, 2], pure=False).result(timeout=30) == 3
    finally:
        client.close()
        cluster.close()


def test_empty_topology_entries_and_crowded_jobs(tmp_path, monkeypatch, capsys):
    import cabbage.evaluate
    from cabbage.cli import main

    with pytest.raises(ParameterError, match="empty entry"):
        benchmark_specs(2, TARGET, topologies=("disk", ""))
    status = main(["evaluate", "--count", "1", "--max-vertices", "500", "--in-process",
                   "--quiet", "--no-plots", "--topologies", "disk,,annulus", "--out",
                   str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "'disk,,annulus' has an empty entry" in err[0]
    assert not (tmp_path / "results.csv").exists()

    # --jobs above the cores: a note, not a refusal (the evaluation itself stubbed out)
    def stub(*args, **kwargs):
        raise ParameterError("stub")

    monkeypatch.setattr(cabbage.evaluate, "evaluate", stub)
    cores = os.cpu_count() or 1
    for jobs, notes in ((cores + 1, 1), (cores, 0)):
        assert main(["evaluate", "--jobs", str(jobs), "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 + notes and err[-1].endswith("stub")
        if notes:
            assert f"--jobs {jobs} is more than the {cores} cores" in err[0]
