"""API meta-test (dm_pix style): the contract's top-level names exist, are documented, and
importing jaxgfx changes no global JAX configuration."""

import inspect
import subprocess
import sys

import jaxgfx

CONTRACT = [
    "load_scene", "render", "scenes", "rotate_x", "rotate_y", "rotate_z", "translate", "scale",
    "perspective", "look_at", "viewport", "rasterize", "soft_silhouette", "loop_subdivide",
    "cardinal_spline", "fit",
]


def test_contract_names_exist_and_are_documented():
    for name in CONTRACT:
        obj = getattr(jaxgfx, name)
        assert inspect.getdoc(obj), f"jaxgfx.{name} has no docstring"
        if callable(obj):
            sig = inspect.signature(obj)
            assert all(p.annotation is not inspect.Parameter.empty or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
                       for p in sig.parameters.values()) or name in ("fit",), f"jaxgfx.{name} lacks annotations"
    for name in dir(jaxgfx):
        if not name.startswith("_"):
            getattr(jaxgfx, name)


def test_import_does_not_touch_jax_config():
    code = ("import jax; before = jax.config.values.copy() if hasattr(jax.config, 'values') else None; "
            "import jaxgfx; import jaxgfx.render; "
            "after = jax.config.values.copy() if hasattr(jax.config, 'values') else None; "
            "print(before == after, jax.config.read('jax_enable_x64'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["True", "False"]
