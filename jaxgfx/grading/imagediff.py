"""Image-diff pictures for feedback: reference | submission | difference, side by side."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["diff_panel", "write_diff"]

_EMPTY = np.array([0.15, 0.2, 0.45])  # non-finite pixels (empty depth, NaN): dark blue
_NAN = np.array([1.0, 0.0, 1.0])  # NaN in the submission: magenta


def _to_rgb(a: np.ndarray, lo: float, hi: float, *, linear: bool) -> np.ndarray:
    a = np.asarray(a, np.float64)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=-1)
    if a.shape[-1] == 1:
        a = np.repeat(a, 3, axis=-1)
    a = a[..., :3]
    bad_nan = np.isnan(a).any(axis=-1)
    bad = ~np.isfinite(a).all(axis=-1)
    x = np.where(np.isfinite(a), a, lo)
    if linear:  # colour images: linear radiance, shown sRGB-encoded like jaxgfx render
        x = np.clip(x, 0.0, 1.0)
        x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    else:  # depth and other scalar maps: stretched to the common range
        x = np.clip((x - lo) / (hi - lo if hi > lo else 1.0), 0.0, 1.0)
    x[bad] = _EMPTY
    x[bad_nan] = _NAN
    return x


def diff_panel(expected: np.ndarray, got: np.ndarray) -> np.ndarray:
    """An (H', W', 3) uint8 picture: reference, submission and |difference| (scaled to its max)."""
    e = np.asarray(expected, np.float64)
    g = np.asarray(got, np.float64)
    if e.shape != g.shape or e.ndim not in (2, 3):
        raise ValueError(f"diff_panel needs two images of the same (H, W[, C]) shape, got {e.shape} and {g.shape}")
    colour = e.ndim == 3 and e.shape[-1] in (3, 4)
    fin = np.concatenate([e[np.isfinite(e)], g[np.isfinite(g)]])
    lo, hi = (float(fin.min()), float(fin.max())) if fin.size else (0.0, 1.0)
    d = np.abs(np.where(np.isfinite(e) & np.isfinite(g), g - e, np.nan))
    dmax = float(np.nanmax(d)) if np.isfinite(d).any() else 0.0
    dn = d / dmax if dmax > 0 else np.zeros_like(d)
    if dn.ndim == 3:
        dn = dn.max(axis=-1)
    mismatch_inf = np.isfinite(e) != np.isfinite(g)
    if mismatch_inf.ndim == 3:
        mismatch_inf = mismatch_inf.any(axis=-1)
    dn = np.where(mismatch_inf, 1.0, dn)
    heat = np.stack([np.clip(2 * dn, 0, 1), np.clip(2 * dn - 1, 0, 1), np.zeros_like(dn)], axis=-1)
    heat = np.where(np.isnan(heat), 1.0, heat)
    panels = [_to_rgb(e, lo, hi, linear=colour), _to_rgb(g, lo, hi, linear=colour), heat]
    h, w = panels[0].shape[:2]
    zoom = max(1, int(np.ceil(128 / max(1, min(h, w)))))
    zoom = min(zoom, max(1, 512 // max(h, w)))
    panels = [np.kron(p, np.ones((zoom, zoom, 1))) for p in panels]
    sep = np.ones((h * zoom, 4, 3))
    out = np.concatenate([panels[0], sep, panels[1], sep, panels[2]], axis=1)
    return (np.clip(out, 0, 1) * 255 + 0.5).astype(np.uint8)


def write_diff(path: str | Path, expected: np.ndarray, got: np.ndarray, *, title: str = "") -> Path:
    """Write :func:`diff_panel` as a PNG (parent folders are created)."""
    from skimage import io

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    io.imsave(str(p), diff_panel(expected, got), check_contrast=False)
    return p
