"""Inputs as users' own tools write them: scene and mesh files from other programs, and
values at the edges of what the scene format allows."""

import json

import numpy as np
import pytest

import jaxgfx
from jaxgfx.cli import main
from jaxgfx.geometry.obj import read_obj, read_obj_mesh

TRIANGLE = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"


def _scene(**render):
    return {
        "render": {"width": 16, "height": 16, **render},
        "camera": {"position": [3, 0.5, 0.2], "target": [0, 0, 0]},
        "lights": [{"type": "point", "position": [2, 2, 1]}],
        "materials": {"m": {}},
        "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1, "material": "m"}],
    }


def test_obj_and_mtl_with_byte_order_mark(tmp_path):
    bom = b"\xef\xbb\xbf"
    (tmp_path / "m.mtl").write_bytes(bom + b"newmtl red\r\nKd 1 0 0\r\n")
    obj = tmp_path / "t.obj"
    obj.write_bytes(bom + b"mtllib m.mtl\r\nusemtl red\r\n" + TRIANGLE.encode())
    v, f = read_obj(obj)
    assert v.shape == (3, 3) and f.tolist() == [[0, 1, 2]]
    mesh = read_obj_mesh(obj)
    assert np.allclose(mesh.material["Kd"], [1, 0, 0])


def test_mtllib_file_name_with_spaces(tmp_path):
    (tmp_path / "my materials.mtl").write_text("newmtl a b\nKd 0 1 0\n")
    obj = tmp_path / "t.obj"
    obj.write_text("mtllib my materials.mtl\nusemtl a b\n" + TRIANGLE)
    mesh = read_obj_mesh(obj)
    assert list(mesh.materials) == ["a b"]
    assert np.allclose(mesh.material["Kd"], [0, 1, 0])
    # Several libraries on one line still read as several files.
    (tmp_path / "x.mtl").write_text("newmtl x\nKd 1 0 0\n")
    (tmp_path / "y.mtl").write_text("newmtl y\nKd 0 0 1\n")
    obj.write_text("mtllib x.mtl y.mtl\nusemtl y\n" + TRIANGLE)
    assert set(read_obj_mesh(obj).materials) == {"x", "y"}


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_scene_file_with_byte_order_mark(tmp_path, suffix):
    path = tmp_path / f"s{suffix}"
    if suffix == ".json":
        text = json.dumps(_scene())
    else:
        text = ('[camera]\nposition = [3, 0, 0]\ntarget = [0, 0, 0]\n[materials.m]\n'
                '[[objects]]\ntype = "sphere"\ncenter = [0, 0, 0]\nradius = 1\nmaterial = "m"\n')
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert len(jaxgfx.load_scene(path).objects) == 1


def test_scene_file_not_utf8(tmp_path):
    path = tmp_path / "s.toml"
    path.write_bytes(b'[camera]\nposition = [3, 0, 0]\n# caf\xe9\ntarget = [0, 0, 0]\n')
    with pytest.raises(jaxgfx.SceneError, match="line 3: not UTF-8"):
        jaxgfx.load_scene(path)


def test_negative_background_is_refused():
    d = _scene(background=[-1, 0, 0])
    with pytest.raises(jaxgfx.SceneError, match=r"^render\.background: expected non-negative"):
        jaxgfx.load_scene(d)


def test_seed_beyond_64_bits_is_a_scene_error(tmp_path, capsys):
    with pytest.raises(jaxgfx.SceneError, match=r"^render\.seed: expected an integer <="):
        jaxgfx.load_scene(_scene(seed=2**64))
    assert jaxgfx.load_scene(_scene(seed=2**63 - 1)).render.seed == 2**63 - 1
    path = tmp_path / "s.json"
    path.write_text(json.dumps(_scene()))
    assert main(["render", str(path), "--seed", str(2**64), "--npy", str(tmp_path / "o.npy")]) == 2
    assert "render.seed" in capsys.readouterr().err


