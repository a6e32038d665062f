"""Functional-map estimation from descriptor coefficients (paper Sec. 2.1.1, Eqs. 4–6).

Direction (project contract): a functional map ``C`` has shape ``(k_dst, k_src)`` and sends the
spectral coefficients of a function on the *source* to those of its image on the *destination*.
For template -> subject, ``C = C_{T->S}`` of shape ``(k_S, k_T)`` with

    B ≈ C A,   A = Phi_T^T M_T F_T  (k_T, q),   B = Phi_S^T M_S F_S  (k_S, q),

where ``F_T`` / ``F_S`` are ``q`` corresponding descriptor channels on each shape.

Eigenvector sign / order ambiguity: each eigenvector is defined up to sign, and eigenvectors of
(nearly) repeated eigenvalues up to a rotation of their eigenspace. Neither is fixed here on
purpose: the descriptor fit ``C A ≈ B`` absorbs a sign flip of ``phi_j`` as a sign of ``C``'s
column ``j`` and a rotation inside an eigenspace as an orthogonal block of ``C``; both are
orthogonal, so the Procrustes / Stiefel solutions represent them exactly.

Eq. (6) as printed, ``||CA − B||² + α tr(Cᵀ Λ^X C)`` over ``S(k, k)``, needs two remarks:

* dimensions: ``Cᵀ Λ C`` is ``(k_src, k_src)`` only if ``Λ`` is ``(k_dst, k_dst)``, i.e. the
  *destination* eigenvalues. That is also the maths: ``τ_F(φ_i)`` has coefficients ``C e_i`` on
  the destination and Dirichlet energy ``e_iᵀ Cᵀ Λ_dst C e_i``; summing over ``i`` gives
  ``tr(Cᵀ Λ_dst C)``. The paper's ``Λ^X`` (source) only type-checks because it takes ``k×k``.
* on the square orthogonal group ``tr(Cᵀ Λ C) = tr(Λ C Cᵀ) = tr(Λ)`` is *constant*, and
  ``||CA − B||² = ||A||² + ||B||² − 2 tr(Cᵀ B Aᵀ)``, so Eq. (6) on ``S(k, k)`` has exactly the
  Procrustes minimiser of Eq. (5). The Dirichlet term acts only on a rectangular Stiefel manifold
  ``St(k_dst, k_src) = {C : CᵀC = I_{k_src}}`` with ``k_dst > k_src`` (it then chooses the
  smoothest ``k_src``-dimensional destination subspace). :func:`stiefel_fmap` therefore also offers
  the Laplacian-commutativity energy ``β ||C Λ_src − Λ_dst C||²`` (Ovsjanikov et al. 2012), which
  is not constant on the orthogonal group and encodes the same isometry prior.

Eigenvalues enter regularisers normalised, ``Λ̃ = Λ / λ_ref`` with ``λ_ref`` the largest of the
used eigenvalues of both shapes, so ``α``, ``β`` are dimensionless (eigenvalues are in 1/mm²).
"""

from __future__ import annotations

import numpy as np

from kneefm.correspondence.validation import check_descriptors, check_spectrum
from kneefm.errors import KneeFMError
from kneefm.geometry.shape import Shape
from kneefm.linalg import thin_svd


