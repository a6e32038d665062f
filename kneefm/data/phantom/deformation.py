"""The smooth, invertible map between a phantom subject's world frame and the canonical frame.

World -> canonical (closed form, used to rasterise label maps)::

    b = R^T (x - c - t)                  rigid pose: rotation R, translation t, image centre c
    q = b + d(b)                         d = latent anatomical warp + random RBF displacement

Canonical -> world (used to map points) inverts ``b + d(b) = q`` by the fixed-point
iteration ``b <- q - d(b)``, a contraction because ``||grad d||_2 <= L < 1`` (the sampler
enforces ``L <= 0.45`` over the field of view, so the error shrinks by ``>= 2x`` per step),
then ``x = R b + c + t``.

Latent anatomical warp (all in the pose-free subject frame ``b``, sign such that a positive
factor enlarges the feature in the subject):

* size ``s``:             ``d += b (1/s - 1)``
* condyle width ``w``:    ``d_x -= w b_x (0.6 + 0.4 sig(b_z / 8))``   (femur; tibia at 60 %)
* asymmetry ``a``:        ``d_x += a b_x tanh(b_x / 10)``   (a > 0: medial side larger)
* notch width ``n``:      ``d_x -= n b_x exp(-b_x^2 / 162) sig((b_z - 2) / 3)``
* plateau slope ``δ``:    ``d_z -= tan(δ) b_y sig((1 - b_z) / 5) sig((b_z + 45) / 8)``

Random non-rigid part: ``d += sum_k w_k exp(-|b - c_k|^2 / (2 σ^2))``.

Optional third stage (``plate_variation="realistic"``, :mod:`.plates`): the tibial plate warp
``q = P(b + d(b))``, an in-plane (x, y) warp around the two tibial compartments, closed form in
this direction and inverted by its own contraction fixed point (``||grad (P - id)||_2 <= 0.8``).
``plate_warp`` of shape (0, 8) (the default, and every ``"narrow"`` subject) skips it, so those
subjects map exactly as before. :meth:`displacement` and its Jacobian are ``d`` alone.

Shapes:
    points: (m, 3) float mm, returned as (m, 3) float64.
    rbf_centers, rbf_weights: (K, 3); rotation: (3, 3); translation, center: (3,).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .plates import plate_warp_forward, plate_warp_inverse

LATENT_NAMES = ("size", "condyle_width", "asymmetry", "notch_width", "slope")


def _sigmoid(u):
    return 0.5 * (1.0 + np.tanh(0.5 * u))


@dataclass
class SubjectDeformation:
    """Parameters of one subject's world <-> canonical map (see module docstring)."""

    center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    latent: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0, 0.0]))
    rbf_centers: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    rbf_weights: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    rbf_sigma: float = 22.0
    plate_warp: np.ndarray = field(default_factory=lambda: np.zeros((0, 8)))

    def displacement(self, b: np.ndarray) -> np.ndarray:
        """``d(b)`` (m, 3): latent warp + RBF displacement at pose-free subject points ``b``."""
        b = np.asarray(b)
        bx, by, bz = b[:, 0], b[:, 1], b[:, 2]
        size, width, asym, notch, slope = (float(v) for v in self.latent)
        d = b * (1.0 / size - 1.0)
        dx = -width * bx * (0.6 + 0.4 * _sigmoid(bz / 8.0))
        dx = dx + asym * bx * np.tanh(bx / 10.0)
        dx = dx - notch * bx * np.exp(-bx * bx / 162.0) * _sigmoid((bz - 2.0) / 3.0)
        dz = -np.tan(slope) * by * _sigmoid((1.0 - bz) / 5.0) * _sigmoid((bz + 45.0) / 8.0)
        d[:, 0] += dx
        d[:, 2] += dz
        if len(self.rbf_centers):
            centers = self.rbf_centers.astype(b.dtype)
            # r2[i, k] = |b_i - c_k|^2 = (dx^2 + dy^2) + dz^2, summed left to right: the same float
            # operations as ``(diff * diff).sum(-1)`` on the (m, K, 3) difference (numpy reduces a
            # length-3 axis left to right; checked bit for bit, tests/data/test_phantom_pinned.py),
            # without the slow reduction over a length-3 axis
            r2 = 0.0
            for a in range(3):
                da = b[:, a, None] - centers[None, :, a]
                r2 = da * da if a == 0 else r2 + da * da
            g = np.exp(-r2 / (2.0 * self.rbf_sigma ** 2))
            d = d + g @ self.rbf_weights.astype(b.dtype)
        return d

    def displacement_jacobian(self, b: np.ndarray, h: float = 1e-3) -> np.ndarray:
        """Central-difference Jacobian ``grad d`` (m, 3, 3), ``J[i, r, c] = d d_r / d b_c``."""
        b = np.asarray(b, dtype=np.float64)
        cols = [(self.displacement(b + h * e) - self.displacement(b - h * e)) / (2 * h) for e in np.eye(3)]
        return np.stack(cols, axis=2)

    def max_gradient_norm(self, b: np.ndarray) -> float:
        """``max_i ||grad d(b_i)||_2`` (spectral norm) over sample points ``b (m, 3)``."""
        return float(np.linalg.norm(self.displacement_jacobian(b), ord=2, axis=(1, 2)).max())

    def pose_free(self, x: np.ndarray) -> np.ndarray:
        """World -> pose-free subject frame: ``b = R^T (x - c - t)``."""
        return (np.asarray(x) - (self.center + self.translation)) @ self.rotation

    def world_to_canonical(self, x: np.ndarray) -> np.ndarray:
        """World points (m, 3) -> canonical points (m, 3), closed form."""
        b = self.pose_free(np.asarray(x, dtype=np.float64))
        q = b + self.displacement(b)
        if len(self.plate_warp):
            q = plate_warp_forward(q, self.plate_warp)
        return q

    def canonical_to_world(self, q: np.ndarray, tol: float = 1e-9, max_iter: int = 200) -> np.ndarray:
        """Canonical points (m, 3) -> world points (m, 3) by the fixed point ``b = q - d(b)``
        (after ``P^-1`` by its own fixed point when the subject has a plate warp)."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, 3)
        if len(self.plate_warp):
            q = plate_warp_inverse(q, self.plate_warp)
        b = q.copy()
        for _ in range(max_iter):
            b_new = q - self.displacement(b)
            step = np.abs(b_new - b).max() if len(b) else 0.0
            b = b_new
            if step < tol:
                break
        return b @ self.rotation.T + self.center + self.translation

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Parameters as arrays; ``plate_warp`` only when present (so ``"narrow"`` files are as before)."""
        out = {"center": np.asarray(self.center, float), "rotation": np.asarray(self.rotation, float),
               "translation": np.asarray(self.translation, float), "latent": np.asarray(self.latent, float),
               "rbf_centers": np.asarray(self.rbf_centers, float).reshape(-1, 3),
               "rbf_weights": np.asarray(self.rbf_weights, float).reshape(-1, 3),
               "rbf_sigma": np.float64(self.rbf_sigma)}
        if len(self.plate_warp):
            out["plate_warp"] = np.asarray(self.plate_warp, float).reshape(-1, 8)
        return out

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> "SubjectDeformation":
        return cls(np.asarray(a["center"], float), np.asarray(a["rotation"], float),
                   np.asarray(a["translation"], float), np.asarray(a["latent"], float),
                   np.asarray(a["rbf_centers"], float).reshape(-1, 3),
                   np.asarray(a["rbf_weights"], float).reshape(-1, 3), float(a["rbf_sigma"]),
                   np.asarray(a["plate_warp"], float).reshape(-1, 8) if "plate_warp" in a else np.zeros((0, 8)))


def rotation_from_vector(v: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrix (3, 3) of the rotation vector ``v`` (axis * angle, radians)."""
    v = np.asarray(v, float)
    theta = np.linalg.norm(v)
    if theta < 1e-12:
        return np.eye(3)
    k = v / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K
