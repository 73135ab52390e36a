"""Key paths into a scene: ``"materials.ball.diffuse"``, ``"lights[0].position"``, ``"camera.fov_y"``.

The layer below the scene types: these functions walk any tree of dataclasses, dicts and tuples
by field name, so :class:`jaxgfx.scene.Scene` can offer them as methods (``scene.get``,
``scene.with_value``) without this module importing the types."""

from __future__ import annotations

import dataclasses
import re

import equinox as eqx
import jax.numpy as jnp
import numpy as np

__all__ = ["parse_path", "get_path", "set_path", "float_paths"]

_TOKEN = re.compile(r"\.?([A-Za-z_][A-Za-z0-9_\-]*)|\[(\d+)\]")


def parse_path(path: str) -> list[str | int]:
    """``"lights[0].position"`` -> ``["lights", 0, "position"]``."""
    if not isinstance(path, str) or not path:
        raise ValueError(f"key path must be a non-empty string like 'lights[0].position', got {path!r}")
    out: list[str | int] = []
    pos = 0
    while pos < len(path):
        m = _TOKEN.match(path, pos)
        if not m or m.end() == pos:
            raise ValueError(f"key path {path!r}: cannot parse at {path[pos:]!r}")
        out.append(m.group(1) if m.group(1) is not None else int(m.group(2)))
        pos = m.end()
    return out


def _step(node, tok, path):
    if isinstance(tok, int):
        if not isinstance(node, tuple) or tok >= len(node):
            n = len(node) if isinstance(node, tuple) else 0
            raise ValueError(f"key path {path!r}: index [{tok}] out of range (there are {n})")
        return node[tok]
    if isinstance(node, dict):
        if tok not in node:
            raise ValueError(f"key path {path!r}: no {tok!r}; known: {', '.join(sorted(node))}")
        return node[tok]
    if not hasattr(node, tok) or tok.startswith("_"):
        fields = [f for f in getattr(node, "__dataclass_fields__", {}) if not f.startswith("_")]
        raise ValueError(f"key path {path!r}: {type(node).__name__} has no field {tok!r}; "
                         f"fields: {', '.join(fields)}")
    return getattr(node, tok)


def _getter(tokens, path):
    def get(s):
        node = s
        for t in tokens:
            node = _step(node, t, path)
        return node
    return get


def get_path(scene: eqx.Module, path: str):
    tokens = parse_path(path)
    value = _getter(tokens, path)(scene)
    if not isinstance(value, jnp.ndarray) and not isinstance(value, np.ndarray):
        raise ValueError(f"key path {path!r} names a {type(value).__name__}, not a float leaf")
    return value


def set_path(scene: eqx.Module, path: str, value) -> eqx.Module:
    """Replace one leaf. A material's static ``terms`` are refreshed so a term set from 0 to a
    non-zero value gets compiled (a term fitted from zero must stay on)."""
    tokens = parse_path(path)
    old = get_path(scene, path)
    new = jnp.asarray(value, old.dtype)
    if new.shape != old.shape:
        raise ValueError(f"key path {path!r}: expected shape {old.shape}, got {new.shape}")
    scene = eqx.tree_at(_getter(tokens, path), scene, new)
    if tokens[0] == "materials" and len(tokens) == 3 and tokens[2] in (
        "emission", "ambient", "diffuse", "specular", "mirror", "transmission"
    ):
        mat = scene.materials[tokens[1]]
        scene = eqx.tree_at(lambda s: s.materials[tokens[1]], scene,
                            _with_term(mat, tokens[2]))
    return scene


def _with_term(mat, term: str):
    """``mat`` (a :class:`jaxgfx.scene.Material`) with ``term`` added to its static ``terms``."""
    return dataclasses.replace(mat, terms=mat.terms | {term})


def float_paths(scene: eqx.Module) -> list[str]:
    """Every float leaf's key path (for tests: "differentiable with respect to every float leaf")."""
    out = []
    for f in ("render", "camera", "environment"):
        node = getattr(scene, f)
        for k in node.__dataclass_fields__:
            v = getattr(node, k)
            if isinstance(v, jnp.ndarray) and jnp.issubdtype(v.dtype, jnp.floating):
                out.append(f"{f}.{k}")
    for i, lt in enumerate(scene.lights):
        for k in lt.__dataclass_fields__:
            if isinstance(getattr(lt, k), jnp.ndarray):
                out.append(f"lights[{i}].{k}")
    for name, m in scene.materials.items():
        for k in m.__dataclass_fields__:
            if isinstance(getattr(m, k), jnp.ndarray):
                out.append(f"materials.{name}.{k}")
    for i, o in enumerate(scene.objects):
        for k in o.__dataclass_fields__:
            v = getattr(o, k)
            if isinstance(v, jnp.ndarray) and jnp.issubdtype(v.dtype, jnp.floating):
                out.append(f"objects[{i}].{k}")
    return out
