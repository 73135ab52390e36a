"""sRGB (IEC 61966-2-1) transfer functions for 8-bit targets."""

from __future__ import annotations

import numpy as np
from jaxtyping import ArrayLike


def srgb_to_linear(image: ArrayLike) -> np.ndarray:
    """sRGB-encoded values (uint8 0..255, or floats in [0, 1]) to linear radiance (the EOTF)."""
    x = np.asarray(image)
    x = x.astype(np.float64) / 255.0 if np.issubdtype(x.dtype, np.integer) else x.astype(np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(image: ArrayLike) -> np.ndarray:
    """Linear radiance (clipped to [0, 1]) to sRGB-encoded floats in [0, 1] (the inverse EOTF)."""
    x = np.clip(np.asarray(image, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
