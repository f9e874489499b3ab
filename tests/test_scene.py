"""Scene files: what a malformed one is refused with, and how they are written."""

from __future__ import annotations

from pathlib import Path

import pytest

from cabbage.errors import CabbageError, ParameterError
from cabbage.scene import Scene

_ASSETS = Path(__file__).resolve().parent.parent / "assets"


def test_saved_scene_files_get_the_usual_permissions(tmp_path):
    import os
    import stat

    from cabbage.atomic import new_file_mode

    path = tmp_path / "s.toml"
    Scene(shape="disk").save(path)
    assert stat.S_IMODE(os.stat(path).st_mode) == new_file_mode()
    os.chmod(path, 0o640)  # a file replaced keeps the mode it had
    Scene(shape="annulus").save(path)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o640
    assert Scene.load(path).shape == "annulus"
    assert [p.name for p in tmp_path.iterdir()] == ["s.toml"]  # no temporary file left


@pytest.mark.parametrize("text, words", [
    ("scene = 5\n", "[scene] must be a table"),
    ('scene = "disk"\n', "[scene] must be a table"),
    ("params = 3\n", "[params] must be a table"),
    ("[scene]\nshape = 'cube'\n", "allowed"),
])
def test_a_malformed_scene_is_refused_in_one_line(tmp_path, text, words):
    path = tmp_path / "m.toml"
    path.write_text(text)
    with pytest.raises(CabbageError, match=None) as info:
        Scene.load(path)
    assert words in str(info.value) and "\n" not in str(info.value)


def test_a_scene_that_is_not_text_is_refused(tmp_path):
    path = tmp_path / "m.toml"
    path.write_bytes(b"\xff\xfe[scene]\n")
    with pytest.raises(CabbageError, match="not a text file"):
        Scene.load(path)


def test_the_cli_refuses_a_malformed_scene_with_status_2(tmp_path, capsys):
    from cabbage.cli import main

    path = tmp_path / "m.toml"
    path.write_text("scene = 5\n")
    assert main(["grow", "--scene", str(path), "--out", str(tmp_path / "o.ply")]) == 2
    err = capsys.readouterr().err
    assert "[scene] must be a table" in err and "Traceback" not in err


def test_a_top_level_key_put_in_the_scene_table_is_pointed_to_the_top():
    with pytest.raises(ParameterError, match=r"'picked' goes at the top of the file"):
        Scene.from_toml('[scene]\nshape = "disk"\npicked = [1]\n')
    with pytest.raises(ParameterError, match=r"unknown key 'colour' in \[scene\]; allowed: ") as e:
        Scene.from_toml('[scene]\nshape = "disk"\ncolour = 1\n')
    assert "goes at the top" not in str(e.value)


def test_the_module_docstring_example_is_a_scene_that_loads():
    import textwrap

    import cabbage.scene as module

    text = textwrap.dedent(module.__doc__.split("Example::\n")[1]).strip()
    scene = Scene.from_toml(text)
    assert scene.picked == [0, 17] and scene.shape == "disk" and scene.max_vertices == 3000
    assert scene.params.bending_stiffness == 0.01 and len(scene.schedule) == 2


@pytest.mark.parametrize("key, value", [("schedule", "[{ step = 5, set = { cutoff = 0.3 } }]"),
                                        ("picked", "[0, 17]")])
def test_a_top_level_key_written_below_params_is_pointed_to_the_top(key, value):
    # it got "unknown parameter 'schedule'; allowed: " and some forty parameter names
    text = f'[scene]\nshape = "disk"\n\n[params]\ncutoff = 0.4\n{key} = {value}\n'
    with pytest.raises(ParameterError) as info:
        Scene.from_toml(text)
    message = str(info.value)
    assert f"'{key}' is in [params], which holds only parameters: write it at the top" in message
    assert "allowed:" not in message and "\n" not in message
    fixed = f'{key} = {value}\n[scene]\nshape = "disk"\n\n[params]\ncutoff = 0.4\n'
    assert Scene.from_toml(fixed).params.cutoff == 0.4


def test_a_scene_key_written_under_params_is_pointed_to_scene():
    text = '[scene]\nshape = "disk"\n\n[params]\ncutoff = 0.4\nmax_vertices = 9000\n'
    with pytest.raises(ParameterError, match="'max_vertices' is in \\[params\\], which holds "
                                             "only parameters: it belongs in \\[scene\\]$"):
        Scene.from_toml(text)