def _cube():
    v = [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    # Counter-clockwise seen from outside.
    f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    return v, f


def _outward(mesh):
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return np.einsum("fj,fj->f", n, tri.mean(1) - v.mean(0)) > 0


@pytest.mark.parametrize("scale", [[1, 1, -1], [-1, -1, -1]])
def test_mirrored_mesh_keeps_its_front_faces(scale):
    v, f = _cube()
    d = _scene(method="raster", cull_backfaces=True)
    d["objects"] = [{"type": "mesh", "vertices": v, "faces": f, "material": "m",
                     "shading": "flat", "rotate_deg": [10, 20, 0]}]
    plain = jaxgfx.load_scene(d)
    d["objects"][0]["scale"] = scale  # the cube is symmetric: the same shape, mirrored
    mirrored = jaxgfx.load_scene(d)
    assert _outward(plain.objects[0]).all() and _outward(mirrored.objects[0]).all()
    a, b = np.asarray(jaxgfx.render(plain)), np.asarray(jaxgfx.render(mirrored))
    assert (a.sum(-1) > 0).mean() > 0.2
    assert np.allclose(a, b, atol=1e-5)


def _shadow_scene(method, far, stray_vertex):
    # A triangle over the floor; its mesh has a vertex that no face uses (as mesh files can),
    # far from everything or beside the triangle. Both cases have the same shapes: one program.
    unused = [1e29, 0, 0] if stray_vertex else [0, 0.5, 0]
    caster = {"type": "mesh", "vertices": [[-1, 0.5, -1], [1, 0.5, -1], [0, 0.5, 1], unused],
              "faces": [[0, 2, 1]], "material": "m"}
    return {"render": {"method": method, "width": 32, "height": 32, "shadow_map_size": 256},
            "camera": {"position": [4, 2, 0], "target": [0, -0.5, 0], "far": far},
            "lights": [{"type": "point", "position": [1, 3, 1], "cast_shadows": True},
                       {"type": "ambient", "color": [0.1, 0.1, 0.1]}],
            "materials": {"m": {"diffuse": [0.8, 0.8, 0.8], "ambient": [1, 1, 1]}},
            "objects": [caster, {"type": "plane", "point": [0, -1, 0], "normal": [0, 1, 0], "material": "m"}]}


@pytest.mark.parametrize(("far", "stray_vertex"), [(1e4, False), (1e8, False), (100, True)])
def test_point_light_shadow_map_survives_far_geometry(far, stray_vertex):
    """An unbounded floor under a far camera plane (its square reaches 2 * far), or a stray
    vertex, stretches the light's cube map; its near plane must still not clip the caster
    beside the light. Judged as tests/test_cross_method.py judges shadow maps against shadow
    rays: at least 95% of the pixels within 0.03 (with the near plane at a fixed share of far,
    the caster's shadow vanished and 87-90% agreed). At far = 1e8 the floor itself is the test:
    drawn as two triangles reaching 2e8, float32 interpolation across them got its depth wrong
    (25% agreed); the ringed tessellation keeps every triangle about as wide as it is far."""
    a, b = (np.asarray(jaxgfx.render(jaxgfx.load_scene(_shadow_scene(m, far, stray_vertex))))
            for m in ("raster", "raytrace"))
    in_shadow = b.mean(-1) < 0.101  # ambient only
    assert in_shadow.sum() > 100, "the scene should show a shadow"
    share = (np.abs(a - b).max(-1) <= 0.03).mean()
    assert share >= 0.95, f"only {share:.1%} of the pixels agree with the ray tracer's shadow rays"


def test_scene_checks_are_relative_to_the_scene_size():
    """A scene modelled at 1e-9 (nanometres in metres) loads: the camera target, a transform's
    singularity and a plane's tangent are judged relative to their own size, not against
    absolute constants; what is degenerate at any size is still refused, naming the key."""
    s = 1e-9
    d = {
        "camera": {"position": [3 * s, 0.5 * s, 0.2 * s], "target": [0, 0, 0], "near": 0.01 * s, "far": 10 * s},
        "lights": [{"type": "point", "position": [2 * s, 2 * s, 1 * s]}],
        "materials": {"m": {}},
        "objects": [
            {"type": "mesh", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "faces": [[0, 1, 2]],
             "material": "m", "transform": [[s, 0, 0, 0], [0, s, 0, 0], [0, 0, s, 0], [0, 0, 0, 1]]},
            {"type": "plane", "point": [0, -s, 0], "normal": [0, 1, 0], "tangent": [s, 0, 0],
             "size": 3 * s, "material": "m"},
        ],
    }
    scene = jaxgfx.load_scene(d)
    assert np.isfinite(np.asarray(jaxgfx.render(scene))).all()
    bad_target = json.loads(json.dumps(d))
    bad_target["camera"]["target"] = [3 * s, 0.5 * s, 0.2 * s * (1 + 1e-9)]
    with pytest.raises(jaxgfx.SceneError, match="camera.target"):
        jaxgfx.load_scene(bad_target)
    flat = json.loads(json.dumps(d))
    flat["objects"][0]["transform"][2][2] = 1e-13 * s
    with pytest.raises(jaxgfx.SceneError, match="singular"):
        jaxgfx.load_scene(flat)
    parallel = json.loads(json.dumps(d))
    parallel["objects"][1]["tangent"] = [0, 2 * s, 0]
    with pytest.raises(jaxgfx.SceneError, match="tangent"):
        jaxgfx.load_scene(parallel)


def test_look_along_keeps_the_direction_far_from_the_origin():
    """``look_along(eye, d, up)`` is ``look_at(eye, eye + d, up)`` wherever the sum is exact,
    and stays the right view where it is not (float32 eye at 2.5e8, unit d: ``eye + d`` rounds
    back to ``eye``); the float64 ``look_at`` is the reference."""
    import jax

    from jaxgfx import transforms as T

    eye, d, up = np.array([2.0, -1.0, 0.5]), np.array([0.3, 0.2, -0.9]), np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(T.look_along(eye, d, up), T.look_at(eye, eye + d, up), rtol=1e-6, atol=1e-6)
    far = np.array([2.5e8, -4e8, 3e8], np.float32)
    with jax.enable_x64(True):
        ref = np.asarray(T.look_at(far.astype(np.float64), far.astype(np.float64) + d, up))
    got = np.asarray(T.look_along(far, d.astype(np.float32), up.astype(np.float32)))
    np.testing.assert_allclose(got[:3, :3], ref[:3, :3], atol=1e-6)
    np.testing.assert_allclose(got[:3, 3], ref[:3, 3], rtol=1e-6)
    with pytest.raises(ValueError, match="direction is zero"):
        T.look_along(eye, np.zeros(3), up)