def standardise_descriptors(F: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """Centre each channel to area-weighted mean 0 and scale it to area-weighted RMS 1.

    Raw descriptors such as HKS are dominated by their mean (the ``φ_0`` coefficient); then
    ``B Aᵀ`` is numerically rank one and the remaining ``k − 1`` directions of the Procrustes
    solution are set by round-off. Centring removes that part (``C``'s ``φ_0`` entry is fixed by
    the other channels anyway) and equalises the channels' weights. Constant channels become 0.

    Shapes:
        F: (n, q), mass: (n,) -> (n, q).
    """
    w = mass / mass.sum()
    Fc = F - w @ F
    rms = np.sqrt(w @ (Fc * Fc))
    peak = np.maximum(F.max(axis=0), -F.min(axis=0))                    # max |F| per channel
    constant = rms <= 1e-12 * np.maximum(peak, 1e-300)
    Fc /= np.where(constant, 1.0, rms)[None, :]                         # in place: (n, q) passes only
    Fc[:, constant] = 0.0
    return Fc


def descriptor_coefficients(shape: Shape, F: np.ndarray, k: int, standardise: bool = False) -> np.ndarray:
    """Spectral coefficients of descriptor channels, ``Phi[:, :k]ᵀ M F`` (optionally of the
    :func:`standardise_descriptors` channels).

    Shapes:
        F: (n, q) per-vertex descriptors of ``shape`` -> (k, q).
    """
    check_spectrum(shape, k)
    F = check_descriptors(F, shape)
    if standardise:
        F = standardise_descriptors(F, shape.vertex_areas)
    return shape.evecs[:, :k].T @ (shape.vertex_areas[:, None] * F)


def _check_pair(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    if A.ndim != 2 or B.ndim != 2 or A.shape[1] != B.shape[1]:
        raise KneeFMError(f"descriptor coefficients must be A (k_src, q) and B (k_dst, q) with the same q; "
                          f"got A {A.shape}, B {B.shape}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise KneeFMError("descriptor coefficients contain NaN or inf")
    return A, B


def nearest_orthogonal(K: np.ndarray) -> np.ndarray:
    """Closest matrix with orthonormal columns (or rows, if wide) to ``K`` in Frobenius norm.

    ``K = U S Vᵀ`` (thin SVD) -> ``U Vᵀ`` (the polar factor).

    Shapes:
        K: (m, p) -> (m, p).
    """
    U, _, Vt = thin_svd(K)
    return U @ Vt


def procrustes_fmap(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Orthogonal Procrustes functional map, Eq. (5): ``argmin_{CᵀC=I} ||C A − B||_F``.

    ``||CA − B||² = const − 2 tr(Cᵀ B Aᵀ)``, maximised by ``C = U Vᵀ`` with ``B Aᵀ = U S Vᵀ``.
    Direction: source -> destination (``B ≈ C A``). Needs ``q >= max(k_src, k_dst)`` for a unique
    solution (the paper's ``k <= q``), otherwise the null space of ``B Aᵀ`` is arbitrary.

    Shapes:
        A: (k_src, q) source coefficients, B: (k_dst, q) destination coefficients
        -> C: (k_dst, k_src), orthonormal columns when k_dst >= k_src.
    """
    A, B = _check_pair(A, B)
    q = A.shape[1]
    if q < max(A.shape[0], B.shape[0]):
        raise KneeFMError(f"only q={q} descriptor channels for a ({B.shape[0]}, {A.shape[0]}) functional map: "
                          "the Procrustes problem is underdetermined (need k <= q); use more descriptor "
                          "channels or a smaller k")
    return nearest_orthogonal(B @ A.T)


def _normalised_evals(evals_src, evals_dst, k_src: int, k_dst: int) -> tuple[np.ndarray, np.ndarray]:
    ls = np.asarray(evals_src, dtype=np.float64)
    ld = np.asarray(evals_dst, dtype=np.float64)
    if ls.shape[0] < k_src or ld.shape[0] < k_dst:
        raise KneeFMError(f"need {k_src} source and {k_dst} destination eigenvalues, got "
                          f"{ls.shape[0]} and {ld.shape[0]}")
    ls, ld = ls[:k_src], ld[:k_dst]
    ref = max(float(np.max(np.abs(ls))), float(np.max(np.abs(ld))), 1e-300)
    return ls / ref, ld / ref


def least_squares_fmap(A: np.ndarray, B: np.ndarray, evals_src=None, evals_dst=None,
                       commutativity: float = 0.0) -> np.ndarray:
    """Unconstrained functional map, Eq. (4), optionally with Laplacian commutativity.

    ``argmin_C ||C A − B||² + μ ||C Λ̃_src − Λ̃_dst C||²``. Because both ``Λ`` are diagonal the
    penalty is ``μ Σ_rj (λ̃_src,j − λ̃_dst,r)² C_rj²``, so each row ``r`` of ``C`` solves its own
    normal equations ``c_r (A Aᵀ + μ D_r) = b_r Aᵀ`` with ``D_r = diag((λ̃_src − λ̃_dst,r)²)``.
    Direction: source -> destination (``B ≈ C A``).

    Shapes:
        A: (k_src, q), B: (k_dst, q), evals_src: (>= k_src,), evals_dst: (>= k_dst,)
        -> C: (k_dst, k_src).
    """
    A, B = _check_pair(A, B)
    k_src, k_dst = A.shape[0], B.shape[0]
    if commutativity < 0:
        raise KneeFMError(f"commutativity weight must be >= 0, got {commutativity}")
    if commutativity == 0 and A.shape[1] < k_src:
        raise KneeFMError(f"only q={A.shape[1]} descriptor channels for k_src={k_src}: the least-squares "
                          "functional map is underdetermined (need k <= q, or a commutativity term)")
    gram = A @ A.T                                             # (k_src, k_src)
    rhs = B @ A.T                                              # (k_dst, k_src)
    if commutativity == 0:
        return np.linalg.solve(gram, rhs.T).T
    if evals_src is None or evals_dst is None:
        raise KneeFMError("the commutativity term needs evals_src and evals_dst")
    ls, ld = _normalised_evals(evals_src, evals_dst, k_src, k_dst)
    D = (ls[None, :] - ld[:, None]) ** 2                      # (k_dst, k_src)
    systems = gram[None] + commutativity * np.einsum("rj,jl->rjl", D, np.eye(k_src))  # (k_dst, k_src, k_src)
    return np.linalg.solve(systems, rhs[:, :, None])[:, :, 0]


class FmapEnergy:
    """``E(C) = ||CA − B||² + α tr(Cᵀ Λ̃_dst C) + β ||C Λ̃_src − Λ̃_dst C||²`` and its gradient.

    Euclidean gradient: ``2 (CA − B) Aᵀ + 2 α Λ̃_dst C + 2 β (R Λ̃_src − Λ̃_dst R)`` with
    ``R = C Λ̃_src − Λ̃_dst C``. Direction: source -> destination.

    Shapes:
        A: (k_src, q), B: (k_dst, q); C: (k_dst, k_src).
    """

    def __init__(self, A, B, evals_src, evals_dst, alpha: float = 0.0, beta: float = 0.0):
        self.A, self.B = _check_pair(A, B)
        self.ls, self.ld = _normalised_evals(evals_src, evals_dst, self.A.shape[0], self.B.shape[0])
        self.alpha, self.beta = float(alpha), float(beta)
        self._AAt = self.A @ self.A.T
        self._BAt = self.B @ self.A.T
        self._BB = float(np.sum(self.B ** 2))

    def value(self, C: np.ndarray) -> float:
        data = float(np.sum((C @ self._AAt) * C) - 2.0 * np.sum(C * self._BAt) + self._BB)
        R = C * self.ls[None, :] - self.ld[:, None] * C
        return data + self.alpha * float(np.sum(self.ld[:, None] * C * C)) + self.beta * float(np.sum(R * R))

    def gradient(self, C: np.ndarray) -> np.ndarray:
        R = C * self.ls[None, :] - self.ld[:, None] * C
        return (2.0 * (C @ self._AAt - self._BAt) + 2.0 * self.alpha * self.ld[:, None] * C
                + 2.0 * self.beta * (R * self.ls[None, :] - self.ld[:, None] * R))


def stiefel_project_tangent(C: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Project ``G`` on the tangent space of ``St(n, p)`` at ``C``: ``G − C sym(Cᵀ G)``.

    With the embedded (Euclidean) metric this maps the Euclidean gradient to the Riemannian one.

    Shapes:
        C, G: (n, p) with n >= p -> (n, p).
    """
    CtG = C.T @ G
    return G - C @ (0.5 * (CtG + CtG.T))


def stiefel_fmap(A: np.ndarray, B: np.ndarray, evals_src, evals_dst, alpha: float = 0.0,
                 beta: float = 0.0, C0: np.ndarray | None = None, max_iter: int = 200,
                 grad_tol: float = 1e-6, f_tol: float = 1e-7, return_info: bool = False):
    """Eq. (6) on the Stiefel manifold: ``min_{CᵀC = I} ||CA − B||² + α tr(Cᵀ Λ̃_dst C) + β ||C Λ̃_src − Λ̃_dst C||²``.

    Direction: source -> destination, ``B ≈ C A``. ``C`` lies on ``St(k_dst, k_src)``
    (``k_dst >= k_src``; the square case is the orthogonal group). See the module docstring for
    why the Dirichlet term uses the *destination* eigenvalues and is inert when ``k_dst == k_src``
    (then only ``β`` changes the answer, and ``α = β = 0`` returns the Procrustes solution).

    Solver: Riemannian gradient descent with the embedded metric, polar retraction
    ``R_C(ξ) = polar(C + ξ)`` and Armijo backtracking started from a Barzilai–Borwein step.
    It is written here rather than taken from pymanopt/geoopt because the problem is tiny
    (35×35) with a closed-form gradient: one iteration is a few 35×35 products and one SVD, so a
    dependency-free solver converges in milliseconds, while the libraries' autodiff and problem
    set-up cost more than the solve. Armijo descent with a retraction converges to critical
    points (Absil, Mahony & Sepulchre 2008, Thm 4.3.1). Stops at ``||grad|| <= grad_tol·||grad_0||``,
    when an iteration lowers the energy by less than ``f_tol · E(C0)`` (smooth descriptors leave
    directions of ``C`` that only the tiny regulariser curvature constrains: the energy is then
    flat there and descent crawls without changing the map), or after ``max_iter`` iterations.
    Started from ``C0`` (default: the Procrustes solution, the ``α = β = 0`` minimiser).

    Shapes:
        A: (k_src, q), B: (k_dst, q), evals_src: (>= k_src,), evals_dst: (>= k_dst,),
        C0: (k_dst, k_src) -> C: (k_dst, k_src). With ``return_info`` also a dict
        (``iterations``, ``energy``, ``grad_norm``).
    """
    A, B = _check_pair(A, B)
    k_src, k_dst = A.shape[0], B.shape[0]
    if k_dst < k_src:
        raise KneeFMError(f"Stiefel functional map needs k_dst >= k_src (orthonormal columns), got "
                          f"k_dst={k_dst} < k_src={k_src}")
    energy = FmapEnergy(A, B, evals_src, evals_dst, alpha, beta)
    C = procrustes_fmap(A, B) if C0 is None else nearest_orthogonal(np.asarray(C0, dtype=np.float64))
    if C.shape != (k_dst, k_src):
        raise KneeFMError(f"C0 must have shape ({k_dst}, {k_src}), got {C.shape}")
    f = energy.value(C)
    f_scale = max(abs(f), 1e-300)
    g = stiefel_project_tangent(C, energy.gradient(C))
    g0 = max(float(np.linalg.norm(g)), 1e-300)
    step = 1.0 / max(2.0 * (np.linalg.norm(energy._AAt, 2) + abs(energy.alpha) + 4 * abs(energy.beta)), 1e-12)
    it = 0
    for it in range(1, max_iter + 1):
        gn2 = float(np.sum(g * g))
        if np.sqrt(gn2) <= grad_tol * g0 or gn2 == 0.0:
            it -= 1
            break
        t = step
        for _ in range(40):                                    # Armijo backtracking
            C_new = nearest_orthogonal(C - t * g)
            f_new = energy.value(C_new)
            if f_new <= f - 1e-4 * t * gn2:
                break
            t *= 0.5
        else:
            break                                              # no decrease possible: stationary to precision
        g_new = stiefel_project_tangent(C_new, energy.gradient(C_new))
        s, y = C_new - C, g_new - g
        sy = float(np.sum(s * y))
        step = float(np.sum(s * s)) / sy if sy > 1e-300 else 2.0 * t   # Barzilai–Borwein (BB1)
        decrease = f - f_new
        C, f, g = C_new, f_new, g_new
        if decrease <= f_tol * f_scale:
            break
    if return_info:
        return C, {"iterations": it, "energy": f, "grad_norm": float(np.linalg.norm(g))}
    return C
