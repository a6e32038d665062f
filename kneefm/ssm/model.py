"""The statistical shape model object: ``X = mean + P b``.

A model covers a stack of structures (vertex-row slices into one point cloud). The modes ``P``
(3n x c) satisfy ``P^T Omega P = I`` for the coordinate weights ``omega`` (3n,) of the model
(all ones for a PDM: ``P`` orthonormal; see :mod:`kneefm.ssm.multi_structure` for SOMOS /
independent models). ``eigenvalues[k]`` is the variance of coefficient ``b_k`` over the training
shapes. Flattened shapes are ``points.reshape(-1)``: per vertex x, y, z.

Projection (Eq. 11 read with the orthonormal G-SVD basis): ``b = P^T Omega (Y - mean)``.

Shapes:
    mean (3n,), modes (3n, c), eigenvalues (c,), omega (3n,);
    instance: b (c',) or (k, c') with c' <= c -> (n, 3) or (k, n, 3);
    project: Y (n, 3) or (k, n, 3) -> b (c,) or (k, c).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kneefm.cache import atomic_save_npz
from kneefm.errors import KneeFMError


@dataclass
class ShapeModel:
    mean: np.ndarray
    modes: np.ndarray
    eigenvalues: np.ndarray
    slices: dict[str, slice]
    omega: np.ndarray | None = None
    faces: dict[str, np.ndarray] = field(default_factory=dict)
    total_variance: float | None = None
    name: str = "pdm"
    method: str = "pca"

    def __post_init__(self):
        self.mean = np.asarray(self.mean, dtype=np.float64).reshape(-1)
        self.modes = np.asarray(self.modes, dtype=np.float64)
        self.eigenvalues = np.asarray(self.eigenvalues, dtype=np.float64).reshape(-1)
        d = self.mean.shape[0]
        if d % 3:
            raise KneeFMError(f"model mean length {d} is not a multiple of 3")
        if self.modes.ndim != 2 or self.modes.shape[0] != d:
            raise KneeFMError(f"modes must be ({d}, c), got {self.modes.shape}")
        if self.eigenvalues.shape[0] != self.modes.shape[1]:
            raise KneeFMError(f"{self.eigenvalues.shape[0]} eigenvalues for {self.modes.shape[1]} modes")
        if (self.eigenvalues < 0).any():
            raise KneeFMError("eigenvalues must be non-negative")
        self.omega = np.ones(d) if self.omega is None else np.asarray(self.omega, dtype=np.float64).reshape(-1)
        if self.omega.shape[0] != d or (self.omega < 0).any():
            raise KneeFMError(f"omega must be ({d},) non-negative weights")
        rows = sorted((s.start, s.stop) for s in self.slices.values())
        if rows and (rows[0][0] != 0 or rows[-1][1] != d // 3 or any(a[1] != b[0] for a, b in zip(rows, rows[1:]))):
            raise KneeFMError(f"structure slices {self.slices} must tile the {d // 3} model vertices")
        if self.total_variance is None:
            self.total_variance = float(self.eigenvalues.sum())

    # ------------------------------------------------------------------ sizes and indices
    @property
    def n_points(self) -> int:
        return self.mean.shape[0] // 3

    @property
    def n_modes(self) -> int:
        return self.modes.shape[1]

    @property
    def structures(self) -> tuple[str, ...]:
        return tuple(self.slices)

    @property
    def explained_variance_ratio(self) -> np.ndarray:
        """(c,) eigenvalue / total variance of the training data."""
        return self.eigenvalues / self.total_variance if self.total_variance else np.zeros(self.n_modes)

    def vertex_rows(self, structures=None) -> np.ndarray:
        """Vertex indices of the given structures (None: all), in model order."""
        if structures is None:
            return np.arange(self.n_points)
        if isinstance(structures, str):
            structures = [structures]
        missing = [s for s in structures if s not in self.slices]
        if missing:
            raise KneeFMError(f"structure(s) {missing} not in this model (has {self.structures})")
        order = [s for s in self.slices if s in set(structures)]
        return np.concatenate([np.arange(self.slices[s].start, self.slices[s].stop) for s in order])

    def coordinate_index(self, structures=None) -> np.ndarray:
        """Flat coordinate indices (3 per vertex) of the given structures."""
        rows = self.vertex_rows(structures)
        return (3 * rows[:, None] + np.arange(3)).reshape(-1)

    def split(self, points: np.ndarray) -> dict[str, np.ndarray]:
        """Cut a full (..., n, 3) point array into {structure: (..., n_S, 3)}."""
        return {s: points[..., sl, :] for s, sl in self.slices.items()}

    # ------------------------------------------------------------------ model maths
    def instance(self, b: np.ndarray) -> np.ndarray:
        """``mean + P[:, :c'] b``; ``b`` (c',) or (k, c') with c' <= c -> (n, 3) or (k, n, 3)."""
        b = np.asarray(b, dtype=np.float64)
        c = b.shape[-1]
        if c > self.n_modes:
            raise KneeFMError(f"{c} coefficients for a model with {self.n_modes} modes")
        flat = self.mean + b @ self.modes[:, :c].T
        return flat.reshape(*b.shape[:-1], self.n_points, 3)

    def project(self, points: np.ndarray) -> np.ndarray:
        """``b = P^T Omega (Y - mean)`` for complete shapes (n, 3) or (k, n, 3) in the model frame."""
        y = np.asarray(points, dtype=np.float64)
        if y.shape[-2:] != (self.n_points, 3):
            raise KneeFMError(f"shape to project must be (..., {self.n_points}, 3), got {y.shape}")
        flat = y.reshape(*y.shape[:-2], -1) - self.mean
        return (flat * self.omega) @ self.modes

    def sample_coefficients(self, n: int, rng: np.random.Generator | int | None = None,
                            distribution: str = "uniform", bound: float = 3.0) -> np.ndarray:
        """Random coefficients: ``U(-bound sqrt(lambda), +bound sqrt(lambda))`` (the paper) or
        ``N(0, lambda)`` (Gaussian, truncated at ``bound`` std when bound is finite).

        Shapes: -> (n, c).
        """
        rng = np.random.default_rng(rng)
        sd = np.sqrt(self.eigenvalues)
        if distribution == "uniform":
            return rng.uniform(-bound, bound, size=(n, self.n_modes)) * sd
        if distribution == "gaussian":
            z = rng.standard_normal((n, self.n_modes))
            if np.isfinite(bound):
                bad = np.abs(z) > bound
                while bad.any():
                    z[bad] = rng.standard_normal(int(bad.sum()))
                    bad = np.abs(z) > bound
            return z * sd
        raise KneeFMError(f"distribution must be 'uniform' or 'gaussian', got {distribution!r}")

    def sample(self, n: int, rng: np.random.Generator | int | None = None, distribution: str = "uniform",
               bound: float = 3.0) -> np.ndarray:
        """``n`` random instances (n, n_points, 3); see :meth:`sample_coefficients`."""
        return self.instance(self.sample_coefficients(n, rng, distribution, bound))

    def truncate(self, c: int) -> "ShapeModel":
        """The same model with its first ``c`` modes."""
        if not 1 <= c <= self.n_modes:
            raise KneeFMError(f"cannot truncate a {self.n_modes}-mode model to {c} modes")
        return ShapeModel(self.mean, self.modes[:, :c].copy(), self.eigenvalues[:c].copy(), dict(self.slices),
                          self.omega, dict(self.faces), self.total_variance, self.name, self.method)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Atomic ``.npz`` with every field (structure slices as names / starts / stops)."""
        names = list(self.slices)
        arrays = dict(mean=self.mean, modes=self.modes, eigenvalues=self.eigenvalues, omega=self.omega,
                      total_variance=np.array(self.total_variance), name=np.array(self.name),
                      method=np.array(self.method), structure_names=np.array(names, dtype=str),
                      structure_starts=np.array([self.slices[s].start for s in names], dtype=np.int64),
                      structure_stops=np.array([self.slices[s].stop for s in names], dtype=np.int64))
        for s, f in self.faces.items():
            arrays[f"faces_{s}"] = np.asarray(f, dtype=np.int64)
        return atomic_save_npz(path, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ShapeModel":
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                a = {k: data[k] for k in data.files}
        except Exception as exc:  # noqa: BLE001
            raise KneeFMError(f"cannot read shape model ({exc})", path=str(path)) from exc
        need = ("mean", "modes", "eigenvalues", "structure_names", "structure_starts", "structure_stops")
        missing = [k for k in need if k not in a]
        if missing:
            raise KneeFMError(f"not a shape model file: missing {missing}", path=str(path))
        slices = {str(n): slice(int(b), int(e)) for n, b, e in
                  zip(a["structure_names"], a["structure_starts"], a["structure_stops"])}
        faces = {k[len("faces_"):]: v for k, v in a.items() if k.startswith("faces_")}
        return cls(a["mean"], a["modes"], a["eigenvalues"], slices, a.get("omega"), faces,
                   float(a["total_variance"]) if "total_variance" in a else None,
                   str(a.get("name", "pdm")), str(a.get("method", "pca")))
