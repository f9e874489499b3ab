"""Scene files: what a malformed one is refused with, and how they are written."""

from __future__ import annotations

import pytest

from cabbage.errors import CabbageError, ParameterError
from cabbage.scene import Scene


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
