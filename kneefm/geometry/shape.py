"""The ``Shape`` record: one structure of one subject as a triangle mesh with its spectrum."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Shape:
    """A surface mesh in world millimetres with its Laplace–Beltrami eigenpairs.

    Shapes:
        verts:        (n, 3) float64, world mm.
        faces:        (f, 3) int64, counter-clockwise seen from outside (outward normals).
        normals:      (n, 3) float64, unit outward vertex normals (area-weighted face normals).
        vertex_areas: (n,) float64, lumped (barycentric) mass ``M = diag(vertex_areas)``.
        evals:        (k,) float64, ascending eigenvalues of ``L phi = lambda M phi`` (1/mm^2).
        evecs:        (n, k) float64, mass-orthonormal: ``evecs.T @ M @ evecs = I``.
        anchor:       (a, 3) float64 or None, world mm: a sample of the subject's bone surfaces (FB
                      and TB, :mod:`kneefm.geometry.knee_anchor`), the same for all its structures;
                      rigid alignments start from the two knees' alignment
                      (:mod:`kneefm.correspondence.knee_frame`). Moves with the scan like ``verts``.
    """

    verts: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    vertex_areas: np.ndarray
    evals: np.ndarray
    evecs: np.ndarray
    subject_id: str = ""
    structure: str = ""
    anchor: np.ndarray | None = None

    @property
    def n_verts(self) -> int:
        return int(self.verts.shape[0])

    @property
    def area(self) -> float:
        """Total surface area (mm^2) = sum of the lumped mass."""
        return float(self.vertex_areas.sum())

    @property
    def k(self) -> int:
        return int(self.evals.shape[0])

    def spectral_coefficients(self, functions: np.ndarray, k: int | None = None) -> np.ndarray:
        """Project per-vertex functions ``(n, d)`` on the basis: ``Phi[:, :k].T @ M @ F`` -> ``(k, d)``."""
        phi = self.evecs if k is None else self.evecs[:, :k]
        return phi.T @ (self.vertex_areas[:, None] * functions)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for ``np.savez`` (see :meth:`from_arrays`)."""
        return {
            "verts": self.verts, "faces": self.faces, "normals": self.normals,
            "vertex_areas": self.vertex_areas, "evals": self.evals, "evecs": self.evecs,
            "subject_id": np.array(self.subject_id), "structure": np.array(self.structure),
            **({} if self.anchor is None else {"anchor": self.anchor}),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> "Shape":
        return cls(
            verts=np.asarray(arrays["verts"], dtype=np.float64),
            faces=np.asarray(arrays["faces"], dtype=np.int64),
            normals=np.asarray(arrays["normals"], dtype=np.float64),
            vertex_areas=np.asarray(arrays["vertex_areas"], dtype=np.float64),
            evals=np.asarray(arrays["evals"], dtype=np.float64),
            evecs=np.asarray(arrays["evecs"], dtype=np.float64),
            subject_id=str(arrays.get("subject_id", "")),
            structure=str(arrays.get("structure", "")),
            anchor=np.asarray(arrays["anchor"], dtype=np.float64) if "anchor" in arrays else None,
        )

    def to_pyg(self):
        """A ``torch_geometric.data.Data`` with ``pos``, ``face`` (3, f), ``edge_index``, normals, spectrum."""
        import torch
        from torch_geometric.data import Data

        from kneefm.geometry.mesh_ops import mesh_edges

        edges = mesh_edges(self.faces)
        edge_index = np.concatenate([edges, edges[:, ::-1]], axis=0).T
        return Data(
            pos=torch.as_tensor(self.verts, dtype=torch.float32),
            face=torch.as_tensor(self.faces.T.copy(), dtype=torch.long),
            edge_index=torch.as_tensor(edge_index.copy(), dtype=torch.long),
            normal=torch.as_tensor(self.normals, dtype=torch.float32),
            mass=torch.as_tensor(self.vertex_areas, dtype=torch.float32),
            evals=torch.as_tensor(self.evals, dtype=torch.float32),
            evecs=torch.as_tensor(self.evecs, dtype=torch.float32),
            num_nodes=self.n_verts,
        )
