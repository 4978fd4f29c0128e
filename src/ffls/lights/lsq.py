"""A small Levenberg–Marquardt solver for the light fits' least-squares problems.

The fits of one photo (`ffls.lights.model`) solve a few dozen problems of 4–11 unknowns over
1 000–25 000 residuals.  MINPACK's ``lmder`` (through `scipy.optimize.least_squares`) takes a
QR factorisation of the whole Jacobian at every step and evaluates the model twice at each
accepted point (once for the residual, once for the Jacobian); at a 12-MP photo's pixel
counts those two costs were two thirds of the light fits (issue 10, speed).  Here each step
solves the normal equations (n × n, n ≤ 11: the Jacobians are well scaled, columns of order
one), and the model returns its residual and Jacobian from one evaluation.

Levenberg (1944), Marquardt (1963): the step solves (JᵀJ + λ diag(JᵀJ)) δ = −Jᵀr, λ shrinks
after a step that lowers the cost and grows after one that does not (Nocedal & Wright 2006,
§10.3; the diagonal scaling is MINPACK's ``x_scale="jac"``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def levenberg_marquardt(
    residual: Callable[[FloatArray], FloatArray],
    residual_and_jacobian: Callable[[FloatArray], tuple[FloatArray, FloatArray]],
    x0: FloatArray,
    max_evaluations: int = 100,
    rtol: float = 1e-12,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Minimise ½‖r(x)‖² from `x0`.

    Parameters
    ----------
    residual : x ↦ (M,) r — the residuals alone (trial steps).
    residual_and_jacobian : x ↦ ((M,) r, (M, n) J) — at accepted points.
    x0 : (n,) float — start.
    max_evaluations : int — model evaluations at most (both kinds).
    rtol : float — stop when a step lowers the cost by less than this share of it, or moves
        x by less than this share of its norm.

    Returns
    -------
    x : (n,) float; r : (M,) float — its residuals; J : (M, n) float — its Jacobian.
    Non-finite values
    are returned as they come: the caller decides (a diverged fit is rejected, never kept).
    """
    x = np.asarray(x0, dtype=np.float64).copy()
    r, J = residual_and_jacobian(x)
    evaluations = 1
    cost = float(r @ r)
    if not np.isfinite(cost):
        return x, r, J
    lam = 1e-3
    while evaluations < max_evaluations:
        A = J.T @ J
        g = J.T @ r
        diag = np.maximum(np.diag(A), 1e-300)
        if not np.all(np.isfinite(A)):
            break
        accepted = False
        while evaluations < max_evaluations:
            try:
                step = np.linalg.solve(A + lam * np.diag(diag), -g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                if lam > 1e16:
                    break
                continue
            x_new = x + step
            r_new = residual(x_new)
            evaluations += 1
            cost_new = float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new <= cost:
                accepted = True
                break
            lam *= 10.0
            if lam > 1e16:
                break
        if not accepted:
            break
        small_gain = cost - cost_new <= rtol * cost
        small_step = float(np.linalg.norm(step)) <= rtol * (float(np.linalg.norm(x)) + rtol)
        x, cost = x_new, cost_new
        lam = max(lam / 10.0, 1e-12)
        r, J = residual_and_jacobian(x)
        evaluations += 1
        if small_gain or small_step:
            break
    return x, r, J


def grouped_jacobian(
    fun: Callable[[FloatArray], FloatArray], x: FloatArray, lower: FloatArray,
    upper: FloatArray, column_owner: NDArray[np.intp], row_owner: NDArray[np.intp],
) -> FloatArray:
    """Forward-difference Jacobian (m, n) of `fun` at `x`, columns that touch disjoint rows
    differenced together (Curtis, Powell & Reid, *On the estimation of sparse Jacobian
    matrices*, 1974).

    A fit of many photos at once has unknowns of its own per photo (a light) beside unknowns
    every photo shares (the spheres' centres): photo j's light moves photo j's residuals only.
    So the first unknown of every photo's light is stepped at once, then the second, and so
    on: a Jacobian costs 1 + (shared unknowns) + (unknowns a photo) evaluations instead of
    1 + (all unknowns) — 16 instead of 85 for four spheres and 24 near lights
    (`ffls.lights.glossy_fit.fit_glossy_centres`).  Same steps as `scipy.optimize`'s 2-point
    scheme: √ε max(1, |x|), turned back where it would leave the bounds.

    Parameters
    ----------
    fun : residuals (m,) of x (n,); lower, upper : (n,) the bounds.
    column_owner : (n,) int — −1 for an unknown every row may depend on, else the block
        (photo) it belongs to.
    row_owner : (m,) int — the block whose own unknowns a residual depends on (−1: none).

    Returns
    -------
    (m, n) float — dense; zero where a row's block is not the column's.
    """
    x = np.asarray(x, dtype=np.float64)
    f0 = np.asarray(fun(x), dtype=np.float64)
    h = np.sqrt(np.finfo(np.float64).eps) * np.where(x >= 0, 1.0, -1.0) * np.maximum(1.0,
                                                                                    np.abs(x))
    out = (x + h > upper) | (x + h < lower)
    h[out] = -h[out]
    J = np.zeros((len(f0), len(x)))
    owner = np.asarray(column_owner, dtype=np.intp)
    rows_owner = np.asarray(row_owner, dtype=np.intp)
    for c in np.flatnonzero(owner < 0):
        xp = x.copy()
        xp[c] += h[c]
        J[:, c] = (fun(xp) - f0) / h[c]
    blocked = np.flatnonzero(owner >= 0)
    if not len(blocked):
        return J
    # Each blocked column's rank among its block's columns: one evaluation per rank.
    slot = np.zeros(len(blocked), dtype=np.intp)
    seen: dict[int, int] = {}
    for i, c in enumerate(blocked):
        slot[i] = seen.get(int(owner[c]), 0)
        seen[int(owner[c])] = slot[i] + 1
    rows = np.flatnonzero(rows_owner >= 0)
    for s in range(int(slot.max()) + 1):
        cols = blocked[slot == s]
        xp = x.copy()
        xp[cols] += h[cols]
        df = fun(xp) - f0
        col_of = np.full(int(owner.max()) + 1, -1, dtype=np.intp)
        col_of[owner[cols]] = cols
        c_r = col_of[rows_owner[rows]]
        hit = c_r >= 0
        J[rows[hit], c_r[hit]] = df[rows[hit]] / h[c_r[hit]]
    return J
