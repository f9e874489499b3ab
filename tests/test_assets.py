"""Every shipped scene and example mesh loads and runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cabbage.mesh.validate import assert_valid
from cabbage.scene import Scene

ASSETS = Path(__file__).resolve().parent.parent / "assets"
SCENES = sorted((ASSETS / "scenes").glob("*.toml"))


def test_there_are_scenes():
    assert len(SCENES) >= 4


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_scene_runs(path):
    scene = Scene.load(path)
    # the scene round-trips through TOML unchanged
    assert Scene.from_toml(scene.to_toml()).to_dict() == scene.to_dict()
    sim = scene.build()
    sim.run(max_steps=15)
    snap = sim.snapshot()
    assert np.isfinite(snap.V).all()
    assert_valid(sim.mesh)
    if scene.params.sources != "boundary":
        assert snap.picked.any()
