"""Implicit-surface primitives (approximate signed distances) and smooth Boolean operators.

Every function takes the coordinates as three separate arrays ``x, y, z`` of one shape (mm)
and returns an array of that shape: negative inside, positive outside, zero on the surface,
with gradient norm close to 1 near the surface (so that ``{0 < f <= t}`` is a shell of
thickness about ``t``).

Smooth Boolean operators (polynomial smooth minimum, blend radius ``k`` mm)::

    h = clip(1/2 + (b - a) / (2k), 0, 1)
    smin(a, b, k) = b (1 - h) + a h - k h (1 - h)      (union)
    smax(a, b, k) = -smin(-a, -b, k)                    (intersection; difference = smax(a, -b))

Shapes:
    x, y, z: (...) float arrays of one shape; every result has that shape.
"""

from __future__ import annotations

import numpy as np


def smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Smooth union ``~min(a, b)``; equals ``min(a, b)`` where ``|a - b| >= k``."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def smax(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Smooth intersection ``~max(a, b)``; equals ``max(a, b)`` where ``|a - b| >= k``."""
    return -smin(-a, -b, k)


def smoothstep(u: np.ndarray) -> np.ndarray:
    """Cubic Hermite ramp: 0 for ``u <= 0``, 1 for ``u >= 1``, ``3u^2 - 2u^3`` between."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def ellipsoid(x, y, z, center, radii) -> np.ndarray:
    """Ellipsoid, approximate distance ``k0 (k0 - 1) / k1``.

    With ``p_i = (x_i - c_i) / r_i``: ``k0 = |p|``, ``k1 = |p / r|``; exact on a sphere and
    first-order exact on the surface of any ellipsoid. Deep inside (``k1 -> 0``) it returns
    ``-min(r)``.
    """
    px = (x - center[0]) / radii[0]
    py = (y - center[1]) / radii[1]
    pz = (z - center[2]) / radii[2]
    k0 = np.sqrt(px * px + py * py + pz * pz)
    k1 = np.sqrt((px / radii[0]) ** 2 + (py / radii[1]) ** 2 + (pz / radii[2]) ** 2)
    safe = k1 > 1e-6
    return np.where(safe, k0 * (k0 - 1.0) / np.where(safe, k1, 1.0), -float(min(radii)))


def ellipse_xy(x, y, center, radii) -> np.ndarray:
    """Infinite elliptic cylinder along ``z`` (same approximate distance as :func:`ellipsoid`)."""
    px = (x - center[0]) / radii[0]
    py = (y - center[1]) / radii[1]
    k0 = np.sqrt(px * px + py * py)
    k1 = np.sqrt((px / radii[0]) ** 2 + (py / radii[1]) ** 2)
    safe = k1 > 1e-6
    return np.where(safe, k0 * (k0 - 1.0) / np.where(safe, k1, 1.0), -float(min(radii)))


def cylinder_z(x, y, center_xy, radius: float) -> np.ndarray:
    """Infinite circular cylinder along ``z`` (exact distance)."""
    return np.sqrt((x - center_xy[0]) ** 2 + (y - center_xy[1]) ** 2) - radius


def sphere(x, y, z, center, radius: float) -> np.ndarray:
    """Sphere (exact distance)."""
    return np.sqrt((x - center[0]) ** 2 + (y - center[1]) ** 2 + (z - center[2]) ** 2) - radius
