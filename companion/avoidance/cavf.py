"""Original CAVF of Braquet and Bakolas (arXiv:2207.01747), exactly as reference/cavf.md fixes it.

Building blocks (all vectorised over obstacles and any leading batch axes):

* :func:`gamma_x` -- ``x = 1/rho1 + 1/rho2`` with ``rho2 = rho1 - rho < 0`` inside the band
  (paper eq. 39; reference/cavf.md 2.2 and 3.2: no absolute value, no sign flip);
* :func:`gamma` -- ``gamma = 1/2 + lambda x / sqrt(1 + (2 lambda x)^2)`` (eq. 38): 1 at the
  boundary, 1/2 mid-band, 0 at the edge, never evaluated for rho1 >= rho (returns 0 there);
* :func:`beta` -- ``beta = exp(-b x^2)`` (reference 2.3), 0 at boundary and edge;
* :func:`rotate_towards_normal` -- the rotation R by ``alpha = beta * theta / 2`` that turns
  ``a_hat`` (obstacle centre -> goal) toward ``n_hat``, 3-D via Rodrigues about
  ``unit(a_hat x n_hat)`` with the tie-break ``k = unit(e_z - (e_z . a_hat) a_hat)`` (fallback
  ``e_y``) when ``|a_hat x n_hat| < eps`` (reference 3.3: lateral avoidance on the start-goal line);
* :func:`moving_boundary_term` -- ``V_b' = V_b - min(0, V_b . n) n`` (reference 2.4/3.4: only the
  receding normal part is removed, the tangential part is kept);
* :func:`inverse_distance_weights` -- ``w_j = prod_{k != j} rho1_k / sum_i prod_{k != i} rho1_k``
  over the influencing set I (reference 2.5; eqs. 41-42), computed in the equivalent normalised
  ``1/rho1`` form.

The assembled field (goal field p = 0, ``h = R[gamma L n + (P_f - P)] + gamma V_b'`` per obstacle,
blended with the weights, static part capped per reference 3.6) is
:func:`companion.avoidance.ecavf.field_velocity` with every ECAVF switch off; :func:`cavf_velocity`
is that call. Defaults: ``lambda = 0.05 rho``, ``b = 0.11 rho^2`` (reference 2.9).

Deviations (reference 2.8 and 3.7): the braking-distance inflation uses the radial approach speed
and the current centre (the code's ``computeDLim`` bugs are not reproduced), and the weights use
the same (inflated) distance as gamma.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "gamma_x",
    "gamma",
    "beta",
    "rotate_towards_normal",
    "moving_boundary_term",
    "inverse_distance_weights",
    "cavf_velocity",
]

FloatArray = NDArray[np.float64]
_BIG = 1.0e150


def gamma_x(rho1: FloatArray, rho: FloatArray | float) -> FloatArray:
    """``x = 1/rho1 + 1/(rho1 - rho)`` for 0 < rho1 < rho (eq. 39); clipped to +-1e150 outside."""
    r1 = np.asarray(rho1, dtype=float)
    rho_a = np.asarray(rho, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = (2.0 * r1 - rho_a) / (r1 * (r1 - rho_a))
    x = np.where(r1 <= 0.0, _BIG, x)
    x = np.where(r1 >= rho_a, -_BIG, x)
    return np.clip(np.nan_to_num(x, nan=-_BIG), -_BIG, _BIG)


def gamma(rho1: FloatArray, rho: FloatArray | float, lam: FloatArray | float) -> FloatArray:
    """Sigmoid weight of eq. (38): 1 for rho1 <= 0, 0 for rho1 >= rho, monotone in between."""
    y = np.asarray(lam, dtype=float) * gamma_x(rho1, rho)
    g = 0.5 + y / np.sqrt(1.0 + 4.0 * y * y)
    r1 = np.asarray(rho1, dtype=float)
    g = np.where(r1 >= np.asarray(rho, dtype=float), 0.0, g)
    return np.where(r1 <= 0.0, 1.0, g)


def beta(x: FloatArray, b: FloatArray | float) -> FloatArray:
    """Rotation gain ``exp(-b x^2)`` (reference 2.3); 0 at the boundary and the band edge."""
    xx = np.minimum(np.asarray(x, dtype=float) ** 2, 1.0e300)
    return np.exp(-np.asarray(b, dtype=float) * xx)


def rotate_towards_normal(
    vec: FloatArray, a_hat: FloatArray, n_hat: FloatArray, beta_v: FloatArray, eps: float = 1e-9
) -> FloatArray:
    """Rotate ``vec`` by ``alpha = beta * theta / 2`` (theta = angle(a_hat, n_hat)) in the sense
    that turns ``a_hat`` toward ``n_hat`` (Rodrigues; reference/cavf.md 2.3 and 3.3)."""
    cos_t = np.einsum("...i,...i->...", a_hat, n_hat)
    k = np.cross(a_hat, n_hat)
    kn = np.sqrt(np.einsum("...i,...i->...", k, k))
    theta = np.arctan2(kn, cos_t)
    degenerate = kn < eps
    if np.any(degenerate):
        ez = np.array([0.0, 0.0, 1.0])
        kz = ez - a_hat[..., 2:3] * a_hat
        kzn = np.sqrt(np.einsum("...i,...i->...", kz, kz))
        ey = np.array([0.0, 1.0, 0.0])
        ky = ey - a_hat[..., 1:2] * a_hat
        use_y = kzn < eps
        kt = np.where(use_y[..., None], ky, kz)
        ktn = np.where(use_y, np.sqrt(np.einsum("...i,...i->...", ky, ky)), kzn)
        k = np.where(degenerate[..., None], kt, k)
        kn = np.where(degenerate, ktn, kn)
    k = k / np.where(kn > 0.0, kn, 1.0)[..., None]
    alpha = 0.5 * beta_v * theta
    ca = np.cos(alpha)[..., None]
    sa = np.sin(alpha)[..., None]
    kv = np.einsum("...i,...i->...", k, vec)[..., None]
    return vec * ca + np.cross(k, vec) * sa + k * kv * (1.0 - ca)


def moving_boundary_term(v_b: FloatArray, n_hat: FloatArray) -> FloatArray:
    """``V_b - min(0, V_b . n) n``: drop only the receding normal component (reference 3.4)."""
    vbn = np.einsum("...i,...i->...", v_b, n_hat)
    return v_b - np.minimum(vbn, 0.0)[..., None] * n_hat


def inverse_distance_weights(rho1: FloatArray, in_band: NDArray[np.bool_]) -> FloatArray:
    """Weights of eq. (42) over the influencing set (last axis = obstacles); rows with an empty
    set get all-zero weights. ``prod_{k!=j} rho1_k / sum_i prod_{k!=i} rho1_k == (1/rho1_j) /
    sum_i (1/rho1_i)`` for positive distances (the form used, to avoid overflow)."""
    inv = np.where(in_band, 1.0 / np.maximum(rho1, 1e-12), 0.0)
    s = inv.sum(axis=-1, keepdims=True)
    return inv / np.where(s > 0.0, s, 1.0)


def cavf_velocity(
    p_m: FloatArray,
    v_m_s: FloatArray,
    goal_m: FloatArray,
    centres_m: FloatArray,
    velocities_m_s: FloatArray,
    radii_m: FloatArray,
    *,
    v_max_m_s: float = 30.0,
    a_max_m_s2: float = 10.0,
    rho_m: float = 40.0,
    braking_inflation: bool = True,
) -> FloatArray:
    """Faithful CAVF desired velocity (radii already inflated by the UAV radius)."""
    from companion.avoidance.ecavf import field_velocity
    from companion.avoidance.params import FieldParams

    fp = FieldParams(rho_m=rho_m, braking_inflation=braking_inflation)
    return field_velocity(
        fp,
        p_m,
        v_m_s,
        goal_m,
        centres_m,
        velocities_m_s,
        radii_m,
        v_max_m_s=v_max_m_s,
        a_max_m_s2=a_max_m_s2,
    )
