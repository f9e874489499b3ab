"""Tests of the speed/accuracy study (``cabbage tradeoff``)."""

from __future__ import annotations

import numpy as np
import pytest

from cabbage.errors import ParameterError
from cabbage.evaluate import read_csv
from cabbage.growth import GeodesicSolver, growth_factor, normalised_closeness
from cabbage.mesh.shapes import make_shape
from cabbage.params import Params
from cabbage.simulation import Simulation
from cabbage.tradeoff import (
    COMPANIONS,
    KNOBS,
    PRESETS,
    GrowthStaleness,
    _compare,
    knob_specs,
    knob_table,
    parse_knobs,
    tradeoff,
)


def test_knob_specs_one_change_at_a_time():
    specs = knob_specs({"dt": (0.005, 0.01, 0.02), "geodesic_refresh": (1, 10)},
                       meshes_per_topology=2, max_vertices=500)
    labels = [s.label for s in specs]
    # the default values (dt 0.01, refresh 10) are the baseline, run once per mesh
    assert sorted(set(labels)) == ["default", "dt=0.005", "dt=0.02", "geodesic_refresh=1"]
    assert all(labels.count(label) == 8 for label in set(labels))
    assert [s.index for s in specs] == list(range(len(specs)))
    defaults = Params()
    for s in specs:
        p = s.make_params()
        changed = {k for k in Params.names() if getattr(p, k) != getattr(defaults, k)}
        changed -= {"seed", "monitor_interval"}  # set per run by the spec, not by the knob
        knob = s.label.partition("=")[0]
        expected = set() if knob == "default" else {knob, *COMPANIONS.get(knob, {})}
        assert changed == expected, s.label
        assert p.seed == s.seed and p.monitor_interval == 10
    # the same eight meshes for every setting, in the same order
    first = [(s.topology, s.seed) for s in specs if s.label == "default"]
    assert len(set(first)) == 8
    for label in set(labels):
        assert [(s.topology, s.seed) for s in specs if s.label == label] == first


def test_knob_specs_refuse_bad_knobs():
    with pytest.raises(ParameterError, match="unknown knob"):
        knob_specs({"warp_speed": (1,)})
    with pytest.raises(ParameterError, match="dt"):
        knob_specs({"dt": (0.5,)})
    with pytest.raises(ParameterError, match="meshes_per_topology"):
        knob_specs(meshes_per_topology=0)


def test_parse_knobs():
    assert parse_knobs("dt=0.005,0.02; geodesic-refresh=1,50") == {
        "dt": (0.005, 0.02), "geodesic_refresh": (1, 50)}
    assert parse_knobs("collision") == {"collision": KNOBS["collision"]}
    assert parse_knobs("collision=off") == {"collision": (False,)}
    assert parse_knobs("none") == {}
    for bad in ("", "nope=1", "dt=", "dt=abc", "geodesic_refresh=0", "alpha"):
        with pytest.raises(ParameterError):
            parse_knobs(bad)


def test_presets_are_valid_parameters():
    for name, changes in PRESETS.items():
        p = Params().replace(**changes)
        assert all(getattr(p, k) == v for k, v in changes.items()), name
    specs = knob_specs({}, presets=tuple(PRESETS))
    assert [s.label for s in specs[::4]] == ["default", *(f"preset:{n}" for n in PRESETS)]
    for s in specs[4:]:
        p = s.make_params()
        name = s.label.partition(":")[2]
        assert all(getattr(p, k) == v for k, v in PRESETS[name].items())
    with pytest.raises(ParameterError, match="unknown preset"):
        knob_specs({}, presets=("turbo",))


def _grow(params: Params, steps: int, observer: GrowthStaleness) -> Simulation:
    V, F = make_shape("disk", seed=3)
    sim = Simulation.from_arrays(V, F, params)
    sim.run(max_steps=steps, callback=lambda st: observer(sim, st))
    return sim