@pytest.mark.parametrize("head, words", [
    ('shape = "disk"\nmesh = "x.ply"', "both shape and mesh"),
    ('mesh = "x.ply"\nvertices = 500', "vertices applies to a built-in shape"),
])
def test_a_scene_with_two_starts_is_refused(head, words):
    # shape and mesh together silently grew the mesh
    with pytest.raises(ParameterError, match=words):
        Scene.from_toml(f"[scene]\n{head}\n")


def _grow_scene(scene_path, out_path):
    from cabbage.cli import main

    assert main(["grow", "--scene", str(scene_path), "--out", str(out_path), "--quiet"]) == 0
    return out_path.read_bytes()


def test_a_saved_scene_finds_its_mesh_from_any_folder(tmp_path, capsys):
    # A scene naming its mesh relative to its own folder, saved into another folder, used to
    # keep the relative name there ("cannot read 'disk.obj'").  A mesh beside the saved scene
    # is named relative to it, so the two can move together.
    import shutil

    from cabbage.cli import main

    (tmp_path / "meshes").mkdir()
    (tmp_path / "scenes").mkdir()
    (tmp_path / "elsewhere").mkdir()
    shutil.copy(_ASSETS / "meshes" / "disk.obj", tmp_path / "meshes" / "disk.obj")
    start = tmp_path / "scenes" / "a.toml"
    start.write_text('[scene]\nmesh = "../meshes/disk.obj"\nmax_steps = 2\n')
    first = _grow_scene(start, tmp_path / "a.ply")
    saved = tmp_path / "elsewhere" / "again.toml"
    assert main(["grow", "--scene", str(start), "--out", str(tmp_path / "b.ply"), "--quiet",
                 "--save-scene", str(saved)]) == 0
    again = Scene.load(saved)
    assert Path(again.mesh) == tmp_path / "meshes" / "disk.obj"  # absolute: not beside it
    assert _grow_scene(saved, tmp_path / "c.ply") == first
    beside = tmp_path / "meshes" / "beside.toml"
    again.save(beside)
    assert Scene.load(beside).mesh == "disk.obj"
    moved = tmp_path / "moved"
    shutil.copytree(tmp_path / "meshes", moved)
    assert _grow_scene(moved / "beside.toml", tmp_path / "d.ply") == first


def test_a_changed_mesh_file_is_noted_and_a_bad_checksum_refused(tmp_path, capsys):
    import hashlib
    import shutil

    from cabbage.cli import main

    mesh = tmp_path / "disk.obj"
    shutil.copy(_ASSETS / "meshes" / "disk.obj", mesh)
    saved = tmp_path / "s.toml"
    assert main(["grow", "--mesh", str(mesh), "--max-steps", "1", "--out",
                 str(tmp_path / "a.ply"), "--quiet", "--save-scene", str(saved)]) == 0
    scene = Scene.load(saved)
    assert scene.mesh_sha256 == hashlib.sha256(mesh.read_bytes()).hexdigest()
    capsys.readouterr()
    assert main(["grow", "--scene", str(saved), "--out", str(tmp_path / "b.ply")]) == 0
    assert "has changed" not in capsys.readouterr().err
    mesh.write_text(mesh.read_text() + "# edited\n")
    assert main(["grow", "--scene", str(saved), "--out", str(tmp_path / "c.ply")]) == 0
    err = capsys.readouterr().err
    assert f"the mesh file {mesh} has changed since the scene was saved" in err
    # --quiet keeps it: batch scripts run quiet (it printed nothing there)
    assert main(["grow", "--scene", str(saved), "--out", str(tmp_path / "c.ply"),
                 "--quiet"]) == 0
    err = capsys.readouterr().err
    assert f"the mesh file {mesh} has changed since the scene was saved" in err
    assert err.count("\n") == 1  # and only it
    for head, words in (('mesh = "disk.obj"\nmesh_sha256 = "abc"', "64 lowercase hex"),
                        ('mesh = "disk.obj"\nmesh_sha256 = 5', "64 lowercase hex"),
                        ('shape = "disk"\nmesh_sha256 = "' + "0" * 64 + '"', "goes with mesh")):
        with pytest.raises(ParameterError) as info:
            Scene.from_toml(f"[scene]\n{head}\n")
        assert words in str(info.value) and "\n" not in str(info.value)


