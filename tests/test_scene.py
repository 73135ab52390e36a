"""The scene contract: loading, key paths, and errors that name the key path (docs/scene-format.md)."""

import copy
import dataclasses
import json

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxgfx
from jaxgfx.scene import SceneError, float_paths, load_scene, scene_to_dict

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")

BASE = {
    "render": {"method": "raytrace", "width": 8, "height": 8},
    "camera": {"position": [3, 0, 0], "target": [0, 0, 0], "up": [0, 0, 1]},
    "lights": [{"type": "point", "position": [2, 0, 1]}],
    "materials": {"grey": {"diffuse": [0.5, 0.5, 0.5]}},
    "objects": [
        {"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "grey"},
        {"type": "mesh", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "faces": [[0, 1, 2]], "material": "grey"},
        {"type": "plane", "point": [0, 0, -1], "normal": [0, 0, 1], "material": "grey"},
    ],
}


def edit(path, value=None, delete=False):
    d = copy.deepcopy(BASE)
    node = d
    for k in path[:-1]:
        node = node[k]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


def test_base_loads_and_round_trips(tmp_path):
    s = load_scene(BASE)
    assert isinstance(s, jaxgfx.Scene) and len(s.objects) == 3
    p = tmp_path / "s.json"
    p.write_text(json.dumps(scene_to_dict(s)))
    s2 = load_scene(p)
    assert np.allclose(s2.camera.target, s.camera.target)
    assert s2.render == s.render or s2.render.width == s.render.width


def test_builtin_scenes_load_and_toml_equals_json(tmp_path):
    for name in jaxgfx.scenes.names():
        s = load_scene(name)
        assert s.source.endswith(f"{name}.toml")
    d = scene_to_dict(load_scene("seed-sphere"))
    p = tmp_path / "seed.json"
    p.write_text(json.dumps(d))
    toml, back = load_scene("seed-sphere"), load_scene(p)
    # The same scene: equal leaves, and equal static fields but the file it came from.
    back_as_toml = dataclasses.replace(back, source=toml.source)
    assert jax.tree_util.tree_structure(back_as_toml) == jax.tree_util.tree_structure(toml)
    for x, y in zip(jax.tree_util.tree_leaves(toml), jax.tree_util.tree_leaves(back), strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    # The file name is static, so the two scenes are two programs, and one of them may come
    # from a compile with other XLA options (an earlier module's, through the shared caches):
    # float32 rounding of reordered sums of terms <= 1, a few ulp.
    a, b = jaxgfx.render(toml), jaxgfx.render(back)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-6)


BAD = [
    # (edit, expected key path in the message)
    (lambda: edit(["objects", 0, "radius"], delete=True), "objects[0].radius"),            # missing key
    (lambda: edit(["camera", "position"], [1, 2]), "camera.position"),                      # wrong length
    (lambda: edit(["camera", "position"], [1, float("nan"), 0]), "camera.position[1]"),   # NaN
    (lambda: edit(["lights", 0, "position"], [float("inf"), 0, 0]), "lights[0].position[0]"),  # inf
    (lambda: edit(["objects", 0, "radius"], -1.0), "objects[0].radius"),                  # negative radius
    (lambda: edit(["objects", 0, "material"], "gold"), "objects[0].material"),            # unknown material
    (lambda: edit(["objects", 1, "faces"], [[0, 1, 3]]), "objects[1].faces[0][2]"),       # index out of range
    (lambda: edit(["objects", 2, "normal"], [0, 0, 0]), "objects[2].normal"),             # zero-length direction
    (lambda: edit(["camera", "up"], [-2, 0, 0]), "camera.up"),                            # up parallel to view
    (lambda: edit(["camera", "near"], 200.0), "camera.far"),                              # near >= far
    (lambda: edit(["render", "method"], "scanline"), "render.method"),                    # unknown method
    (lambda: edit(["objects", 0, "type"], "torus"), "objects[0].type"),                   # unknown object type
    (lambda: edit(["objects", 0, "center"], [0, "a", 0]), "objects[0].center[1]"),       # non-numeric
    (lambda: edit(["objects", 1, "faces"], []), "objects[1].faces"),                      # empty mesh
    (lambda: edit(["render", "widht"], 8), "render.widht"),                               # unknown key
    (lambda: edit(["render", "width"], 0), "render.width"),                               # non-positive size
    (lambda: edit(["render", "spp"], 2.5), "render.spp"),                                 # non-integer
    (lambda: edit(["lights", 0, "type"], "spot"), "lights[0].type"),                      # unknown light
    (lambda: edit(["camera"], delete=True), "camera"),                                    # missing section
    (lambda: edit(["render", "pcf"], 4), "render.pcf"),                                   # even PCF kernel
    (lambda: edit(["materials", "grey", "diffuse"], [0.5, -0.1, 0.5]), "materials.grey.diffuse"),  # negative colour
    (lambda: edit(["objects", 0, "radius"], True), "objects[0].radius"),                  # bool is not a number
    (lambda: edit(["camera", "fov_y"], 180.0), "camera.fov_y"),                           # fov out of range
    (lambda: edit(["lights", 0, "direction"], [0, 0, 1]), "lights[0].direction"),         # key of another light type
    (lambda: edit(["objects", 0, "transform"], [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
     "objects[0].transform"),                                                             # non-uniform sphere scale
    (lambda: edit(["objects"], []), "objects"),                                           # no objects
]


@pytest.mark.parametrize("make,path", BAD, ids=[p for _, p in BAD])
def test_bad_scenes_name_the_key_path(make, path):
    with pytest.raises(ValueError) as info:
        load_scene(make())
    assert isinstance(info.value, SceneError)
    assert str(info.value).startswith(path), str(info.value)
    assert info.value.path == path


def test_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[render\nwidth = 3")
    with pytest.raises(SceneError, match="not valid TOML"):
        load_scene(bad)
    with pytest.raises(SceneError, match="not found"):
        load_scene(tmp_path / "missing.toml")
    with pytest.raises(SceneError, match="built-in"):
        load_scene("no-such-scene")
    mesh = tmp_path / "m.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    d = copy.deepcopy(BASE)
    d["objects"][1] = {"type": "mesh", "path": str(mesh), "material": "grey", "translate": [0, 0, 1]}
    s = load_scene(d)
    assert np.allclose(s.objects[1].vertices[:, 2], 1.0)
    d["objects"][1]["path"] = str(tmp_path / "nope.obj")
    with pytest.raises(SceneError, match=r"objects\[1\].path"):
        load_scene(d)


def test_transform_keys():
    d = copy.deepcopy(BASE)
    d["objects"][0].update({"translate": [1, 2, 3], "scale": 2.0, "rotate_deg": [0, 0, 90]})
    s = load_scene(d)
    assert np.allclose(s.objects[0].center, [1, 2, 3]) and np.isclose(float(s.objects[0].radius), 2.0)


def test_key_paths():
    s = load_scene(BASE)
    assert np.allclose(s.get("lights[0].position"), [2, 0, 1])
    s2 = s.with_value("materials.grey.specular", [0.2, 0.2, 0.2])
    assert "specular" in s2.materials["grey"].terms and "specular" not in s.materials["grey"].terms
    with pytest.raises(ValueError, match="out of range"):
        s.get("lights[3].position")
    with pytest.raises(ValueError, match="no field"):
        s.get("camera.zoom")
    with pytest.raises(ValueError, match="shape"):
        s.with_value("camera.position", [1.0, 2.0])
    paths = float_paths(s)
    assert "materials.grey.diffuse" in paths and "objects[0].radius" in paths and "camera.fov_y" in paths


# --- Property-based: random malformations never escape as anything but a SceneError. ---------

def _leaves(d, prefix=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _leaves(v, prefix + (k,))
    elif isinstance(d, list) and d and not all(isinstance(x, (int, float)) for x in d):
        for i, v in enumerate(d):
            yield from _leaves(v, prefix + (i,))
    else:
        yield prefix


LEAF_PATHS = list(_leaves(BASE))
GARBAGE = st.one_of(
    st.none(), st.booleans(), st.text(max_size=4), st.integers(-5, 5),
    st.floats(allow_nan=True, allow_infinity=True),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=5),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.lists(st.lists(st.integers(-3, 5), max_size=4), max_size=3),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(LEAF_PATHS), GARBAGE, st.booleans()), min_size=1, max_size=3))
def test_random_malformed_scenes(mutations):
    d = copy.deepcopy(BASE)
    for path, value, delete in mutations:
        node = d
        try:
            for k in path[:-1]:
                node = node[k]
            if delete and isinstance(node, dict):
                node.pop(path[-1], None)
            else:
                node[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue
    try:
        s = load_scene(d)
    except SceneError as e:
        assert e.path is not None and str(e)
        return
    # What loads must render to a finite image of the right shape (no error from inside JAX).
    img = jaxgfx.render(s)
    assert img.shape == (s.render.height, s.render.width, 3)
    assert bool(np.all(np.isfinite(np.asarray(img))))


def test_render_rejects_non_scene():
    with pytest.raises(TypeError, match="load_scene"):
        jaxgfx.render({"camera": {}})
    assert jax.numpy.asarray(1).dtype is not None