def test_staleness_is_zero_when_refreshing_every_step():
    obs = GrowthStaleness(sample_every=2)
    sim = _grow(Params(seed=3, geodesic_refresh=1, geodesic_refresh_vertices=0), 12, obs)
    assert all(h.geodesics_refreshed for h in sim.history)
    assert obs.results()["growth_err_samples"] == 5  # samples after steps 2, 4, ..., 10
    assert obs.results()["growth_err_max"] == 0.0


def test_staleness_measures_the_carried_field():
    """Without refreshes the recorded error is |carried g - fresh g|, checked independently."""
    obs = GrowthStaleness(sample_every=3)
    params = Params(seed=3, geodesic_refresh=1000, geodesic_growth_tol=10.0)
    sim = _grow(params, 9, obs)  # samples after steps 3 and 6, recorded at 4 and 7
    assert not any(h.geodesics_refreshed for h in sim.history[1:])
    res = obs.results()
    assert res["growth_err_samples"] == 2
    assert res["growth_err_max"] > 1e-3  # the mesh grew, so the carried field is stale
    # the pending sample after step 9 is the field now: recompute it independently
    snap = sim.snapshot()
    sources = np.unique(snap.boundary_edges)
    d = GeodesicSolver(snap.V, snap.F).distance(sources)
    fresh = growth_factor(normalised_closeness(d), params.cutoff, params.steepness)
    mean, mx = obs._pending
    assert mean == pytest.approx(np.abs(snap.growth - fresh).mean(), rel=1e-12)
    assert mx == pytest.approx(np.abs(snap.growth - fresh).max(), rel=1e-12)


def test_geodesic_references_on_a_flat_disk():
    """On a flat convex disk the exact geodesic distance is the straight-line distance."""
    V, F = make_shape("disk")
    assert np.abs(V[:, 2]).max() == 0.0
    from cabbage.mesh.adjacency import edge_table

    et = edge_table(F, V.shape[0])
    src = np.unique(et.E[et.EF[:, 1] < 0])
    brute = np.linalg.norm(V[:, None, :] - V[None, src, :], axis=2).min(axis=1)
    rows = _compare(V, F, src, Params(), {"topology": "disk", "seed": None, "stage": "x"})
    by = {r["method"]: r for r in rows}
    exact = by["exact (MMP, pygeodesic)"]
    assert exact["dist_err_max"] == 0.0 and exact["dist_max"] == pytest.approx(brute.max())
    from cabbage.tradeoff import _dijkstra_distance, _exact_distance

    np.testing.assert_allclose(_exact_distance(V, F, src), brute, atol=1e-9)
    # an edge path is never shorter than the straight line
    assert np.all(_dijkstra_distance(V, F, src) >= brute - 1e-12)
    for name in ("heat, potpourri3d", "heat, own scipy", "Dijkstra on edges"):
        assert 0.0 < by[name]["dist_err_mean"] < 0.1, name
        assert by[name]["seconds"] > 0


def test_knob_table_by_hand():
    rows = [
        {"label": "default", "knob": "default", "value": "", "cpu_seconds_per_step": 0.1,
         "cpu_seconds": 10.0, "failed": 0, "self_intersection": 0, "face_quality_mean": 0.9,
         "steps": 100},
        {"label": "default", "knob": "default", "value": "", "cpu_seconds_per_step": 0.3,
         "cpu_seconds": 30.0, "failed": 0, "self_intersection": 1, "face_quality_mean": 0.8,
         "steps": 100},
        {"label": "dt=0.02", "knob": "dt", "value": 0.02, "cpu_seconds_per_step": 0.1,
         "cpu_seconds": 5.0, "failed": 0, "self_intersection": 1, "face_quality_mean": 0.7,
         "steps": 50},
        {"label": "dt=0.02", "knob": "dt", "value": 0.02, "cpu_seconds_per_step": None,
         "cpu_seconds": 1.0, "failed": 1, "self_intersection": 0, "face_quality_mean": None,
         "steps": 3},
    ]
    t = {r["label"]: r for r in knob_table(rows)}
    assert t["default"]["ms_per_step"] == pytest.approx(200.0)
    assert t["default"]["speedup_step"] == pytest.approx(1.0)
    assert t["dt=0.02"]["speedup_step"] == pytest.approx(2.0)  # 0.2 s / 0.1 s
    assert t["dt=0.02"]["speedup_run"] == pytest.approx(4.0)  # 20 s / 5 s, failed run left out
    assert t["dt=0.02"]["failed"] == 1 and t["dt=0.02"]["self_intersection"] == 1
    assert t["default"]["face_quality_mean"] == pytest.approx(0.85)


