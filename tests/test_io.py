"""Mesh I/O: round trips that keep vertices, faces and winding; PLY growth/source properties;
STL vertex merging; scenes; atomic writes; refusals."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh

import cabbage.mesh.io as mio
from cabbage.errors import MeshError
from cabbage.mesh.check import check_mesh
from cabbage.mesh.io import read_mesh, write_mesh
from cabbage.mesh.shapes import make_shape


@pytest.fixture(scope="module")
def band():
    return make_shape("mobius", seed=4)  # non-orientable: winding must survive as it is


@pytest.mark.parametrize("ext, tol", [(".obj", 0.0), (".ply", 0.0), (".off", 0.0), (".glb", 1e-6)])
def test_round_trip_keeps_vertices_faces_and_winding(tmp_path, band, ext, tol):
    V, F = band
    path = tmp_path / f"band{ext}"
    write_mesh(path, V, F)
    data = read_mesh(path)
    assert data.V.dtype == np.float64 and data.F.dtype == np.int64
    assert data.V.shape == V.shape and np.array_equal(data.F, F)
    assert np.abs(data.V - V).max() <= tol * np.abs(V).max()
    s = check_mesh(data.V, data.F)
    assert (s.euler, len(s.boundary_loops), s.orientable) == (0, 1, False)
    V2, F2 = read_mesh(path)  # unpacks as the geometry
    assert np.array_equal(F2, F)


def test_ply_carries_growth_and_sources(tmp_path, band):
    V, F = band
    rng = np.random.default_rng(0)
    growth = rng.uniform(size=V.shape[0])
    sources = rng.uniform(size=V.shape[0]) < 0.1
    path = tmp_path / "grown.ply"
    write_mesh(path, V, F, growth=growth, sources=sources)
    with open(path, "rb") as fh:
        header = fh.read(400).split(b"end_header")[0].decode()
    assert "format binary_little_endian 1.0" in header
    assert "property float growth" in header and "property uchar source" in header
    data = read_mesh(path)
    assert np.array_equal(data.V, V) and np.array_equal(data.F, F)
    assert data.growth.dtype == np.float64
    np.testing.assert_allclose(data.growth, growth.astype(np.float32), rtol=0, atol=0)
    assert data.sources.dtype == bool and np.array_equal(data.sources, sources)
    # trimesh reads our file as an ordinary PLY too
    plain = trimesh.load(path, process=False)
    assert np.allclose(plain.vertices, V)


def test_ply_without_properties_has_none(tmp_path):
    V, F = make_shape("disk")
    write_mesh(tmp_path / "d.ply", V, F)
    data = read_mesh(tmp_path / "d.ply")
    assert data.growth is None and data.sources is None


def test_glb_colours_follow_growth(tmp_path):
    V, F = make_shape("disk")
    growth = np.linalg.norm(V, axis=1)
    write_mesh(tmp_path / "d.glb", V, F, growth=growth)
    scene = trimesh.load(tmp_path / "d.glb", process=False)
    mesh = next(iter(scene.geometry.values()))
    colours = np.asarray(mesh.visual.vertex_colors)[:, :3].astype(float)
    assert np.array_equal(colours.astype(np.uint8), mio.growth_colours(growth)[:, :3])
    # the ramp runs dark to bright: brightness grows with the growth factor
    brightness = colours.sum(axis=1)
    order = np.argsort(growth)
    assert brightness[order[-5:]].mean() > brightness[order[:5]].mean() + 200


def test_stl_is_merged_back_into_a_surface(tmp_path):
    V, F = make_shape("annulus", seed=2)
    path = tmp_path / "a.stl"
    write_mesh(path, V, F)
    raw = trimesh.load(path, process=False)
    assert len(raw.vertices) == 3 * len(F)  # STL really has no shared vertices
    data = read_mesh(path)
    assert data.V.shape == V.shape and data.F.shape == F.shape
    # same triangles, corner by corner, up to float32 rounding
    np.testing.assert_allclose(data.V[data.F], V[F], atol=1e-6)
    s = check_mesh(data.V, data.F)
    assert (s.euler, len(s.boundary_loops), s.orientable) == (0, 2, True)


def test_quads_are_triangulated(tmp_path):
    path = tmp_path / "quad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 4 3\n")
    data = read_mesh(path)
    assert data.F.shape == (2, 3)
    assert check_mesh(data.V, data.F).topology == "disk"


def _ply_text(V, polys, binary=False):
    head = ["ply", f"format {'binary_big_endian' if binary else 'ascii'} 1.0",
            f"element vertex {len(V)}", "property double x", "property double y",
            "property double z", f"element face {len(polys)}",
            "property list uchar int vertex_indices", "end_header"]
    out = ("\n".join(head) + "\n").encode()
    if binary:
        import struct

        out += b"".join(struct.pack(">3d", *v) for v in V)
        out += b"".join(struct.pack(f">B{len(p)}i", len(p), *p) for p in polys)
    else:
        out += "".join(" ".join(map(repr, v)) + "\n" for v in V).encode()
        out += "".join(f"{len(p)} " + " ".join(map(str, p)) + "\n" for p in polys).encode()
    return out


@pytest.mark.parametrize("binary", [False, True])
def test_ply_polygons_are_triangulated_as_obj_polygons_are(tmp_path, binary):
    # a kite (its short diagonal 1-3) and a non-convex L-shaped hexagon: a fan from the first
    # corner (trimesh's way) cuts the kite along its long diagonal and folds the L over itself
    kite = [[0.0, 0, 0], [1, -0.3, 0], [3, 0, 0], [1, 0.3, 0]]
    ell = [[1.0, 2, 0], [0, 2, 0], [0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0]]
    for name, V, polys in (("kite", kite, [[0, 1, 2, 3]]), ("ell", ell, [[0, 1, 2, 3, 4, 5]]),
                           ("two", kite, [[0, 1, 3], [1, 2, 3]]),
                           # mixed sizes: trimesh cannot read them from a binary face list
                           ("mixed", kite + [[2.0, 1, 0]], [[0, 1, 2, 3], [3, 2, 4]])):
        ply = tmp_path / f"{name}.ply"
        ply.write_bytes(_ply_text(V, polys, binary))
        obj = tmp_path / f"{name}.obj"
        obj.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in V)
                       + "".join("f " + " ".join(str(i + 1) for i in p) + "\n" for p in polys))
        a, b = read_mesh(ply), read_mesh(obj)
        assert np.array_equal(a.F, b.F) and a.triangulated == b.triangulated
        assert check_mesh(a.V, a.F).n_faces == sum(len(p) - 2 for p in polys)
        from cabbage.intersect import self_intersecting_faces

        assert not self_intersecting_faces(a.V, a.F).any()
    assert read_mesh(tmp_path / "kite.ply").F.tolist() == [[0, 1, 3], [1, 2, 3]]
    assert sorted(read_mesh(tmp_path / "mixed.ply").F.tolist()) == [[0, 1, 3], [1, 2, 3],
                                                                     [3, 2, 4]]
    whole = (tmp_path / "mixed.ply").read_bytes()
    for cut in (whole[:-2], whole + b"\0") if binary else ():  # short, or bytes past the end
        (tmp_path / "cut.ply").write_bytes(cut)
        with pytest.raises(MeshError, match="truncated or corrupt"):
            read_mesh(tmp_path / "cut.ply")
    assert read_mesh(tmp_path / "ell.ply").notes == [
        "triangulated 1 polygons with more than three corners"]


def test_a_mixed_binary_ply_with_another_face_list_is_read(tmp_path):
    # MeshLab writes per-corner texture coordinates as a second face list; the reader gave up
    import struct

    V = [[0.0, 0, 0], [1, -0.3, 0], [3, 0, 0], [1, 0.3, 0], [2.0, 1, 0]]
    polys = [[0, 1, 2, 3], [3, 2, 4]]
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(V)}",
            "property float x", "property float y", "property float z",
            f"element face {len(polys)}", "property list uchar int vertex_indices",
            "property list uchar float texcoord", "property uchar flags", "end_header"]
    body = b"".join(struct.pack("<3f", *v) for v in V)
    for p in polys:
        body += struct.pack(f"<B{len(p)}i", len(p), *p)
        body += struct.pack(f"<B{2 * len(p)}f", 2 * len(p), *([0.5] * (2 * len(p))))
        body += struct.pack("<B", 7)
    path = tmp_path / "tex.ply"
    path.write_bytes(("\n".join(head) + "\n").encode() + body)
    data = read_mesh(path)
    assert sorted(data.F.tolist()) == [[0, 1, 3], [1, 2, 3], [3, 2, 4]]
    (tmp_path / "cut.ply").write_bytes(path.read_bytes()[:-3])
    with pytest.raises(MeshError) as info:  # refused, and told what to do
        read_mesh(tmp_path / "cut.ply")
    assert "save it as ASCII PLY or OBJ" in str(info.value)


def test_obj_keeps_unreferenced_vertices_and_order(tmp_path):
    path = tmp_path / "u.obj"
    path.write_text("v 0 0 0\nv 5 5 5\nv 1 0 0\nv 0 1 0\nf 1 3 4\n")
    data = read_mesh(path)
    assert data.V.shape == (4, 3) and data.F.tolist() == [[0, 2, 3]]
    assert check_mesh(data.V, data.F).unreferenced == 1


def test_scene_with_several_meshes_is_concatenated(tmp_path):
    V, F = make_shape("disk")
    scene = trimesh.Scene()
    shift = np.eye(4)
    shift[:3, 3] = [5.0, 0.0, 0.0]
    scene.add_geometry(trimesh.Trimesh(V, F, process=False), geom_name="a")
    scene.add_geometry(trimesh.Trimesh(V, F, process=False), geom_name="b", transform=shift)
    path = tmp_path / "two.glb"
    path.write_bytes(scene.export(file_type="glb"))
    data = read_mesh(path)
    assert data.V.shape == (2 * len(V), 3) and data.F.shape == (2 * len(F), 3)
    assert np.isclose(data.V[:, 0].max(), V[:, 0].max() + 5.0, atol=1e-6)
    with pytest.raises(MeshError, match="2 connected components"):
        check_mesh(data.V, data.F)


def test_a_mirroring_node_keeps_the_faces_facing_out(tmp_path):
    # a node that mirrors (negative determinant) reverses the winding, as glTF says: kept as
    # stored, a mirrored sheet's faces turned to its other side
    V, F = make_shape("disk")
    up = float(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])[:, 2].sum())
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])  # x -> -x: the sheet stays in its plane
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.Trimesh(V, F, process=False), geom_name="a", transform=mirror)
    path = tmp_path / "mirrored.glb"
    path.write_bytes(scene.export(file_type="glb"))
    data = read_mesh(path)
    assert np.allclose(data.V[:, 0], -V[:, 0], atol=1e-6)
    N = np.cross(data.V[data.F[:, 1]] - data.V[data.F[:, 0]],
                 data.V[data.F[:, 2]] - data.V[data.F[:, 0]])
    assert np.sign(N[:, 2].sum()) == np.sign(up)  # the same side faces +z as before


# --------------------------------------------------------------------------------------------
# atomic writes
# --------------------------------------------------------------------------------------------


def _leftovers(directory):
    return [p for p in os.listdir(directory) if p.endswith(".tmp")]


def test_write_leaves_no_temporary_file(tmp_path):
    V, F = make_shape("disk")
    for ext in mio.WRITE_FORMATS:
        write_mesh(tmp_path / f"d{ext}", V, F)
    assert _leftovers(tmp_path) == []
    assert sorted(os.listdir(tmp_path)) == sorted(f"d{ext}" for ext in mio.WRITE_FORMATS)
    assert os.stat(tmp_path / "d.obj").st_mode & 0o777 == 0o644


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    V, F = make_shape("disk")
    path = tmp_path / "keep.obj"
    write_mesh(path, V, F)
    before = path.read_bytes()

    def half_then_fail(fh, V, F, growth, sources):
        fh.write(b"v 0 0 0\n")
        raise RuntimeError("disk full (simulated)")

    monkeypatch.setitem(mio._WRITERS, ".obj", half_then_fail)
    V2, F2 = make_shape("annulus")
    with pytest.raises(RuntimeError, match="simulated"):
        write_mesh(path, V2, F2)
    assert path.read_bytes() == before
    assert _leftovers(tmp_path) == []


def test_failed_replace_is_a_mesh_error_and_keeps_the_old_file(tmp_path, monkeypatch):
    V, F = make_shape("disk")
    path = tmp_path / "keep.ply"
    write_mesh(path, V, F)
    before = path.read_bytes()

    def refuse(src, dst):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(mio.os, "replace", refuse)
    with pytest.raises(MeshError, match="cannot write 'keep.ply': Permission denied"):
        write_mesh(path, *make_shape("annulus"))
    assert path.read_bytes() == before
    assert _leftovers(tmp_path) == []


# --------------------------------------------------------------------------------------------
# refusals
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, content, message",
    [
        (
            "x.foo",
            b"v 0 0 0\n",
            "cannot read 'x.foo': unsupported format; allowed: .obj, .ply, .stl, .off, .glb",
        ),
        ("noext", b"v 0 0 0\n", "cannot read 'noext': unsupported format"),
        ("empty.obj", b"", "cannot read 'empty.obj': the file is empty"),
        ("bad.ply", b"hello world\n", "cannot read 'bad.ply': it is not a valid PLY file "
         "(truncated or corrupt?): it does not start with a PLY header"),
        ("bad.glb", b"garbage\x00\x01", "cannot read 'bad.glb': "),
        ("points.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "cannot read 'points.obj': it holds no"),
        ("empty.stl", b"solid x\nendsolid x\n", "cannot read 'empty.stl': it holds no"),
        ("cut.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n", "cannot read 'cut.off': "),
        ("noy.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header"
         b"\n0\n", "cannot read 'noy.ply': it is not a valid PLY file (truncated or corrupt?)"),
        ("cut.stl", b"solid x\n facet normal 0 0 1\n  outer loop\n   vertex 0 0 0\n   vertex 1"
         b" 0 0\n" * 4, "cannot read 'cut.stl': no triangle in it could be read (truncated"),
        ("named.stl", b"solid " + b"a long name " * 10 + b"\nendsolid\n",
         "cannot read 'named.stl': it holds no triangles"),
    ],
)
def test_unreadable_files(tmp_path, name, content, message):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(MeshError) as info:
        read_mesh(path)
    assert str(info.value).startswith(message)
    assert "\n" not in str(info.value)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(MeshError) as info:
        read_mesh(tmp_path / "nope.obj")
    assert str(info.value) == f"cannot read {str(tmp_path / 'nope.obj')!r}: no such file"
    (tmp_path / "dir.obj").mkdir()
    with pytest.raises(MeshError, match="it is a folder, not a mesh file"):
        read_mesh(tmp_path / "dir.obj")


@pytest.mark.parametrize("name", ["meshes", "meshes.d", "meshes.xyz"])
def test_a_folder_is_refused_as_a_folder_whatever_its_name(tmp_path, name, capsys):
    from cabbage.cli import main

    folder = tmp_path / name
    folder.mkdir()
    with pytest.raises(MeshError) as info:
        read_mesh(folder)
    assert str(info.value) == (f"cannot read {str(folder)!r}: it is a folder, not a mesh file "
                               f"({', '.join(mio.READ_FORMATS)})")
    assert main(["check", str(folder)]) == 2
    err = capsys.readouterr().err.strip()
    assert "it is a folder" in err and "unsupported" not in err and "\n" not in err


_ASCII_PLY_HEAD = (b"ply\nformat ascii 1.0\ncomment cut short\nelement vertex 4\n"
                   b"property float x\nproperty float y\nproperty float z\nelement face 3\n"
                   b"property list uchar int vertex_indices\nend_header\n")
_ASCII_PLY_VERTICES = [b"0 0 0", b"1 0 0", b"0 1 0", b"1 1 0"]
_ASCII_PLY_FACES = [b"3 0 1 2", b"3 1 3 2", b"3 0 3 1"]


def _ascii_ply(path, lines):
    path.write_bytes(_ASCII_PLY_HEAD + b"\n".join(lines) + (b"\n" if lines else b""))
    return path


def test_a_whole_ascii_ply_is_read(tmp_path):
    data = read_mesh(_ascii_ply(tmp_path / "whole.ply", _ASCII_PLY_VERTICES + _ASCII_PLY_FACES))
    assert data.V.shape == (4, 3) and data.F.tolist() == [[0, 1, 2], [1, 3, 2], [0, 3, 1]]


@pytest.mark.parametrize("keep, element, promised, found", [
    (6, "face", 3, 2),  # the last face missing: trimesh silently read two
    (5, "face", 3, 1),
    (4, "face", 3, 0),
    (3, "vertex", 4, 3),
    (0, "vertex", 4, 0),
])
def test_a_truncated_ascii_ply_says_it_is_truncated(tmp_path, keep, element, promised, found):
    lines = (_ASCII_PLY_VERTICES + _ASCII_PLY_FACES)[:keep]
    path = _ascii_ply(tmp_path / "cut.ply", lines)
    with pytest.raises(MeshError) as info:
        read_mesh(path)
    text = str(info.value)
    assert text.startswith("cannot read 'cut.ply': the file is truncated: ")
    assert f"its header promises {promised} {element} elements, the file ends after {found}" in text
    assert "no triangles" not in text and "\n" not in text
    # cut inside a record: the record does not count
    path.write_bytes(path.read_bytes() + (b"3 0 1" if element == "face" else b"0.5 0.5"))
    with pytest.raises(MeshError, match=f"promises {promised} {element} elements, the file ends "
                       f"after {found}"):
        read_mesh(path)


def test_bad_writes(tmp_path):
    V, F = make_shape("disk")
    with pytest.raises(MeshError, match="cannot write 'x.foo': unsupported format; allowed"):
        write_mesh(tmp_path / "x.foo", V, F)
    with pytest.raises(MeshError, match="directory .* does not exist"):
        write_mesh(tmp_path / "missing" / "x.obj", V, F)
    with pytest.raises(MeshError, match="3 growth values for .* one per vertex"):
        write_mesh(tmp_path / "x.ply", V, F, growth=[0.1, 0.2, 0.3])
    with pytest.raises(MeshError, match="face indices must be in"):
        write_mesh(tmp_path / "x.obj", V, F + V.shape[0])
    with pytest.raises(MeshError, match=r"need V \(n, 3\)"):
        write_mesh(tmp_path / "x.obj", V[:, :2], F)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("growth, shown", [
    ([0.5] * 6 + [7.0], "vertex 6 has 7.0"),
    ([0.5] * 3 + [float("nan")] + [0.5] * 3, "vertex 3 has nan"),
    ([0.5] * 6 + [-0.25], "vertex 6 has -0.25"),
    ([0.5] * 6 + [float("inf")], "vertex 6 has inf"),
    ("abc", "got 'abc'"),
    ([0.5] * 6 + ["x"], "got [0.5, 0.5"),
])
def test_growth_must_be_finite_numbers_in_0_1(tmp_path, growth, shown):
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [2, 0, 0], [2, 1, 0], [3, 0, 0]])
    F = np.array([[0, 1, 2], [1, 3, 2], [1, 4, 3], [4, 5, 3], [4, 6, 5]])
    for ext in (".ply", ".obj"):
        with pytest.raises(MeshError) as info:
            write_mesh(tmp_path / f"g{ext}", V, F, growth=growth)
        text = str(info.value)
        assert text.startswith(f"cannot write 'g{ext}': growth must be finite numbers in "
                               "[0, 1], one per vertex")
        assert shown in text and "\n" not in text
    assert os.listdir(tmp_path) == []
    # the ends of the range are allowed, and survive the trip
    write_mesh(tmp_path / "g.ply", V, F, growth=[0.0, 1.0, 0.5, 0.0, 1.0, 0.25, 1.0])
    assert read_mesh(tmp_path / "g.ply").growth.tolist() == [0.0, 1.0, 0.5, 0.0, 1.0, 0.25, 1.0]


@pytest.mark.parametrize("thickness", [-1, -0.5, 0, 0.0, float("nan"), float("inf"), "0.1",
                                       True])
def test_shell_thickness_must_be_a_positive_finite_number(tmp_path, thickness):
    V, F = make_shape("disk")
    for ext in (".ply", ".obj"):
        with pytest.raises(MeshError) as info:
            write_mesh(tmp_path / f"t{ext}", V, F, shell_thickness=thickness)
        assert str(info.value) == (f"cannot write 't{ext}': shell_thickness must be a positive "
                                   f"finite number or None, got {thickness!r}")
    assert os.listdir(tmp_path) == []
    write_mesh(tmp_path / "t.ply", V, F, shell_thickness=np.float32(0.25))
    assert read_mesh(tmp_path / "t.ply").shell_thickness == 0.25


@pytest.mark.parametrize("kind", ["disk", "annulus", "mobius", "punctured-torus"])
def test_example_assets_are_the_canonical_shapes(kind):
    path = os.path.join(os.path.dirname(__file__), "..", "assets", "meshes", f"{kind}.obj")
    data = read_mesh(path)
    V, F = make_shape(kind)
    assert np.array_equal(data.F, F)  # regenerate with `python assets/make_assets.py`
    np.testing.assert_allclose(data.V, V, rtol=0, atol=1e-9)


def test_a_corrupt_ply_is_refused_as_corrupt_not_with_a_decoding_error(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "junk.ply"
    path.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\n"
                     + bytes([0x96]) + rng.bytes(4000))
    with pytest.raises(MeshError, match="not a valid PLY file") as info:
        read_mesh(path)
    assert "codec" not in str(info.value)


def test_messages_name_what_the_file_says(tmp_path):
    obj = tmp_path / "bad.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n")
    with pytest.raises(MeshError, match=r"vertex 7 \(OBJ counts from 1\), but the file has 3"):
        read_mesh(obj)
    off = tmp_path / "garbage.off"
    off.write_bytes(bytes(range(128, 256)) * 3)
    with pytest.raises(MeshError, match="starts with bytes that are not text") as info:
        read_mesh(off)
    assert str(info.value).isprintable()
    V, F = make_shape("disk")
    ply = tmp_path / "t.ply"
    write_mesh(ply, V, F, shell_thickness=0.01)
    text = ply.read_bytes().replace(b"shell_thickness 0.01", b"shell_thickness -1.0")
    ply.write_bytes(text)
    data = read_mesh(ply)
    assert data.shell_thickness is None
    assert any("shell_thickness '-1.0': not a positive number" in n for n in data.notes)


@pytest.mark.parametrize("ext", [".glb", ".stl"])
def test_32_bit_formats_refuse_a_mesh_they_would_wreck(tmp_path, ext):
    # a disk with edges about 0.1 moved 1e5 from the origin: 32-bit floats there are 0.008
    # apart, so a .glb or .stl of it would fold and collapse its faces
    V, F = make_shape("disk", vertices=300)
    far = V + np.array([1e5, 0.0, 0.0])
    with pytest.raises(MeshError, match=rf"cannot write 'f{ext}': \{ext} stores coordinates "
                                        r"in 32 bits.*write \.ply or \.obj"):
        write_mesh(tmp_path / f"f{ext}", far, F)
    assert os.listdir(tmp_path) == []
    write_mesh(tmp_path / "f.ply", far, F)  # 64-bit: kept exactly
    assert np.array_equal(read_mesh(tmp_path / "f.ply").V, far)
    near = V + np.array([10.0, 0.0, 0.0])  # 32-bit spacing 1e-6 there: written
    write_mesh(tmp_path / f"n{ext}", near, F)
    back = read_mesh(tmp_path / f"n{ext}").V  # (an STL is welded back, in another order)
    from scipy.spatial import cKDTree

    assert back.shape == near.shape and cKDTree(near).query(back)[0].max() < 1e-5


def test_non_finite_positions_are_not_written(tmp_path):
    V, F = make_shape("disk", vertices=300)
    V[7, 1] = np.nan
    with pytest.raises(MeshError, match="1 vertices have NaN or infinite coordinates"):
        write_mesh(tmp_path / "x.ply", V, F)
    assert os.listdir(tmp_path) == []


def test_a_sliver_at_the_origin_does_not_stop_a_32_bit_write(tmp_path):
    # one edge of 1e-7 at coordinates about 1: 32 bits lose it (as in any tool), but the
    # mesh is not far from the origin and the check refused it
    V, F = make_shape("disk", vertices=300)
    V = np.vstack([V, V[F[0, 0]] + [1e-7, 0.0, 0.0]])
    F = F.copy()
    F[0, 0] = V.shape[0] - 1
    write_mesh(tmp_path / "s.stl", V, F)
    assert (tmp_path / "s.stl").exists()


def test_writing_through_a_symbolic_link_writes_the_file_it_points_to(tmp_path):
    # the link was replaced by a regular file and the file it pointed to kept its old content
    from cabbage.atomic import atomic_write_text, writable_problem

    (tmp_path / "data").mkdir()
    real = tmp_path / "data" / "real.ply"
    real.write_text("old")
    link = tmp_path / "link.ply"
    link.symlink_to(real)
    V, F = make_shape("disk")
    assert writable_problem(link) is None
    write_mesh(link, V, F)
    assert link.is_symlink() and read_mesh(real).V.shape == V.shape
    dangling = tmp_path / "later.txt"
    dangling.symlink_to(tmp_path / "data" / "new.txt")  # a link to a file not made yet
    atomic_write_text(dangling, "made")
    assert dangling.is_symlink() and (tmp_path / "data" / "new.txt").read_text() == "made"
    assert sorted(p.name for p in (tmp_path / "data").iterdir()) == ["new.txt", "real.ply"]


def test_a_ply_names_the_cabbage_version_that_wrote_it(tmp_path):
    # a dataset's files said "written by cabbage", with no version to tell runs apart by
    import cabbage

    V, F = make_shape("disk")
    write_mesh(tmp_path / "x.ply", V, F)
    head = (tmp_path / "x.ply").read_bytes().split(b"end_header")[0].decode()
    assert f"comment written by cabbage {cabbage.__version__}\n" in head
    assert read_mesh(tmp_path / "x.ply").V.shape == V.shape
