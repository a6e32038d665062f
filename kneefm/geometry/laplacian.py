"""Cotangent Laplace–Beltrami operator, lumped mass, and its smallest eigenpairs.

Discretisation (linear FEM, Reuter et al. 2009; the paper's Section 2.1):

    W_ij = -(cot a_ij + cot b_ij) / 2      for an edge ij with opposite angles a_ij, b_ij
    W_ii = -sum_j W_ij                      (rows sum to zero; W is symmetric PSD)
    M    = diag(m_i),  m_i = (1/3) * sum of the areas of the triangles at vertex i

The generalised eigenproblem ``W phi = lambda M phi`` has ``lambda_0 = 0 <= lambda_1 <= ...``
(units 1/mm^2 for meshes in mm) and eigenvectors normalised so that ``Phi.T @ M @ Phi = I``.
On a boundary-free mesh this is the Laplacian with natural (Neumann) conditions.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from kneefm.errors import KneeFMError
from kneefm.geometry.mesh_ops import face_normals_and_areas


def cotangent_laplacian(verts: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """Symmetric positive semi-definite cotangent stiffness matrix ``W``.

    Shapes:
        verts: (n, 3), faces: (f, 3) -> W: (n, n) csr, rows summing to 0.
    """
    n = verts.shape[0]
    rows, cols, vals = [], [], []
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        # angle at corner c is opposite the edge (a, b)
        u = verts[faces[:, a]] - verts[faces[:, c]]
        v = verts[faces[:, b]] - verts[faces[:, c]]
        cross = np.linalg.norm(np.cross(u, v), axis=1)
        cot = np.einsum("ij,ij->i", u, v) / np.maximum(cross, 1e-12)
        rows.append(faces[:, a])
        cols.append(faces[:, b])
        vals.append(-0.5 * cot)
    rows = np.concatenate(rows)
    cols = np.concatenate(cols)
    vals = np.concatenate(vals)
    off = sp.coo_matrix((vals, (rows, cols)), shape=(n, n))
    off = off + off.T
    diag = -np.asarray(off.sum(axis=1)).ravel()
    return (off + sp.diags(diag)).tocsr()


def lumped_mass(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Barycentric lumped mass ``m_i = sum_{t ∋ i} area(t) / 3``; shape (n,), sums to the area."""
    _, areas = face_normals_and_areas(verts, faces)
    mass = np.zeros(verts.shape[0])
    for c in range(3):
        np.add.at(mass, faces[:, c], areas / 3.0)
    return mass


def shift_invert_operator(matrix: sp.spmatrix) -> spla.LinearOperator:
    """``x -> matrix^{-1} x`` for a sparse symmetric positive definite ``matrix`` (n, n).

    One sparse LU (SuperLU) in symmetric mode: a minimum-degree ordering of ``A + A.T`` and
    diagonal pivots (no pivoting is needed for an SPD matrix), about half the fill of the
    default column ordering that ``eigsh(sigma=...)`` factorises with, so both the
    factorisation and each of the ~100 solves of a Lanczos run are faster.
    """
    lu = spla.splu(sp.csc_matrix(matrix), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    n = matrix.shape[0]
    return spla.LinearOperator((n, n), matvec=lu.solve, matmat=lu.solve, dtype=np.float64)


def eigenpairs(stiffness: sp.spmatrix, mass: np.ndarray, k: int = 35,
               sigma: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` smallest eigenpairs of ``W phi = lambda M phi`` by shift-invert Lanczos.

    With ``M = diag(mass)`` the problem is solved in its symmetric standard form
    ``S y = lambda y``, ``S = M^{-1/2} W M^{-1/2}``, ``phi = M^{-1/2} y`` (orthonormal ``y`` give
    M-orthonormal ``phi``): ARPACK's shift-invert mode on ``(S - sigma I)^{-1}``
    (:func:`shift_invert_operator`) needs no products with ``M``. The shift ``sigma`` defaults
    to a small negative number (``-1e-3 * mean(diag W / m)``) so that ``S - sigma I`` is positive
    definite even though ``W`` is singular. The Lanczos start vector is a fixed pseudo-random
    one (seed 0): deterministic, and never an eigenvector (the constant vector is one, which
    makes ARPACK restart from its own random vector).

    Shapes:
        stiffness: (n, n), mass: (n,) -> evals (k,) ascending, evecs (n, k) with
        ``evecs.T @ diag(mass) @ evecs = I``. Eigenvector signs are fixed so that the entry of
        largest magnitude of each eigenvector is positive (a deterministic convention; the
        sign is not intrinsic, see ``kneefm.correspondence`` for how it is handled).
    """
    n = stiffness.shape[0]
    if not 1 <= k < n:
        raise KneeFMError(f"k={k} eigenpairs requested for a mesh with {n} vertices; need 1 <= k < n")
    if np.any(mass <= 0):
        raise KneeFMError(f"{int(np.sum(mass <= 0))} vertices have zero lumped mass (isolated or degenerate)")
    if sigma is None:
        sigma = -1e-3 * float(np.mean(stiffness.diagonal() / mass))
    if n <= 600:
        import scipy.linalg as sla
        evals, evecs = sla.eigh(stiffness.toarray(), np.diag(mass), subset_by_index=(0, k - 1))
    else:
        scale = sp.diags(1.0 / np.sqrt(mass))
        standard = (scale @ sp.csr_matrix(stiffness) @ scale).tocsc()
        v0 = np.random.default_rng(0).standard_normal(n)
        evals, y = spla.eigsh(standard, k=k, sigma=sigma, which="LM", v0=v0 / np.linalg.norm(v0),
                              OPinv=shift_invert_operator(standard - sigma * sp.eye(n, format="csc")))
        evecs = y / np.sqrt(mass)[:, None]
    order = np.argsort(evals)
    evals, evecs = evals[order], evecs[:, order]
    evals = np.where(np.abs(evals) < 1e-10 * max(1.0, abs(evals[-1])), 0.0, evals)
    if evals[0] < -1e-8 * max(1.0, abs(evals[-1])):
        warnings.warn(f"negative Laplace–Beltrami eigenvalue {evals[0]:.3g}: the mesh may have flipped or "
                      "degenerate triangles", RuntimeWarning, stacklevel=2)
    # re-normalise against M (eigsh returns M-orthonormal vectors up to round-off)
    norms = np.sqrt(np.einsum("ik,i,ik->k", evecs, mass, evecs))
    evecs = evecs / norms
    idx = np.argmax(np.abs(evecs), axis=0)
    signs = np.sign(evecs[idx, np.arange(evecs.shape[1])])
    evecs = evecs * np.where(signs == 0, 1.0, signs)
    return evals, evecs