def test_a_scheduled_shell_too_thick_for_the_mesh_is_refused_before_the_run(tmp_path, capsys):
    # The same value given with --set was refused at once; scheduled, it failed the run at its
    # step ("exception check ... likely cause: dt").
    from cabbage.cli import main

    scene = tmp_path / "thick.toml"
    scene.write_text('[scene]\nshape = "disk"\nmax_steps = 10\n\n[[schedule]]\nstep = 5\n'
                     "set = { shell_thickness = 1e9 }\n")
    out = tmp_path / "t.ply"
    assert main(["grow", "--scene", str(scene), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "[[schedule]] step 5: shell_thickness 1e+09 is too thick for this mesh" in err
    assert "\n" not in err and not out.exists()
    scene.write_text(scene.read_text().replace("1e9", "0.01"))  # a thickness that fits runs
    assert main(["grow", "--scene", str(scene), "--out", str(out), "--quiet"]) == 0


def test_a_misspelt_parameter_is_answered_with_the_close_names(tmp_path, capsys):
    from cabbage.cli import main
    from cabbage.params import Params

    with pytest.raises(ParameterError) as info:
        Params().replace(cutof=0.4)
    assert "unknown parameter 'cutof' (did you mean 'cutoff'?); allowed: " in str(info.value)
    with pytest.raises(ParameterError) as info:
        Scene.from_toml("[params]\nbending_stifness = 0.02\n")
    assert "(did you mean 'bending_stiffness'" in str(info.value)
    with pytest.raises(ParameterError) as info:  # nothing close: no guess
        Params().replace(wobble=1)
    assert "did you mean" not in str(info.value)
    assert main(["grow", "--init", "disk", "--set", "stepness=0.3", "--out",
                 str(tmp_path / "x.ply")]) == 2
    err = capsys.readouterr().err
    assert "unknown parameter 'stepness' in --set (did you mean 'steepness'?)" in err


def test_scene_review_mends(tmp_path, capsys):
    """A scheduled shell_thickness written as text, a mesh scene's shape, the digest a rerun
    saves, and a folder reached through a link."""
    import shutil

    from cabbage.cli import main

    # "none" and "0.02" in a schedule are what --set takes; the new check raised ValueError
    for value in ('"none"', '"0.02"'):
        scene = tmp_path / "s.toml"
        scene.write_text(f'[scene]\nshape = "disk"\nmax_steps = 6\n\n[[schedule]]\nstep = 3\n'
                         f"set = {{ shell_thickness = {value} }}\n")
        assert main(["grow", "--scene", str(scene), "--out", str(tmp_path / "o.ply"),
                     "--quiet"]) == 0, capsys.readouterr().err
    # a mesh scene has no shape (the shape branch ran for it too, and set "disk")
    assert Scene.from_toml('[scene]\nmesh = "leaf.ply"\n') == Scene(shape=None, mesh="leaf.ply")
    # a run on a changed file saves the digest of the file it read, not the old one
    mesh = tmp_path / "disk.obj"
    shutil.copy(_ASSETS / "meshes" / "disk.obj", mesh)
    first = tmp_path / "first.toml"
    Scene(shape=None, mesh=str(mesh)).build().scene().save(first)
    mesh.write_text(mesh.read_text() + "# edited\n")
    loaded = Scene.load(first)
    rerun = loaded.build()
    assert any("has changed" in n for n in loaded.load_notes)
    second = tmp_path / "second.toml"
    rerun.scene().save(second)
    again = Scene.load(second)
    again.build()
    assert not any("has changed" in n for n in again.load_notes)
    # a folder reached through a link, and a mesh whose name starts with two dots
    real = tmp_path / "real"
    real.mkdir()
    shutil.copy(_ASSETS / "meshes" / "disk.obj", real / "..odd.obj")
    (tmp_path / "link").symlink_to(real)
    Scene(shape=None, mesh=str(real / "..odd.obj")).save(tmp_path / "link" / "s.toml")
    assert Scene.load(tmp_path / "link" / "s.toml").mesh == "..odd.obj"


def test_events_scheduled_from_python_are_checked_like_a_scene_files():
    # a typo ('sett') was queued and did nothing, cutoff = 6 stopped the run at its step, a
    # missing step raised KeyError and a string AttributeError
    import numpy as np

    from cabbage.mesh.shapes import make_shape
    from cabbage.simulation import Simulation

    sim = Simulation.from_arrays(*make_shape("disk"))
    sim.run(max_steps=3)
    for events, words in (([{"step": 5, "sett": {"cutoff": 0.9}}], "unknown key 'sett'"),
                          ([{"step": 5, "set": {"cutoff": 6}}], "cutoff = 6"),
                          ([{"stp": 5}], "unknown key 'stp'"),
                          (["garbage"], "must be a table"),
                          ([{"step": -3, "set": {"cutoff": 0.6}}], "whole number >= 0"),
                          ({"step": 5}, "must be a list")):
        with pytest.raises(ParameterError, match=words) as info:
            sim.schedule_events(events)
        assert "\n" not in str(info.value)
    # an event at a step already run was dropped by the run but replayed by its scene
    with pytest.raises(ParameterError, match="step 1 has passed: the run is at step 3"):
        sim.schedule_events([{"step": 5, "set": {"cutoff": 0.7}},
                             {"step": 1, "set": {"cutoff": 0.6}}])
    assert sim.schedule == {}  # nothing queued when one of them is refused
    # numpy steps and ids, a tuple or an array of ids, as pick() takes them (the first version
    # of these checks refused them)
    ids = sim.snapshot().ids[5:8]
    sim.schedule_events([{"step": np.int64(4), "pick": ids}, {"step": 4.0, "pick": (9,)},
                         {"step": 4, "unpick": [np.int64(9)]}])
    sim.schedule_events([{"step": 3, "set": {"cutoff": 0.6}}])  # the current step still applies
    sim.run(max_steps=10)
    assert sim.params.cutoff == 0.6 and sim.picked_ids == {int(i) for i in ids}
    replay = sim.scene().build()
    replay.run(max_steps=sim.step_count)
    assert np.array_equal(replay.snapshot().V, sim.snapshot().V)


def test_picks_under_boundary_sources_are_noted_and_not_written_as_sources(tmp_path, capsys):
    # the picks did nothing under sources = boundary, with no word, and the PLY still flagged
    # them as sources (the snapshot and the app's PLY did not)
    from cabbage.cli import main
    from cabbage.mesh.io import read_mesh

    scene = tmp_path / "s.toml"
    scene.write_text('picked = [0, 17]\n[scene]\nshape = "disk"\nmax_steps = 3\n')
    out = tmp_path / "s.ply"
    assert main(["grow", "--scene", str(scene), "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "2 picked vertices will not grow: sources = boundary" in err
    data = read_mesh(out)
    sim = Scene.load(scene).build()
    sim.run(max_steps=3)
    snap = sim.snapshot()
    assert snap.picked.sum() == 2 and (data.sources == snap.sources).all()
    assert not (data.sources & snap.picked).any()
    scene.write_text(scene.read_text() + '[params]\nsources = "both"\n')
    assert main(["grow", "--scene", str(scene), "--out", str(out), "--quiet"]) == 0
    assert "will not grow" not in capsys.readouterr().err
    sim = Scene.load(scene).build()
    sim.run(max_steps=3)
    assert read_mesh(out).sources[sim.snapshot().picked].all()  # both: the picks do grow


def test_an_inline_mesh_is_written_a_row_per_line_and_read_back_bit_for_bit(tmp_path):
    # the TOML writer gave every number its own line: 2,473 lines for a 162-vertex mesh
    import numpy as np

    from cabbage.mesh.shapes import make_shape

    V, F = make_shape("annulus", seed=2)
    V = V * np.pi * 1e-7  # digits that only repr keeps
    scene = Scene(mesh_data=(V, F), picked=[3], max_steps=4)
    text = scene.to_toml()
    assert len(text.splitlines()) < len(V) + len(F) + 80
    back = Scene.from_toml(text)
    assert np.array_equal(back.mesh_data[0], V) and np.array_equal(back.mesh_data[1], F)
    assert back.to_dict() == scene.to_dict() and back.picked == [3]
    # and so does a saved one (grow --save-scene; it still wrote a number per line)
    path = tmp_path / "inline.toml"
    scene.save(path)
    assert path.read_text() == text
