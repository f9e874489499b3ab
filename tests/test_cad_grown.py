"""The CAD stage on the forms users grow: the shipped scenes, the app's default form (a disk
grown to 30,000 vertices), grown annuli and Möbius bands, and a form grown for a shell thickness.

Every form is grown here with ``cabbage grow`` and default parameters (about a minute in all)
and converted at 0.1 of its mean edge length, the thickness the issue asks every form to take.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cabbage.cad.checks import self_intersecting_faces
from cabbage.cad.pipeline import check_input, convert, write_outputs
from cabbage.cad.project import closest_points_on_mesh
from cabbage.cad.quads import boundary_deviation, quad_remesh
from cabbage.cad.shell import ShellFamily
from cabbage.cli import main
from cabbage.errors import MeshError
from cabbage.mesh.io import read_mesh
from cabbage.mesh.shapes import make_shape

pytestmark = pytest.mark.slow

SCENES = sorted(p.stem for p in (Path(__file__).parents[1] / "assets" / "scenes").glob("*.toml"))
#: (name, cabbage grow arguments): grown forms of several shapes and seeds, free of crossings
GROWN = {
    "disk-30k (the app's default form)": ["--init", "disk", "--max-vertices", "30000"],
    "annulus-10k seed 3": ["--init", "annulus", "--seed", "3", "--max-vertices", "10000"],
    "mobius-10k seed 1": ["--init", "mobius", "--seed", "1", "--max-vertices", "10000"],
}
FORMS = [f"scene {s}" for s in SCENES] + list(GROWN)


@pytest.fixture(scope="session")
def grow(tmp_path_factory):
    """Grow a form once per session with the command line; returns its PLY path."""
    folder = tmp_path_factory.mktemp("grown")
    done: dict[str, Path] = {}

    def get(form: str) -> Path:
        if form not in done:
            out = folder / f"{len(done)}.ply"
            if form.startswith("scene "):
                scene = Path(__file__).parents[1] / "assets" / "scenes" / f"{form[6:]}.toml"
                args = ["--scene", str(scene)]
            else:
                args = GROWN[form]
            assert main(["grow", *args, "--out", str(out), "--quiet"]) == 0
            done[form] = out
        return done[form]

    return get


def _mean_edge(V: np.ndarray, F: np.ndarray) -> float:
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return float(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1).mean())


@pytest.mark.parametrize("form", FORMS)
def test_grown_form_converts_at_a_tenth_of_its_edge(form, grow, tmp_path):
    import rhino3dm
    import trimesh

    mesh = read_mesh(grow(form))
    V, F = mesh.V, mesh.F
    assert not self_intersecting_faces(V, F).any()  # the form is a fair input
    L = _mean_edge(V, F)
    t = 0.1 * L
    result = convert(V, F, t)
    assert result.brep.IsValid and result.brep.IsSolid
    big = V.shape[0] > 20000
    paths = {"stl": tmp_path / "s.stl"} if big else {"stl": tmp_path / "s.stl",
                                                      "out_3dm": tmp_path / "s.3dm"}
    write_outputs(result, **paths)
    if not big:  # the 30k form's Brep was checked as decoded from its bytes above
        model = rhino3dm.File3dm.Read(str(paths["out_3dm"]))
        breps = [o.Geometry for o in model.Objects if isinstance(o.Geometry, rhino3dm.Brep)]
        assert len(breps) == 1 and breps[0].IsValid and breps[0].IsSolid
        assert len(breps[0].Faces) == result.solid.Q.shape[0]
    stl = trimesh.load(paths["stl"], process=True)
    assert stl.is_watertight and stl.is_winding_consistent
    assert not self_intersecting_faces(np.asarray(stl.vertices), np.asarray(stl.faces)).any()
    # close to area x thickness (thinner only at a few crumpled points)
    assert result.volume == pytest.approx(result.area * t, rel=0.03)
    assert result.thinned < 0.01 * V.shape[0]
    # within half the thickness plus a fraction of an edge of the grown surface
    Vt = result.tessellation[0]
    d = np.linalg.norm(closest_points_on_mesh(Vt, V, F) - Vt, axis=1)
    assert d.max() <= 0.5 * t + 0.5 * L
    assert np.quantile(d, 0.99) <= 0.5 * t + 0.1 * L
    # its rim follows the grown rim: a crumpled rim point moves at most half an edge, a rim
    # quad's new vertex sits 0.08 of its edge outside
    assert boundary_deviation(result.sheet.V, result.sheet.Q, V, F) <= 0.6 * L


@pytest.mark.parametrize("scene", SCENES)
def test_every_shipped_scene_grows_out_of_its_plane(scene, grow):
    # each scene starts as a flat sheet; a form that stays flat shows nothing of what its scene
    # names (the first twist scene turned its growth within the disk's plane and grew a flat
    # disk).  Flat, the faces' areas projected on the best-fitting plane add up to the whole
    # area; the ruffled rim of the default scene, the flattest form, brings it to 0.88.
    mesh = read_mesh(grow(f"scene {scene}"))
    V, F = mesh.V, mesh.F
    normal = np.linalg.svd(V - V.mean(axis=0))[2][2]
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert np.abs(n @ normal).sum() < 0.95 * np.linalg.norm(n, axis=1).sum()


def test_refusal_names_a_thickness_that_works_and_smaller_ones_work(grow):
    mesh = read_mesh(grow("scene petal"))
    V, F = mesh.V, mesh.F
    L = _mean_edge(V, F)
    with pytest.raises(MeshError, match="largest thickness that works is") as info:
        convert(V, F, 1.5 * L)
    safe = float(str(info.value).rsplit(" ", 1)[1])
    assert 0.1 * L < safe < 1.5 * L
    assert convert(V, F, safe).thickness == safe
    # monotone: with the sheet fixed, every thinner shell passes, every thicker one above the
    # first refusal fails
    fam = ShellFamily(quad_remesh(*check_input(V, F)[:2]), "both")
    ladder = np.r_[np.linspace(0.1, 1.0, 4) * safe, 1.5 * safe, 3.0 * safe]
    passed = [fam.fit(x).ok for x in ladder]
    assert all(passed[:4]) and not passed[-1]
    assert passed == sorted(passed, reverse=True)


def test_crumpled_points_need_the_relief(grow):
    mesh = read_mesh(grow("disk-30k (the app's default form)"))
    V, F, _ = check_input(mesh.V, mesh.F)
    t = 0.01 * _mean_edge(V, F)
    bare = ShellFamily(quad_remesh(V, F, relief=False), "both")
    relieved = quad_remesh(V, F)
    assert relieved.relieved > 0 and relieved.relief_move <= 0.5 + 1e-9
    assert not bare.check(t).ok  # crumpled points fold the offset at any thickness
    assert ShellFamily(relieved, "both").check(t).ok


def test_form_grown_for_a_shell_thickness_converts_at_it(tmp_path, capsys):
    import rhino3dm

    from cabbage.collision.corrective import SHELL_MAX

    V0, F0 = make_shape("disk")
    T = round(0.99 * SHELL_MAX * _mean_edge(V0, F0), 4)  # the thickest it allows
    grown = tmp_path / "shell.ply"
    assert main(["grow", "--init", "disk", "--max-vertices", "8000", "--set",
                 f"shell_thickness={T}", "--out", str(grown), "--quiet"]) == 0
    assert read_mesh(grown).shell_thickness == T
    out = tmp_path / "shell.3dm"
    capsys.readouterr()
    assert main(["cad", str(grown), "--out", str(out)]) == 0  # no --thickness: the PLY's
    assert f"thickness {T:g} (both)" in capsys.readouterr().out
    model = rhino3dm.File3dm.Read(str(out))
    (solid,) = [o for o in model.Objects if isinstance(o.Geometry, rhino3dm.Brep)]
    assert solid.Geometry.IsValid and solid.Geometry.IsSolid
    assert float(solid.Attributes.GetUserString("cabbage.thickness")) == T
    assert float(solid.Attributes.GetUserString("cabbage.shell_thickness")) == T


def _grown_torus(tmp_path: Path, vertices: int = 3000,
                 sets: tuple[str, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    out = tmp_path / "torus.ply"
    extra = [arg for s in sets for arg in ("--set", s)]
    assert main(["grow", "--init", "punctured-torus", "--max-vertices", str(vertices),
                 *extra, "--out", str(out), "--quiet"]) == 0
    mesh = read_mesh(out)
    V, F, _ = check_input(mesh.V, mesh.F)
    assert not self_intersecting_faces(V, F).any()
    return V, F


def test_offset_normals_are_fitted_where_a_patch_turns_against_them(tmp_path, monkeypatch):
    """A grown punctured torus has quads folded across both diagonals at its creases, whose
    patches turn against the blend of their corners' normals (the shell's faces cross at any
    thickness there); fitting the normals to the sampled patches leaves fewer such quads, and
    changes nothing on a form that has none."""
    import cabbage.cad.shell as shell

    V, F = _grown_torus(tmp_path)
    sheet = quad_remesh(V, F)
    monkeypatch.setattr(shell, "NORMAL_ROUNDS", 0)
    bare = ShellFamily(sheet, "both")
    before = int(np.count_nonzero(bare._turned()))
    monkeypatch.undo()
    fitted = ShellFamily(sheet, "both")
    assert before > 0 and fitted.refitted > 0
    assert int(np.count_nonzero(fitted._turned())) < before
    assert int(np.count_nonzero(fitted.sheet_defects())) <= int(
        np.count_nonzero(bare.sheet_defects()))


def test_a_grown_punctured_torus_that_cannot_be_offset_is_refused_saying_why(tmp_path):
    """Known limitation (docs/cad.md): a grown punctured torus has crumpled points where no
    offset direction keeps every sampled patch on its side.  Until that is mended its refusal
    must say so in one line: the thinnest thickness tried and how many quads no thickness can
    offset, not a limit that does not work."""
    V, F = _grown_torus(tmp_path, 1500)
    L = _mean_edge(V, F)
    try:
        result = convert(V, F, 0.05 * L)
    except MeshError as err:
        text = str(err)
        assert "\n" not in text and "no thickness down to" in text
        assert "the largest thickness that works" not in text  # none is claimed
        floor = float(text.split("no thickness down to ", 1)[1].split(" ", 1)[0])
        assert floor < 0.01 * L  # it looked far below the thickness asked
        assert "--set method=collision --set growth_collision_threshold=0" in text  # what to do
    else:  # converting is what we want; then it must be a valid solid
        assert result.brep.IsValid and result.brep.IsSolid


def test_a_torus_grown_as_the_refusal_advises_converts(tmp_path):
    """The torus refusal's advice (the savoy scene's settings) works: such a torus converts at
    0.1 of its mean edge into a valid closed solid."""
    V, F = _grown_torus(tmp_path, 3000, ("method=collision", "growth_collision_threshold=0"))
    result = convert(V, F, 0.1 * _mean_edge(V, F))
    assert result.brep.IsValid and result.brep.IsSolid


def test_the_torus_advice_is_given_to_tori_only():
    from cabbage.cad.pipeline import _punctured_torus

    for kind, expected in (("punctured-torus", True), ("disk", False), ("annulus", False),
                           ("mobius", False)):
        V, F = make_shape(kind)
        assert _punctured_torus(F, V.shape[0]) is expected


def test_refusal_limit_works_a_bit_more_does_not_and_it_does_not_depend_on_the_ask(grow):
    """The largest thickness the refusal names is the same whatever thickness was asked above
    it (0.06 to 1000 here), converts, and 1 % more is refused."""
    mesh = read_mesh(grow("scene default"))
    V, F = mesh.V, mesh.F
    L = _mean_edge(V, F)
    named = set()
    for asked in (1.5 * L, 5.0, 1000.0):
        with pytest.raises(MeshError, match="largest thickness that works is") as info:
            convert(V, F, asked)
        named.add(float(str(info.value).rsplit(" ", 1)[1]))
    assert len(named) == 1
    safe = named.pop()
    assert 0.1 * L < safe < 1.5 * L
    assert convert(V, F, safe).thickness == safe
    with pytest.raises(MeshError, match="largest thickness that works is") as info:
        convert(V, F, 1.01 * safe)
    assert float(str(info.value).rsplit(" ", 1)[1]) == safe
