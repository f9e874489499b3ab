"""Packaging: the app installs as ``cabbage.app``, and the tested versions are the locked ones."""

from __future__ import annotations

import importlib.metadata
import re
import subprocess
import sys
import tomllib
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def _locked() -> dict[str, str]:
    """``{normalised name: version}`` of the lock's entries that apply to this interpreter."""
    env = default_environment()
    out = {}
    for line in (ROOT / "requirements.lock").read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        req = Requirement(line)
        if req.marker is not None and not req.marker.evaluate(env):
            continue
        (spec,) = req.specifier
        assert spec.operator == "==", line
        out[_norm(req.name)] = spec.version
    return out


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def test_every_package_folder_is_listed():
    listed = set(_pyproject()["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "cabbage").rglob(
        "__init__.py") if "__pycache__" not in p.parts}
    found |= {"cabbage.app"} if (ROOT / "app" / "__init__.py").exists() else set()
    found |= {"cabbage.scenes"} if (ROOT / "assets" / "scenes" / "__init__.py").exists() else set()
    assert listed == found


def test_app_installs_as_cabbage_app_and_not_as_app(tmp_path):
    """From a directory that is not the repository, ``app`` is not importable; ``cabbage.app`` is
    the repository's ``app/`` folder."""
    code = (
        "import importlib.util, cabbage.app.main as m;"
        "print(importlib.util.find_spec('app') is None);"
        "print(m.__file__)"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, check=True).stdout.split("\n")
    assert out[0] == "True"
    assert Path(out[1]).resolve() == (ROOT / "app" / "main.py").resolve()


def test_a_built_wheel_carries_the_app_and_the_shipped_scenes(tmp_path):
    """What a non-editable install gets: cabbage.app and every scene of assets/scenes."""
    import zipfile

    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                    "-q", "-w", str(tmp_path), str(ROOT)], check=True, capture_output=True)
    (wheel,) = tmp_path.glob("cabbage-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    scenes = {p.name for p in (ROOT / "assets" / "scenes").glob("*.toml")}
    assert scenes and {f"cabbage/scenes/{s}" for s in scenes} <= names
    assert "cabbage/app/main.py" in names and not any(n.startswith("app/") for n in names)


def test_every_dependency_is_locked():
    """Every dependency and extra of pyproject.toml has an exact version in the lock."""
    project = _pyproject()["project"]
    names = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        names += extra
    locked = _locked()
    missing = [n for n in names if _norm(Requirement(n).name) not in locked]
    assert not missing, f"not in requirements.lock: {missing}; refresh it (README)"


def test_locked_versions_satisfy_the_ranges():
    """The lock sits inside the ranges that people installing into their own environment get."""
    project = _pyproject()["project"]
    locked = _locked()
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in project["optional-dependencies"].values():
        reqs += [Requirement(r) for r in extra]
    for r in reqs:
        assert r.specifier.contains(locked[_norm(r.name)], prereleases=True), (r, locked[r.name])


def test_the_tested_environment_is_the_locked_one():
    """The suite runs on exactly the locked versions (the README's commands install them)."""
    drift = {}
    for name, version in _locked().items():
        try:
            have = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            drift[name] = (version, None)
            continue
        if have != version:
            drift[name] = (version, have)
    assert not drift, f"installed versions differ from requirements.lock (want, have): {drift}"


def test_the_command_line_parser_loads_without_the_engine():
    # `cabbage --help` and every usage error took 0.9 s, most of it compiling-machinery imports
    # (numba, scipy) that building the parser never needs
    code = ("import sys; from cabbage.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('numba', 'scipy', 'trimesh', 'viser') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"
