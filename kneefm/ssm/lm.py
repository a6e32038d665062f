"""Levenberg–Marquardt for least-squares costs given in normal-equation form.

The caller supplies ``F(x) = ||r(x)||^2`` together with the analytic ``g = J^T r`` and the
Gauss–Newton matrix ``H = J^T J`` (J the Jacobian of r). Each step solves
``(H + mu D) h = -g`` with ``D = diag(max(diag(H), tiny))`` (Marquardt's scaling); the gain ratio
``rho = (F(x) - F(x + h)) / (-(2 h^T g + h^T H h))`` accepts / rejects the step and updates the
damping as in Nielsen (1999): accept -> ``mu *= max(1/3, 1 - (2 rho - 1)^3)``, reject ->
``mu *= nu, nu *= 2``. Stops when ``||g||_inf <= gtol ||g(x0)||_inf`` or ``||h|| <= xtol (||x|| + xtol)``.

Working on (c x c) normal equations keeps each iteration O(c^3) once ``J^T J`` of the data term
is precomputed — the shape-fitting residuals have tens of thousands of rows but only c unknowns.

Shapes: x0 (c,) -> x (c,).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np


@dataclass
class LMResult:
    x: np.ndarray
    cost: float
    n_iter: int
    converged: bool
    history: list[float] = field(default_factory=list)


def levenberg_marquardt(fun: Callable[[np.ndarray], tuple[float, np.ndarray, np.ndarray]],
                        x0: np.ndarray, max_iter: int = 200, gtol: float = 1e-10, xtol: float = 1e-12,
                        tau: float = 1e-3) -> LMResult:
    """Minimise ``F(x)``; ``fun(x) -> (F, g = J^T r, H = J^T J)`` (see module docstring)."""
    x = np.asarray(x0, dtype=np.float64).copy()
    with np.errstate(over="ignore", invalid="ignore"):
        f, g, h = fun(x)
    history = [float(f)]
    if not np.isfinite(f):
        return LMResult(x, float(f), 0, False, history)
    mu = tau * max(float(np.max(np.diag(h))) if h.size else 1.0, 1e-300)
    nu = 2.0
    g_scale = gtol * float(np.max(np.abs(g), initial=0.0))
    converged = bool(np.max(np.abs(g), initial=0.0) <= max(g_scale, 1e-300))
    it = 0
    while not converged and it < max_iter:
        it += 1
        dmat = np.maximum(np.diag(h), 1e-300)
        try:
            step = np.linalg.solve(h + mu * np.diag(dmat), -g)
        except np.linalg.LinAlgError:
            mu *= nu
            nu *= 2
            continue
        if np.linalg.norm(step) <= xtol * (np.linalg.norm(x) + xtol):
            converged = True
            break
        x_new = x + step
        with np.errstate(over="ignore", invalid="ignore"):
            f_new, g_new, h_new = fun(x_new)
        predicted = -(2 * step @ g + step @ h @ step)
        rho = (f - f_new) / predicted if predicted > 0 else -1.0
        if np.isfinite(f_new) and rho > 0:
            x, f, g, h = x_new, f_new, g_new, h_new
            mu *= max(1 / 3, 1 - (2 * rho - 1) ** 3)
            nu = 2.0
            history.append(float(f))
            converged = bool(np.max(np.abs(g)) <= g_scale)
        else:
            mu *= nu
            nu *= 2
            if not np.isfinite(mu) or mu > 1e300:
                break
    return LMResult(x, float(f), it, converged, history)
