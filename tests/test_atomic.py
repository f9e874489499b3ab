"""Atomic writes (``cabbage.atomic``): a write into a folder that does not exist is refused with
one line naming the folder, for every writer built on them."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from cabbage.atomic import MissingFolderError, atomic_write, atomic_write_text
from cabbage.errors import CabbageError, MeshError
from cabbage.mesh.io import write_mesh
from cabbage.scene import Scene


def test_a_write_into_a_missing_folder_names_the_folder(tmp_path):
    target = tmp_path / "nodir" / "x.toml"
    with pytest.raises(MissingFolderError) as info:
        atomic_write_text(target, "a = 1\n")
    err = info.value
    folder = str(tmp_path / "nodir")
    assert str(err) == f"cannot write 'x.toml': directory {folder!r} does not exist"
    assert ".tmp" not in str(err) and "\n" not in str(err)
    # an error of Cabbage's (one line from a command) that is still the OSError callers catch
    assert isinstance(err, CabbageError) and isinstance(err, FileNotFoundError)
    assert err.errno == 2 and err.filename == str(target) and err.folder == folder
    assert err.strerror == f"directory {folder!r} does not exist"
    assert not (tmp_path / "nodir").exists() and os.listdir(tmp_path) == []
    # it survives a trip to another process (pickling), as the evaluation's workers need
    again = pickle.loads(pickle.dumps(err))
    assert type(again) is MissingFolderError and str(again) == str(err)


def test_a_missing_folder_several_levels_up_is_named(tmp_path):
    called = []
    with pytest.raises(MissingFolderError, match=r"directory '.*a[/\\]b' does not exist"):
        atomic_write(tmp_path / "a" / "b" / "m.bin", lambda fh: called.append(fh))
    assert called == []  # nothing was started


def test_scene_save_into_a_missing_folder_is_one_clear_error(tmp_path):
    with pytest.raises(CabbageError) as info:
        Scene(shape="disk").save(tmp_path / "nodir" / "s.toml")
    assert str(info.value) == (f"cannot write 's.toml': directory "
                               f"{str(tmp_path / 'nodir')!r} does not exist")
    assert os.listdir(tmp_path) == []
    # and into a folder that exists it writes as before
    Scene(shape="disk").save(tmp_path / "s.toml")
    assert Scene.load(tmp_path / "s.toml").shape == "disk"


def test_write_mesh_keeps_its_mesh_error_for_a_folder_gone_after_its_check(tmp_path, monkeypatch):
    # write_mesh checks the folder itself; should it vanish before the write, the atomic
    # helper's error still comes out as write_mesh's MeshError, in the same words
    import cabbage.mesh.io as mio

    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2]])
    gone = tmp_path / "gone"
    real_isdir = os.path.isdir
    monkeypatch.setattr(mio.os.path, "isdir",
                        lambda p: True if str(p) == str(gone) else real_isdir(p))
    with pytest.raises(MeshError) as info:
        write_mesh(gone / "x.ply", V, F)
    assert str(info.value) == f"cannot write 'x.ply': directory {str(gone)!r} does not exist"
