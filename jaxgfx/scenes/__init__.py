"""Built-in scenes, loadable by name: ``jaxgfx.load_scene("seed-sphere")`` or
``jaxgfx render cornell``. Each is a TOML file in this folder.

This package is the index of those files and nothing more: it depends on no other part of
jaxgfx, and the loader (:mod:`jaxgfx.scene`) looks names up here."""

from __future__ import annotations

from pathlib import Path

__all__ = ["names", "path"]

_DIR = Path(__file__).parent


def names() -> list[str]:
    """Names of the built-in scenes."""
    return sorted(p.stem for p in _DIR.glob("*.toml"))


def path(name: str) -> Path:
    """The file of a built-in scene."""
    p = _DIR / f"{name}.toml"
    if not p.is_file():
        raise ValueError(f"unknown built-in scene {name!r}; available: {', '.join(names())}")
    return p

