"""``cabbage grow`` from the command line: results, refusals, summaries."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from cabbage.cli import main
from cabbage.mesh.io import read_mesh, write_mesh
from cabbage.mesh.shapes import make_shape
from cabbage.scene import Scene


def test_grow_init_writes_a_grown_ply_with_growth(tmp_path, capsys):
    out = tmp_path / "disk.ply"
    scene = tmp_path / "disk.toml"
    assert main(["grow", "--init", "disk", "--max-vertices", "800", "--out", str(out),
                 "--save-scene", str(scene)]) == 0
    text = capsys.readouterr().out
    assert "face quality" in text and "steps" in text
    data = read_mesh(out)
    assert data.V.shape[0] >= 800
    assert data.growth is not None and data.growth.max() > 0.9
    assert data.sources is not None and data.sources.any()
    # the saved scene reproduces the written mesh exactly
    sim = Scene.load(scene).build()
    sim.run(max_vertices=800)
    np.testing.assert_allclose(sim.snapshot().V, data.V, rtol=0, atol=1e-6)


def test_grow_from_mesh_file_with_sets(tmp_path):
    V, F = make_shape("annulus", seed=2)
    src = tmp_path / "ring.obj"
    write_mesh(src, V, F)
    out = tmp_path / "ring-grown.obj"
    assert main(["grow", "--mesh", str(src), "--set", "bending_stiffness=0.02",
                 "--set", "cutoff=0.6", "--max-steps", "20", "--out", str(out), "--quiet"]) == 0
    assert read_mesh(out).V.shape[0] > V.shape[0]


def test_grow_scene(tmp_path):
    scene = tmp_path / "s.toml"
    Scene(shape="mobius", max_steps=10).save(scene)
    out = tmp_path / "m.glb"
    assert main(["grow", "--scene", str(scene), "--out", str(out), "--quiet"]) == 0
    assert out.stat().st_size > 1000


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--set", "wobble=1"], "unknown parameter 'wobble'"),
        (["--set", "bending_stiffness=-1"], "bending_stiffness"),
        (["--set", "dt=nan"], "dt"),
        (["--set", "dt"], "KEY=VALUE"),
        (["--set", "steepness=1.5"], "steepness"),
        (["--max-vertices", "2"], "max-vertices"),
        (["--preset", "fastest"], "unknown preset 'fastest'; allowed: preview, final"),
    ],
)
def test_grow_refuses_bad_input_with_one_line(tmp_path, capsys, args, needle):
    out = tmp_path / "x.ply"
    status = main(["grow", "--init", "disk", "--out", str(out), "--quiet", *args])
    err = capsys.readouterr().err.strip()
    assert status == 2
    assert needle in err and "\n" not in err and "Traceback" not in err
    assert not out.exists()


def test_grow_unknown_shape_and_bad_output(tmp_path, capsys):
    assert main(["grow", "--init", "cube", "--out", str(tmp_path / "x.ply")]) == 2
    assert "allowed shapes" in capsys.readouterr().err
    assert main(["grow", "--init", "disk", "--out", str(tmp_path / "x.xyz")]) == 2
    assert "allowed: .obj, .ply, .glb, .off, .stl" in capsys.readouterr().err
    assert main(["grow", "--init", "disk", "--out", str(tmp_path)]) == 2
    assert "it is a folder" in capsys.readouterr().err
    assert main(["grow", "--mesh", str(tmp_path / "none.obj"), "--out",
                 str(tmp_path / "x.ply")]) == 2


def test_grow_subprocess_exit_status_and_no_traceback(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "cabbage.cli", "grow", "--init", "disk", "--set", "nope=1",
         "--out", str(tmp_path / "x.ply")],
        capture_output=True, text=True, timeout=120,
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "allowed:" in r.stderr


@pytest.mark.parametrize("closed", ["stdout", "both"])
def test_a_failed_run_keeps_its_exit_status_when_its_reader_has_gone(tmp_path, closed):
    # `cabbage grow ... | head` where the run stalls: the summary's print met a closed pipe and
    # the command exited 0, as if it had succeeded
    r, w = os.pipe()
    os.close(r)  # the reader is gone before anything is written
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # as in a shell
    proc = subprocess.run(
        [sys.executable, "-m", "cabbage.cli", "grow", "--init", "disk", "--set", "k_split=4",
         "--set", "dt=1e-5", "--max-vertices", "3000", "--out", str(tmp_path / "x.ply")],
        stdout=w, stderr=w if closed == "both" else subprocess.PIPE, text=True, timeout=300,
        env=env)
    os.close(w)
    assert proc.returncode == 1  # stalled (SimulationError), as without the pipe
    if closed == "stdout":
        assert "growth stalled" in proc.stderr and "Traceback" not in proc.stderr
    assert read_mesh(tmp_path / "x.ply").V.shape[0] > 100  # the last good state, written
    if closed == "stdout":
        assert "Exception ignored" not in proc.stderr


def test_a_successful_command_piped_into_a_closed_reader_exits_0(tmp_path):
    V, F = make_shape("disk")
    write_mesh(tmp_path / "d.ply", V, F)
    r, w = os.pipe()
    os.close(r)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    proc = subprocess.run([sys.executable, "-m", "cabbage.cli", "check", str(tmp_path / "d.ply")],
                          stdout=w, stderr=subprocess.PIPE, text=True, timeout=120, env=env)
    os.close(w)
    assert proc.returncode == 0 and proc.stderr == ""  # it exited 120 with a traceback note


def test_grow_preset_sets_its_parameters_and_set_wins(tmp_path):
    from cabbage.cli import build_parser
    from cabbage.commands.grow import build_simulation
    from cabbage.params import PRESETS

    parser_args = ["grow", "--init", "disk", "--out", str(tmp_path / "x.ply")]
    args = build_parser().parse_args([*parser_args, "--preset", "final"])
    sim, _, _ = build_simulation(args)
    assert all(getattr(sim.params, k) == v for k, v in PRESETS["final"].items())
    args = build_parser().parse_args([*parser_args, "--preset", "final", "--set",
                                      "strict=false"])
    sim, _, _ = build_simulation(args)
    assert sim.params.strict is False and sim.params.geodesic_refresh == 5
    out = tmp_path / "p.ply"
    assert main(["grow", "--init", "disk", "--preset", "preview", "--max-steps", "15",
                 "--out", str(out), "--quiet"]) == 0
    assert read_mesh(out).V.shape[0] > make_shape("disk")[0].shape[0]


def _grow_scene_file(scene_path, out):
    """Grow a saved scene on its own limits, as ``cabbage grow --scene`` does."""
    assert main(["grow", "--scene", str(scene_path), "--out", str(out), "--quiet"]) == 0
    return read_mesh(out)


@pytest.mark.parametrize("limits", [["--max-vertices", "400"], ["--max-steps", "12"]])
def test_a_saved_scene_regrows_the_written_mesh_on_its_own_limits(tmp_path, limits):
    out, scene = tmp_path / "d.ply", tmp_path / "d.toml"
    assert main(["grow", "--init", "disk", "--seed", "3", *limits, "--out", str(out),
                 "--save-scene", str(scene), "--quiet"]) == 0
    first = read_mesh(out)
    again = _grow_scene_file(scene, tmp_path / "again.ply")  # no limits on the command line
    assert again.V.shape == first.V.shape
    np.testing.assert_array_equal(again.V, first.V)
    np.testing.assert_array_equal(again.F, first.F)


@pytest.mark.parametrize("name, needle", [
    ("nodir/s.toml", "does not exist"),
    ("s.txt", "ends in .toml"),
    ("folder.toml", "is a folder"),
])
def test_a_bad_save_scene_path_is_refused_before_growing(tmp_path, capsys, name, needle):
    (tmp_path / "folder.toml").mkdir()
    out = tmp_path / "x.ply"
    status = main(["grow", "--init", "disk", "--max-vertices", "300", "--out", str(out),
                   "--save-scene", str(tmp_path / name), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert status == 2 and needle in err and "\n" not in err and "Traceback" not in err
    assert not out.exists()  # refused before growing


def test_nothing_to_grow_is_refused(tmp_path, capsys):
    import trimesh

    sphere = tmp_path / "sphere.ply"
    s = trimesh.creation.icosphere(subdivisions=2)
    write_mesh(sphere, np.asarray(s.vertices), np.asarray(s.faces))
    out = tmp_path / "x.ply"
    assert main(["grow", "--mesh", str(sphere), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "the surface is closed" in err and "picked" in err and "Traceback" not in err
    assert main(["grow", "--init", "disk", "--set", "sources=picked", "--out", str(out)]) == 2
    assert "sources = 'picked' and no vertex is picked" in capsys.readouterr().err
    assert not out.exists()
    # picks that the source mode leaves out: the message says how to use them
    picked = tmp_path / "p.toml"
    picked.write_text(f"picked = [0, 17]\n[scene]\nmesh = '{sphere}'\n")
    assert main(["grow", "--scene", str(picked), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "sources = 'boundary' leaves out its 2 picked vertices: set sources = 'picked'" in \
        err and "\n" not in err
    assert main(["grow", "--scene", str(picked), "--set", "sources=picked", "--max-steps", "1",
                 "--out", str(out)]) == 0
    assert "growth needs picked sources" not in capsys.readouterr().err  # it has them
    # a scheduled pick will give it sources: not refused
    scene = tmp_path / "s.toml"
    scene.write_text(f"[scene]\nmesh = '{sphere}'\nmax_steps = 3\n\n[[schedule]]\nstep = 1\n"
                     "pick = [0, 1, 2]\n")
    assert main(["grow", "--scene", str(scene), "--out", str(out), "--quiet"]) == 0


def test_a_single_triangle_is_refused_before_it_runs(tmp_path, capsys):
    """A single triangle splits and loses the new corners as ears, step after step: it ran
    500 steps to a stall; it is refused at once, with what does grow."""
    tri = tmp_path / "tri.obj"
    tri.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    out = tmp_path / "t.ply"
    for limit in (["--max-vertices", "100"], ["--max-steps", "1"]):
        assert main(["grow", "--mesh", str(tri), *limit, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "error: nothing can grow: a single triangle cannot grow" in err
        assert "two or more faces" in err and "pick sources" not in err
        assert "Traceback" not in err and not out.exists()
    quad = tmp_path / "quad.obj"  # what the message offers does grow
    quad.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n")
    assert main(["grow", "--mesh", str(quad), "--max-vertices", "50", "--out", str(out),
                 "--quiet"]) == 0
    assert read_mesh(out).V.shape[0] >= 50


def test_a_start_already_at_max_vertices_is_refused_with_what_to_do(tmp_path, capsys):
    V, F = make_shape("disk", vertices=1000)
    src = tmp_path / "my start.ply"
    write_mesh(src, V, F)
    out = tmp_path / "g.ply"
    assert main(["grow", "--mesh", str(src), "--max-vertices", str(V.shape[0]),
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "already has" in err and f"cabbage prepare '{src}' --vertices 300" in err
    assert not out.exists()
    # a start already coarse: coarsening to 300 vertices would not help, raising the limit does
    V, F = make_shape("disk")
    write_mesh(src, V, F)
    assert main(["grow", "--mesh", str(src), "--max-vertices", "50", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "raise --max-vertices" in err and "prepare" not in err


def test_outputs_that_cannot_be_written_are_refused_before_the_work(tmp_path, capsys):
    (tmp_path / "dir.ply").mkdir()
    for out in (tmp_path / "dir.ply", tmp_path / "none" / "x.ply"):
        assert main(["grow", "--init", "disk", "--max-vertices", "300", "--out",
                     str(out)]) == 2
        err = capsys.readouterr().err
        assert ("is a folder" in err or "does not exist" in err) and "Traceback" not in err


def test_shape_and_prepare_refuse_what_grow_refuses(tmp_path, capsys):
    assert main(["shape", "disk", "--seed", str(2**64), "--out", str(tmp_path / "s.obj")]) == 2
    assert "--seed must be a non-negative integer up to" in capsys.readouterr().err
    V, F = make_shape("disk")
    write_mesh(tmp_path / "d.obj", V, F)
    (tmp_path / "out.ply").mkdir()
    assert main(["prepare", str(tmp_path / "d.obj"), "--out", str(tmp_path / "out.ply")]) == 2
    assert "is a folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["grow", "--init", "disk", "--out", "x.ply", "--max-vertices", "abc"],
         "invalid int value: 'abc'"),
        (["cad", "x.ply"], "required: --out"),
        (["grow", "--init", "disk", "--mesh", "a.obj", "--out", "x.ply"], "not allowed with"),
        (["frob"], "invalid choice: 'frob'"),
        (["grow", "--init", "disk", "--out", "x.ply", "--maxvertices", "5"],
         "cabbage grow: error: unrecognized arguments: --maxvertices 5 (see 'cabbage grow"),
        ([], "required: COMMAND"),
    ],
)
def test_argument_mistakes_are_one_line_with_status_2(capsys, argv, needle):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 2
    assert needle in err and "\n" not in err and "--help" in err and "usage:" not in err


def test_an_output_over_the_start_mesh_is_refused_and_the_file_kept(tmp_path, capsys):
    start = tmp_path / "start.ply"
    V, F = make_shape("disk", vertices=200)
    write_mesh(start, V, F)
    before = start.read_bytes()
    for argv in (["grow", "--mesh", str(start), "--out", str(start), "--quiet"],
                 ["prepare", str(start), "--out", str(tmp_path / "." / "start.ply")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert "which it would overwrite" in err and "\n" not in err
        assert start.read_bytes() == before
    # a scene names its mesh relative to its own folder, whatever folder grow runs in
    (tmp_path / "run.toml").write_text('[scene]\nmesh = "start.ply"\nmax_steps = 2\n')
    assert main(["grow", "--scene", str(tmp_path / "run.toml"), "--out", str(start),
                 "--quiet"]) == 2
    assert "which it would overwrite" in capsys.readouterr().err
    assert start.read_bytes() == before


def test_set_keeps_whole_numbers_exact_and_names_the_range(tmp_path, capsys):
    from cabbage.params import Params, coerce

    top = Params.field_specs()["seed"].high
    assert coerce("seed", str(top)) == top  # through a float it became top + 1, refused
    assert coerce("seed", "9007199254740993") == 2**53 + 1  # a float rounds it to 2**53
    assert coerce("seed", "1e3") == 1000
    assert coerce("seed", "9007199254740993.0") == 2**53 + 1
    out = tmp_path / "x.ply"
    for setting, words in (("seed=abc", "seed must be a whole number in [0, "),
                           ("seed=nan", "seed must be a whole number in [0, "),
                           ("dt=abc", "dt must be a number in [1e-05, 0.05]"),
                           ("shell_thickness=nan", "a positive length in mesh units, or none")):
        assert main(["grow", "--init", "disk", "--out", str(out), "--quiet", "--set",
                     setting]) == 2
        err = capsys.readouterr().err.strip()
        assert words in err and "\n" not in err


def test_shape_names_a_folder_output_and_prepare_says_when_no_hole_is_small(tmp_path, capsys):
    assert main(["shape", "disk", "--out", str(tmp_path)]) == 2
    assert "it is a folder" in capsys.readouterr().err
    assert main(["shape", "disk", "--out", str(tmp_path / "no" / "s.obj")]) == 2
    assert f"folder {tmp_path / 'no'} does not exist" in capsys.readouterr().err
    start = tmp_path / "disk.ply"
    assert main(["shape", "disk", "--out", str(start)]) == 0
    capsys.readouterr()
    assert main(["prepare", str(start), "--out", str(tmp_path / "p.ply"), "--vertices", "0",
                 "--fill-holes", "5"]) == 0
    out = capsys.readouterr().out
    assert "note: no hole of at most 5 edges to fill (its only boundary loop has " in out


def test_a_start_near_max_vertices_is_told_it_may_overshoot(tmp_path, capsys):
    out = tmp_path / "x.ply"
    assert main(["grow", "--init", "disk", "--vertices", "1000", "--max-vertices", "3000",
                 "--max-steps", "1", "--out", str(out)]) == 0
    assert "may end above --max-vertices 3,000" in capsys.readouterr().err
    assert main(["grow", "--init", "disk", "--max-vertices", "3000", "--max-steps", "1",
                 "--out", str(out)]) == 0
    assert "may end above" not in capsys.readouterr().err


def test_a_scripted_runs_scene_regrows_it_on_the_command_line(tmp_path):
    # the tutorial's "Script it": Simulation.scene() of a run stopped by max_vertices
    V, F = make_shape("disk", seed=7)
    from cabbage.params import Params
    from cabbage.simulation import Simulation

    sim = Simulation.from_arrays(V, F, params=Params(bending_stiffness=0.005, cutoff=0.7))
    sim.run(max_vertices=800)
    sim.set_params(bending_stiffness=0.02)
    sim.run(max_vertices=1500)
    snap = sim.snapshot()
    sim.scene().save(tmp_path / "mine.toml")
    out = tmp_path / "mine.ply"
    assert main(["grow", "--scene", str(tmp_path / "mine.toml"), "--out", str(out),
                 "--quiet"]) == 0
    back = read_mesh(out)
    assert back.V.shape == snap.V.shape and np.allclose(back.V, snap.V, rtol=0, atol=1e-6)


def test_a_saved_scene_grows_bigger_with_max_vertices_alone(tmp_path):
    from cabbage.scene import Scene

    sim = Scene(shape="disk").build()
    assert sim.scene().max_vertices is None and sim.scene().max_steps is None  # not stepped
    sim.run(max_vertices=800)
    scene = sim.scene()
    assert scene.max_steps == sim.step_count and scene.max_vertices is None
    scene.save(tmp_path / "s.toml")
    out = tmp_path / "big.ply"
    assert main(["grow", "--scene", str(tmp_path / "s.toml"), "--max-vertices", "2500",
                 "--out", str(out), "--quiet"]) == 0
    assert read_mesh(out).V.shape[0] >= 2500  # the scene's max_steps did not stop it
    kale = Scene.load("assets/scenes/kale.toml")
    assert kale.build().scene().max_vertices == kale.max_vertices  # a start keeps its limits


def test_a_32_bit_output_that_cannot_hold_the_start_is_refused_before_growing(tmp_path, capsys):
    V, F = make_shape("disk", vertices=300)
    start = tmp_path / "far.ply"
    write_mesh(start, V + 1e5, F)
    out = tmp_path / "grown.glb"
    status = main(["grow", "--mesh", str(start), "--out", str(out), "--max-vertices", "2000"])
    err = capsys.readouterr().err.strip()
    assert status == 2 and "\n" not in err
    assert ".glb stores coordinates in 32 bits" in err and "write .ply or .obj" in err
    assert not out.exists()
    assert main(["grow", "--mesh", str(start), "--out", str(tmp_path / "grown.ply"),
                 "--max-vertices", "2000", "--quiet"]) == 0


def test_a_result_that_cannot_be_written_is_saved_in_the_temporary_folder(tmp_path, monkeypatch,
                                                                        capsys):
    # a disk that filled up during the run: the grown mesh was lost with a one-word message
    import tempfile

    import cabbage.commands.grow as grow
    from cabbage.errors import MeshError

    real = grow.write_result
    out = tmp_path / "full" / "leaf.ply"
    out.parent.mkdir()

    def full_disk(sim, path):
        if path == out:
            raise MeshError("cannot write 'leaf.ply': No space left on device")
        real(sim, path)

    monkeypatch.setattr(grow, "write_result", full_disk)
    spare = tmp_path / "spare"
    spare.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(spare))
    status = main(["grow", "--init", "disk", "--max-vertices", "800", "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 1 and f"cannot write {out}: No space left on device" in err
    kept = list(spare.glob("cabbage-grown-*.ply"))
    assert len(kept) == 1 and str(kept[0]) in err
    assert read_mesh(kept[0]).V.shape[0] >= 800


def test_version_names_the_package_version_and_the_commit(capsys):
    # there was no --version (status 2): a dataset could not say which code made it
    from cabbage import __version__
    from cabbage.cli import main
    from cabbage.evaluate import code_version

    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"cabbage {__version__} ({code_version()})"


def test_summary_json_records_what_the_run_did(tmp_path, capsys):
    # the run's steps, time and outcome were only printed as text
    import json

    from cabbage.cli import main
    from cabbage.evaluate import code_version
    from cabbage.mesh.io import read_mesh
    from cabbage.params import Params

    out, rec = tmp_path / "g.ply", tmp_path / "g.json"
    assert main(["grow", "--init", "annulus", "--seed", "2", "--max-vertices", "800",
                 "--set", "cutoff=0.6", "--out", str(out), "--summary", str(rec),
                 "--quiet"]) == 0
    r = json.loads(rec.read_text())
    mesh = read_mesh(out)
    assert r["ended"] == "done" and r["reached_max_vertices"] is True
    assert r["metrics"]["vertices"] == len(mesh.V) >= 800 and r["steps"] > 0
    assert Params.from_dict(r["params"]) == Params(cutoff=0.6, seed=2)
    assert r["start"] == {"init": "annulus", "seed": 2, "vertices": None}
    assert r["code"] == code_version() and r["metrics"]["self_intersecting_faces"] == 0
    # a stalled run says so, with the message it printed
    assert main(["grow", "--init", "disk", "--max-vertices", "3000", "--set", "k_split=3",
                 "--out", str(out), "--summary", str(rec), "--quiet"]) == 1
    r = json.loads(rec.read_text())
    assert r["ended"] == "failed" and "growth stalled" in r["message"]
    assert r["reached_max_vertices"] is False
    # grown well but kept as a .ply: the growth is done, and the record says where it went
    from cabbage.mesh.io import write_mesh
    from cabbage.mesh.shapes import make_shape

    V, F = make_shape("disk")
    far = tmp_path / "far.ply"
    write_mesh(far, V + 2e4, F)
    assert main(["grow", "--mesh", str(far), "--max-vertices", "600", "--out",
                 str(tmp_path / "far.stl"), "--summary", str(rec), "--quiet"]) == 1
    r = json.loads(rec.read_text())
    assert r["ended"] == "done" and r["out"].endswith(".ply") and "instead" in r["written"]
    capsys.readouterr()
    assert main(["grow", "--init", "disk", "--out", str(out), "--summary",
                 str(tmp_path / "g.txt")]) == 2
    assert "--summary" in capsys.readouterr().err


def test_picks_that_a_schedule_makes_grow_are_not_noted_as_idle(tmp_path, capsys):
    import json

    from cabbage.cli import main

    scene = tmp_path / "s.toml"
    scene.write_text('picked = [0]\n[scene]\nshape = "disk"\nmax_steps = 12\n[params]\n'
                     'sources = "boundary"\n[[schedule]]\nstep = 10\n'
                     'set = { sources = "both" }\n')
    rec = tmp_path / "s.json"
    assert main(["grow", "--scene", str(scene), "--out", str(tmp_path / "s.ply"), "--quiet",
                 "--summary", str(rec)]) == 0
    assert "will not grow" not in capsys.readouterr().err
    r = json.loads(rec.read_text())
    assert r["params_at_start"]["sources"] == "boundary" and r["params"]["sources"] == "both"