def test_small_study_writes_its_files(tmp_path):
    result = tradeoff(tmp_path, knobs={"dt": (0.02,)}, max_vertices=600, in_process=True,
                      geodesics=False, progress=False)
    rows = read_csv(tmp_path / "tradeoff.csv")
    assert len(rows) == 8
    assert [r["label"] for r in rows] == ["default"] * 4 + ["dt=0.02"] * 4
    assert all(r["knob"] == "dt" and r["value"] == 0.02 for r in rows[4:])
    assert all(r["failed"] == 0 and r["vertices"] >= 600 for r in rows)
    # the baseline runs measure growth-field staleness only if they sampled; dt runs do not
    assert all(r["growth_err_mean"] is None for r in rows[4:])
    text = (tmp_path / "tradeoff.md").read_text()
    assert "| default | 4 | 0 |" in text and "| dt=0.02 | 4 | 0 |" in text
    assert "float64 only" in text
    assert {p.name for p in result.paths} >= {"tradeoff.csv", "tradeoff.md"}
    assert [t["label"] for t in result.table] == ["default", "dt=0.02"]


def test_cli_bad_knobs_exit_2(tmp_path, capsys):
    from cabbage.cli import main

    assert main(["tradeoff", "--knobs", "warp=1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown knob" in err[0]
    assert main(["tradeoff", "--jobs", "0", "--out", str(tmp_path)]) == 2


def test_knob_specs_for_the_collision_method():
    knobs = {"method": ("shell", "collision"), "growth_collision_stiffness": (1.0, 2.0),
             "dt": (0.02,)}
    labels = {s.label: s.make_params() for s in knob_specs(knobs, max_vertices=500)}
    # the collision knobs run with the collision method; k = 2 is the method=collision run
    assert sorted(labels) == ["default", "dt=0.02", "growth_collision_stiffness=1.0",
                              "method=collision"]
    assert labels["growth_collision_stiffness=1.0"].method == "collision"
    assert labels["dt=0.02"].method == "shell"
    # base overrides: the whole sweep from the collision method
    based = {s.label: s.make_params()
             for s in knob_specs(knobs, max_vertices=500, params={"method": "collision"})}
    assert sorted(based) == ["default", "dt=0.02", "growth_collision_stiffness=1.0",
                             "method=shell"]
    assert based["default"].method == "collision" and based["dt=0.02"].method == "collision"
    with pytest.raises(ParameterError, match="method"):
        knob_specs(knobs, params={"method": "springs"})


def test_small_collision_study_and_cli_set(tmp_path, capsys):
    from cabbage.cli import main

    result = tradeoff(tmp_path, knobs={"growth_collision_threshold": (0.3,)},
                      max_vertices=600, in_process=True, geodesics=False, progress=False,
                      params={"method": "collision"})
    rows = read_csv(tmp_path / "tradeoff.csv")
    assert [r["label"] for r in rows] == ["default"] * 4 + ["growth_collision_threshold=0.3"] * 4
    assert all(r["failed"] == 0 and r["vertices"] >= 600 for r in rows)
    assert "method=collision" in (tmp_path / "tradeoff.md").read_text()
    assert len(result.table) == 2
    assert main(["tradeoff", "--set", "method=springs", "--out", str(tmp_path)]) == 2
    assert "method must be one of" in capsys.readouterr().err


# --------------------------------------------------------------------------- review findings


def test_seed_is_no_knob_and_neither_is_a_base_override():
    with pytest.raises(ParameterError, match="seed cannot be a parameter override"):
        knob_specs({}, params={"seed": 3})
    # a base monitor_interval checks every run of the study so (tradeoff has no option for
    # it, and refusing it made such a study impossible)
    specs = knob_specs({"dt": (0.02,)}, params={"monitor_interval": 1})
    assert {s.label: s.make_params().monitor_interval for s in specs} == {"default": 1,
                                                                        "dt=0.02": 1}
    with pytest.raises(ParameterError, match=r"seed cannot be a knob.*--seed0"):
        knob_specs({"seed": (1, 2)})
    # monitoring is a legitimate knob (the preview preset changes it too); its label says so
    specs = knob_specs({"monitor_interval": (0,)}, presets=("preview",))
    by = {s.label: s.make_params().monitor_interval for s in specs}
    assert by == {"default": 10, "monitor_interval=0": 0, "preset:preview": 0}


def test_a_folder_holding_a_study_is_refused(tmp_path, capsys):
    from cabbage.cli import main

    (tmp_path / "tradeoff_knobs.png").write_bytes(b"a plot of an earlier study")
    kw = dict(knobs={}, max_vertices=500, in_process=True, geodesics=False, progress=False,
              plots=False)
    with pytest.raises(ParameterError, match=r"already holds a trade-off study "
                                             r"\(tradeoff_knobs.png\).*another output"):
        tradeoff(tmp_path, **kw)
    status = main(["tradeoff", "--knobs", "none", "--max-vertices", "500", "--in-process",
                   "--no-geodesics", "--no-plots", "--quiet", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "already holds a trade-off study" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tradeoff_knobs.png"]


def test_every_file_written_is_listed_and_rows_record_the_code(tmp_path, monkeypatch):
    import cabbage.tradeoff
    from cabbage.evaluate import code_version

    real = cabbage.tradeoff.geodesic_scaling
    monkeypatch.setattr(cabbage.tradeoff, "geodesic_scaling", lambda: real(sizes=(300,)))
    result = tradeoff(tmp_path / "out", knobs={}, max_vertices=500, in_process=True,
                      progress=False, plots=False)
    written = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert "geodesics_scaling.csv" in written
    assert sorted(p.name for p in result.paths) == written
    here = code_version()
    assert [r["code"] for r in read_csv(tmp_path / "out" / "tradeoff.csv")] == [here] * 4
    with pytest.raises(ParameterError, match="already holds"):  # and not run over
        tradeoff(tmp_path / "out", knobs={}, max_vertices=500, in_process=True,
                 geodesics=False, progress=False, plots=False)


def test_interrupted_study_says_what_it_kept(tmp_path, monkeypatch, capsys):
    import cabbage.tradeoff
    from cabbage.cli import main

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cabbage.tradeoff, "tradeoff_markdown", interrupted)
    status = main(["tradeoff", "--knobs", "none", "--max-vertices", "500", "--in-process",
                   "--no-geodesics", "--quiet", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 130 and len(err) == 1
    assert f"4 finished knob runs are in {tmp_path / 'tradeoff.csv'}" in err[0]
    assert "tradeoff.md and the plots were not written" in err[0] and "not resumed" in err[0]
    assert len(read_csv(tmp_path / "tradeoff.csv")) == 4


def test_cli_refuses_empty_out_and_empty_presets(tmp_path, monkeypatch, capsys):
    from cabbage.cli import main

    monkeypatch.chdir(tmp_path)
    base = ["tradeoff", "--knobs", "none", "--max-vertices", "500", "--in-process",
            "--no-geodesics", "--no-plots", "--quiet"]
    for extra, words in ((["--out", ""], "--out '' names no folder"),
                         (["--out", "x", "--presets", ""], "--presets '' has an empty entry"),
                         (["--out", "x", "--presets", "preview,"], "has an empty entry")):
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err
    assert list(tmp_path.iterdir()) == []
