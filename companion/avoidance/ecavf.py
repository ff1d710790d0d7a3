"""ECAVF: the paper's enhanced collision-avoidance vector field (section 4, eqs. 33-50) on top
of the faithful CAVF of reference/cavf.md, plus the project's documented improvements.

:func:`field_velocity` assembles the desired velocity for a batch of UAV states and obstacle
lists; every ECAVF feature is a switch of :class:`~companion.avoidance.params.FieldParams`
(all off = the faithful CAVF of :mod:`companion.avoidance.cavf`):

1. **Relative-velocity factor** (eqs. 43-44, reading of DESIGN.md section 4):
   ``k = |v_r| / max(|v_uav1|, v_floor)`` with ``v_uav1``, ``v_o1`` the components of the UAV and
   obstacle velocities along the centre-to-UAV line (for spheres: the outward normal ``n``) and
   ``v_r = v_uav1 - v_o1``. The term ``k * h`` uses ``h = n`` (outward, the paper's "unit vector
   to the closest point" taken with the sign that repels) and, since k is dimensionless, is scaled
   by a speed ``rv_speed_m_s`` (default v_max): ``f += k * rv_speed * n``. It is added inside the
   influence band only and only while the obstacle approaches (``rv_gate = "obstacle"``:
   ``V_o . n > 0``, the printed angle condition; variant ``"closing"``: ``(V_o - V) . n > 0``).
   ``rv_k_max`` caps k (default: no cap) and ``rv_gamma_scaled`` multiplies the term by gamma
   (variant; makes it continuous at the band edge). The term is outward, so it never breaks the
   non-penetration condition (33).
2. **Hybrid weights** (eqs. 45-49): ``W_i = a1 disW_i + a2 motionW_i`` with ``a1 = 0.9``,
   ``a2 = 0.1``; ``disW`` is eq. (47) (= CAVF weights); ``motionW`` is eq. (46) with
   ``cos theta_i = v_obs . (P - P_obs) / (|v_obs| |P - P_obs|)`` replaced by ``cos_floor`` when
   negative or undefined (static obstacle). As printed, ``prod_{j != i} cos_j`` weights an obstacle
   *inversely* to its own cosine (``motion_weights = "printed"``); the variant ``"approach"``
   weights it proportionally to its cosine. With a2 > 0 the weight of an obstacle at its own
   boundary is below 1, so eq. (33) holds only approximately there (paper's construction).
3. **Velocity buffer** of size M (``buffer_size``): the commanded velocity is the moving
   average of the last M field outputs (initialised with the current velocity); see
   :class:`FieldController`.
4. **Speed law** eq. (50): outside every band ``v_max * unit(P_e - P)`` when ``|P_e - P| > D_od``
   and ``P_e - P`` inside ``D_od`` (still capped at v_max if ``D_od > v_max * 1 s``). With
   p = 0, a v_max cap and ``D_od = v_max * 1 s`` this equals the CAVF goal field; it differs
   only for other ``D_od``.

Speed cap (reference/cavf.md 3.6): ``v_d = sigma * h_static + m`` with
``sigma = min(1, max(0, v_max - |m|) / |h_static|)``, ``h_static = sum_j w_j R_j[gamma_j L n_j +
(P_e - P)]`` and ``m = sum_j w_j (gamma_j V_b,j' + rv term_j)``, so at a boundary
``v_d . n >= max(0, V_b . n)`` survives the cap.

Project improvements (``ecavf-plus`` row; off in the paper's rows):

* ``rho_horizon_s``: per-obstacle influence distance ``rho_i = min(rho + T_h * c_i, rho_max)``
  with ``c_i = max(0, -(V - V_b,i) . n_i)`` the closing speed; lambda and b scale with rho_i
  (reference 2.9). A fast head-on mover enters the band seconds earlier, which the 10 m/s^2
  acceleration limit needs.
* ``braking_inflation`` (reference 2.8, also in the CAVF row):
  ``rho1_eff = max(rho1 - c^2/(2 a_max), eps)``.

Obstacles are spheres (centre, velocity, radius, optional radius rate); radii passed here must
already include the UAV radius. Everything is vectorised over obstacles and batch rows; shapes:
``p, v, goal`` (..., 3); ``centres, velocities`` (..., N, 3); ``radii`` (..., N).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.avoidance.cavf import (
    inverse_distance_weights,
)
from companion.avoidance.params import FieldParams, VehicleParams

__all__ = ["field_velocity", "relative_velocity_factor", "hybrid_weights", "FieldController"]

FloatArray = NDArray[np.float64]


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    return np.einsum("...i,...i->...", a, b)


def relative_velocity_factor(
    v_uav_m_s: FloatArray,
    v_obs_m_s: FloatArray,
    n_hat: FloatArray,
    *,
    v_floor_m_s: float = 1.0,
    k_max: float = 1.0e9,
) -> FloatArray:
    """Eq. (43): ``k = |v_uav1 - v_o1| / max(|v_uav1|, v_floor)`` along the line ``n_hat``."""
    vu1 = _dot(v_uav_m_s[..., None, :], n_hat)
    vo1 = _dot(v_obs_m_s, n_hat)
    k = np.abs(vu1 - vo1) / np.maximum(np.abs(vu1), v_floor_m_s)
    return np.minimum(k, k_max)


def hybrid_weights(
    rho1: FloatArray,
    in_band: NDArray[np.bool_],
    cos_theta: FloatArray,
    *,
    a1: float = 0.9,
    a2: float = 0.1,
    cos_floor: float = 1e-3,
    motion: str = "printed",
) -> FloatArray:
    """Eqs. (45)-(48): ``W = a1 disW + a2 motionW`` over the influencing set (last axis)."""
    dis_w = inverse_distance_weights(rho1, in_band)
    c = np.maximum(np.nan_to_num(cos_theta, nan=cos_floor), cos_floor)
    # prod_{j!=i} c_j / sum_i prod_{j!=i} c_j == (1/c_i) / sum(1/c) ("printed")
    raw = 1.0 / c if motion == "printed" else c
    raw = np.where(in_band, raw, 0.0)
    s = raw.sum(axis=-1, keepdims=True)
    mot_w = raw / np.where(s > 0.0, s, 1.0)
    return a1 * dis_w + a2 * mot_w


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Cross product of (K, 3) arrays (cheaper than ``np.cross`` for small K)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _field_single(
    fp: FieldParams,
    p: FloatArray,
    v: FloatArray,
    goal: FloatArray,
    c: FloatArray,
    vo: FloatArray,
    r: FloatArray,
    v_max: float,
    a_max: float,
    mask: NDArray[np.bool_] | None,
    box_min: FloatArray | None,
    box_max: FloatArray | None,
    wall_offset: float,
    near_margin: float = 0.0,
) -> tuple[FloatArray, bool]:
    """Scalar fast path of :func:`field_velocity` for one UAV (same formulas, same results).

    The band test runs vectorised over the N obstacles; the few in-band obstacles and the walls
    are then evaluated with Python floats, which avoids ~60 numpy calls on tiny arrays.
    Returns the velocity and whether some pair is closer than ``rho + near_margin``.
    """
    near = False
    px, py, pz = p.tolist()
    vx, vy, vz = v.tolist()
    gx, gy, gz = goal.tolist()
    tx, ty, tz = gx - px, gy - py, gz - pz
    L = math.sqrt(tx * tx + ty * ty + tz * tz)
    Ls = max(L, 1e-12)
    if fp.speed_law:
        sc = v_max / Ls if fp.d_od_m < L else min(1.0, v_max / Ls)
    else:
        sc = min(1.0, v_max / Ls)
    goal_v = (tx * sc, ty * sc, tz * sc)
    rho0 = fp.rho_m
    hor = fp.rho_horizon_s
    inflate = fp.braking_inflation
    eps = fp.min_distance_m
    cand: list[
        tuple[
            float,
            float,
            float,
            float,
            float,
            float,
            float,
            float,
            float,
            float,
            float,
            float,
            float,
            float,
            float,
        ]
    ] = []
    # (n, rho1e, rho, centre, v_obs, dist) per in-band pair
    if c.shape[0]:
        d = p - c
        dist = np.sqrt(np.einsum("ni,ni->n", d, d))
        closing = np.einsum("ni,ni->n", d, vo - v) / np.maximum(dist, 1e-12)
        np.maximum(closing, 0.0, out=closing)
        rho1e = dist - r - closing * closing * (0.5 / a_max) if inflate else dist - r
        if hor > 0.0:
            slack = rho1e - np.minimum(rho0 + hor * closing, fp.rho_max_m)
        else:
            slack = rho1e - rho0
        if mask is not None:
            slack[~mask] = np.inf
        idx = np.flatnonzero(slack < 0.0)
        near = bool(slack.min() < near_margin)
        if idx.size:
            rows_l = np.concatenate(
                (d[idx], c[idx], vo[idx], np.stack((dist[idx], rho1e[idx], slack[idx]), 1)), 1
            ).tolist()
            for dx, dy, dz, cx, cy, cz, ox, oy, oz, ds, r1raw, sl in rows_l:
                inv = 1.0 / max(ds, 1e-12)
                rh = r1raw - sl if hor > 0.0 else rho0  # rho_i = rho1_eff - slack
                r1 = max(r1raw, eps)  # rho1_eff floored at eps (as in field_velocity)
                cand.append(
                    (dx * inv, dy * inv, dz * inv, r1, rh, cx, cy, cz, ox, oy, oz, dx, dy, dz, ds)
                )
    if box_min is not None and box_max is not None:
        bmin = box_min.tolist()
        bmax = box_max.tolist()
        pl = (px, py, pz)
        vl = (vx, vy, vz)
        for ax in range(3):
            for lower in (True, False):
                dw = (pl[ax] - bmin[ax] if lower else bmax[ax] - pl[ax]) - wall_offset
                vn = vl[ax] if lower else -vl[ax]
                cw = max(-vn, 0.0)
                rh = min(rho0 + hor * cw, fp.rho_max_m) if hor > 0.0 else rho0
                r1 = max(dw - cw * cw / (2.0 * a_max), eps) if inflate else max(dw, eps)
                near = near or r1 < rh + near_margin
                if r1 < rh:
                    nrm = [0.0, 0.0, 0.0]
                    nrm[ax] = 1.0 if lower else -1.0
                    cen = [0.5 * (bmin[i] + bmax[i]) for i in range(3)]
                    cen[ax] = bmin[ax] if lower else bmax[ax]
                    cand.append(
                        (
                            nrm[0],
                            nrm[1],
                            nrm[2],
                            r1,
                            rh,
                            cen[0],
                            cen[1],
                            cen[2],
                            0.0,
                            0.0,
                            0.0,
                            nrm[0] * dw,
                            nrm[1] * dw,
                            nrm[2] * dw,
                            dw,
                        )
                    )
    if not cand:
        return np.array(goal_v), near
    lam_r = fp.lambda_over_rho
    b_r = fp.b_over_rho2
    hs = [0.0, 0.0, 0.0]
    mt = [0.0, 0.0, 0.0]
    ws: list[float] = []
    mws: list[float] = []
    terms: list[tuple[float, float, float, float, float, float]] = []
    guard: list[tuple[float, float, float, float]] = []
    sqrt, cos, sin, atan2, exp = math.sqrt, math.cos, math.sin, math.atan2, math.exp
    for nx, ny, nz, r1, rh, cx, cy, cz, ox, oy, oz, dx, dy, dz, ds in cand:
        x = (2.0 * r1 - rh) / (r1 * (r1 - rh))
        y = lam_r * rh * x
        g = 0.5 + y / sqrt(1.0 + 4.0 * y * y)
        be = exp(-min(b_r * rh * rh * x * x, 700.0))
        ax_, ay_, az_ = gx - cx, gy - cy, gz - cz
        an = max(sqrt(ax_ * ax_ + ay_ * ay_ + az_ * az_), 1e-12)
        ax_, ay_, az_ = ax_ / an, ay_ / an, az_ / an
        bx, by, bz = g * L * nx + tx, g * L * ny + ty, g * L * nz + tz
        kx, ky, kz = ay_ * nz - az_ * ny, az_ * nx - ax_ * nz, ax_ * ny - ay_ * nx
        kn = sqrt(kx * kx + ky * ky + kz * kz)
        theta = atan2(kn, ax_ * nx + ay_ * ny + az_ * nz)
        if kn < 1e-9:
            kx, ky, kz = -az_ * ax_, -az_ * ay_, 1.0 - az_ * az_
            kn = sqrt(kx * kx + ky * ky + kz * kz)
            if kn < 1e-9:
                kx, ky, kz = -ay_ * ax_, 1.0 - ay_ * ay_, -ay_ * az_
                kn = sqrt(kx * kx + ky * ky + kz * kz)
        if kn > 0.0:
            kx, ky, kz = kx / kn, ky / kn, kz / kn
        al = 0.5 * be * theta
        ca, sa = cos(al), sin(al)
        kv = (kx * bx + ky * by + kz * bz) * (1.0 - ca)
        hx = bx * ca + (ky * bz - kz * by) * sa + kx * kv
        hy = by * ca + (kz * bx - kx * bz) * sa + ky * kv
        hz = bz * ca + (kx * by - ky * bx) * sa + kz * kv
        if fp.goal_exponent != 0.0:
            sL = Ls ** (-fp.goal_exponent)
            hx, hy, hz = hx * sL, hy * sL, hz * sL
        vbn = ox * nx + oy * ny + oz * nz
        rec = min(vbn, 0.0)
        mx, my, mz = g * (ox - rec * nx), g * (oy - rec * ny), g * (oz - rec * nz)
        if fp.relative_velocity:
            vu1 = vx * nx + vy * ny + vz * nz
            kf = min(abs(vu1 - vbn) / max(abs(vu1), fp.rv_min_uav_speed_m_s), fp.rv_k_max)
            gate = vbn > 0.0 if fp.rv_gate == "obstacle" else (vbn - vu1) > 0.0
            if gate:
                amp = kf * fp.rv_speed_m_s * (g if fp.rv_gamma_scaled else 1.0)
                ex, ey, ez = nx, ny, nz
                if fp.rv_direction == "miss":
                    wx, wy, wz = vx - ox, vy - oy, vz - oz
                    wn = max(sqrt(wx * wx + wy * wy + wz * wz), 1e-9)
                    wx, wy, wz = wx / wn, wy / wn, wz / wn
                    dn = nx * wx + ny * wy + nz * wz
                    ex, ey, ez = nx - dn * wx, ny - dn * wy, nz - dn * wz
                    en = sqrt(ex * ex + ey * ey + ez * ez)
                    if en > 1e-6:
                        ex, ey, ez = ex / en, ey / en, ez / en
                    else:
                        lx, ly = -wy, wx
                        ln = sqrt(lx * lx + ly * ly)
                        ex, ey, ez = (lx / ln, ly / ln, 0.0) if ln > 1e-9 else (0.0, 1.0, 0.0)
                mx, my, mz = mx + amp * ex, my + amp * ey, mz + amp * ez
        ws.append(1.0 / max(r1, 1e-12))
        if fp.hybrid_weights:
            spd = sqrt(ox * ox + oy * oy + oz * oz)
            cth = (ox * dx + oy * dy + oz * dz) / max(spd * ds, 1e-12) if spd > 1e-9 else 0.0
            cth = max(cth, fp.cos_floor)
            mws.append(1.0 / cth if fp.motion_weights == "printed" else cth)
        terms.append((hx, hy, hz, mx, my, mz))
        if r1 < fp.guard_band_m:
            guard.append((nx, ny, nz, max(vbn, 0.0)))
    sw = sum(ws)
    w = [x / sw for x in ws]
    if fp.hybrid_weights:
        sm = sum(mws)
        w = [fp.a1 * a + fp.a2 * b / sm for a, b in zip(w, mws, strict=True)]
    for wi, (hx, hy, hz, mx, my, mz) in zip(w, terms, strict=True):
        hs[0] += wi * hx
        hs[1] += wi * hy
        hs[2] += wi * hz
        mt[0] += wi * mx
        mt[1] += wi * my
        mt[2] += wi * mz
    hn = sqrt(hs[0] ** 2 + hs[1] ** 2 + hs[2] ** 2)
    mn = sqrt(mt[0] ** 2 + mt[1] ** 2 + mt[2] ** 2)
    sigma = min(1.0, max(0.0, v_max - mn) / max(hn, 1e-12))
    out = [sigma * hs[i] + mt[i] for i in range(3)]
    for _ in range(2 if guard else 0):
        add = [0.0, 0.0, 0.0]
        for nx, ny, nz, tgt in guard:
            dfc = max(tgt - (out[0] * nx + out[1] * ny + out[2] * nz), 0.0)
            add[0] += dfc * nx
            add[1] += dfc * ny
            add[2] += dfc * nz
        out = [out[i] + add[i] for i in range(3)]
    return np.array(out), near


def field_velocity(
    fp: FieldParams,
    p_m: FloatArray,
    v_m_s: FloatArray,
    goal_m: FloatArray,
    centres_m: FloatArray,
    velocities_m_s: FloatArray,
    radii_m: FloatArray,
    *,
    v_max_m_s: float,
    a_max_m_s2: float,
    mask: NDArray[np.bool_] | None = None,
    radius_rates_m_s: FloatArray | None = None,
    box_min_m: FloatArray | None = None,
    box_max_m: FloatArray | None = None,
    wall_offset_m: float = 0.0,
    near_out: NDArray[np.bool_] | None = None,
    near_margin_m: float = 0.0,
) -> FloatArray:
    """Desired velocity (..., 3) of the (E)CAVF for UAV state ``(p, v)`` and the obstacles.

    ``mask`` (..., N) marks the detected obstacles (others are ignored). ``v`` enters only through
    the braking inflation, ``rho_horizon_s`` and the relative-velocity factor. With
    ``box_min_m``/``box_max_m`` the six box walls are added as planar obstacles (reference 2.6),
    their distance reduced by ``wall_offset_m`` (the UAV radius).

    If ``near_out`` (a boolean array of the flattened batch size) is given, it is set for every
    row with some pair closer than ``rho + near_margin_m`` (used by the controller to skip the
    numerical Jacobian where the field is the analytic goal field).

    Implementation: the sphere geometry and the band test run on all (row, obstacle) pairs; the
    rest of the field (gamma, beta, rotation, moving and relative-velocity terms, weights) only
    on the pairs inside their band, gathered into flat arrays and summed back per row.
    """
    p = np.asarray(p_m, dtype=float)
    v = np.asarray(v_m_s, dtype=float)
    goal = np.asarray(goal_m, dtype=float)
    c = np.asarray(centres_m, dtype=float)
    vo = np.asarray(velocities_m_s, dtype=float)
    r = np.asarray(radii_m, dtype=float)
    n_obs = c.shape[-2]
    lead = np.broadcast_shapes(p.shape[:-1], v.shape[:-1], goal.shape[:-1], c.shape[:-2])
    R = int(np.prod(lead)) if lead else 1
    p2 = np.broadcast_to(p, lead + (3,)).reshape(R, 3)
    v2 = np.broadcast_to(v, lead + (3,)).reshape(R, 3)
    g2 = np.broadcast_to(goal, lead + (3,)).reshape(R, 3)
    to_goal = g2 - p2
    L = np.sqrt(np.einsum("ri,ri->r", to_goal, to_goal))
    Ls = np.maximum(L, 1e-12)
    # ---- goal field outside every band (p = 0 or eq. 50), capped at v_max
    if fp.speed_law:
        scale = np.where(fp.d_od_m < L, v_max_m_s / Ls, np.minimum(1.0, v_max_m_s / Ls))
        goal_v = to_goal * scale[:, None]
    else:
        gv = to_goal if fp.goal_exponent == 0.0 else to_goal * (Ls ** (-fp.goal_exponent))[:, None]
        gn = np.sqrt(np.einsum("ri,ri->r", gv, gv))
        goal_v = gv * np.minimum(1.0, v_max_m_s / np.maximum(gn, 1e-12))[:, None]
    use_rho_i = fp.rho_horizon_s > 0.0
    parts = []  # gathered (rows, n, rho1e, rho, centre, v_obs, v_b, d_vec, dist)
    if n_obs:
        c3 = np.broadcast_to(c, lead + (n_obs, 3)).reshape(R, n_obs, 3)
        vo3 = np.broadcast_to(vo, lead + (n_obs, 3)).reshape(R, n_obs, 3)
        r2 = np.broadcast_to(r, lead + (n_obs,)).reshape(R, n_obs)
        d = p2[:, None, :] - c3
        dist = np.sqrt(np.einsum("rni,rni->rn", d, d))
        inv = 1.0 / np.maximum(dist, 1e-12)
        rho1 = dist - r2
        # closing speed -(V - V_b) . n, with V_b . n = V_o . n + r_dot
        vrel_d = np.einsum("rni,rni->rn", d, v2[:, None, :] - vo3) * inv
        if radius_rates_m_s is not None:
            rr = np.broadcast_to(np.asarray(radius_rates_m_s, float), lead + (n_obs,))
            vrel_d = vrel_d - rr.reshape(R, n_obs)
        closing = np.maximum(-vrel_d, 0.0)
        rho_all: FloatArray | None = None
        if use_rho_i:
            rho_all = np.minimum(fp.rho_m + fp.rho_horizon_s * closing, fp.rho_max_m)
        if fp.braking_inflation:
            rho1e = np.maximum(rho1 - closing * closing / (2.0 * a_max_m_s2), fp.min_distance_m)
        else:
            rho1e = np.maximum(rho1, fp.min_distance_m)
        band = rho1e < (fp.rho_m if rho_all is None else rho_all)
        mk2 = None if mask is None else np.broadcast_to(mask, lead + (n_obs,)).reshape(R, n_obs)
        if mk2 is not None:
            band &= mk2
        if near_out is not None:
            nb = rho1e < (fp.rho_m if rho_all is None else rho_all) + near_margin_m
            if mk2 is not None:
                nb &= mk2
            near_out |= nb.any(axis=1)
        rows, cols = np.nonzero(band)
        if rows.size:
            n_s = d[rows, cols] * inv[rows, cols][:, None]
            vo_s = vo3[rows, cols]
            vb_s = vo_s
            if radius_rates_m_s is not None:
                vb_s = vo_s + rr.reshape(R, n_obs)[rows, cols][:, None] * n_s
            rho_s = np.full(rows.size, fp.rho_m) if rho_all is None else rho_all[rows, cols]
            parts.append(
                (
                    rows,
                    n_s,
                    rho1e[rows, cols],
                    rho_s,
                    c3[rows, cols],
                    vo_s,
                    vb_s,
                    d[rows, cols],
                    dist[rows, cols],
                )
            )
    if box_min_m is not None and box_max_m is not None:
        # reference/cavf.md 2.6: the box walls as (flat) obstacles. Planes: rho1 = distance to
        # the wall minus the UAV radius, n = inward normal, centre = face centre, V_b = 0.
        bmin = np.broadcast_to(np.asarray(box_min_m, dtype=float), lead + (3,)).reshape(R, 3)
        bmax = np.broadcast_to(np.asarray(box_max_m, dtype=float), lead + (3,)).reshape(R, 3)
        rho_w = np.concatenate([p2 - bmin, bmax - p2], axis=1) - wall_offset_m  # (R, 6)
        vw = np.concatenate([v2, -v2], axis=1)  # v . n_wall (n inward)
        closing_w = np.maximum(-vw, 0.0)
        rho_wall: FloatArray | None = None
        if use_rho_i:
            rho_wall = np.minimum(fp.rho_m + fp.rho_horizon_s * closing_w, fp.rho_max_m)
        if fp.braking_inflation:
            rho1e_w = np.maximum(rho_w - closing_w**2 / (2.0 * a_max_m_s2), fp.min_distance_m)
        else:
            rho1e_w = np.maximum(rho_w, fp.min_distance_m)
        rho_wl = fp.rho_m if rho_wall is None else rho_wall
        rows_w, cols_w = np.nonzero(rho1e_w < rho_wl)
        if near_out is not None:
            near_out |= (rho1e_w < rho_wl + near_margin_m).any(axis=1)
        if rows_w.size:
            eye6 = np.concatenate([np.eye(3), -np.eye(3)])
            n_w = eye6[cols_w]
            axis = cols_w % 3
            lower = cols_w < 3
            cw = 0.5 * (bmin[rows_w] + bmax[rows_w])
            cw[np.arange(rows_w.size), axis] = np.where(
                lower, bmin[rows_w, axis], bmax[rows_w, axis]
            )
            z = np.zeros((rows_w.size, 3))
            rho_ws = (
                np.full(rows_w.size, fp.rho_m) if rho_wall is None else rho_wall[rows_w, cols_w]
            )
            dw = rho_w[rows_w, cols_w]
            parts.append(
                (rows_w, n_w, rho1e_w[rows_w, cols_w], rho_ws, cw, z, z, n_w * dw[:, None], dw)
            )
    if not parts:
        return goal_v.reshape(lead + (3,))
    if len(parts) == 1:
        rows, n_s, r1, rho_s, c_s, vo_s, vb_s, d_s, dist_s = parts[0]
    else:
        rows, n_s, r1, rho_s, c_s, vo_s, vb_s, d_s, dist_s = (
            np.concatenate(z_) for z_ in zip(*parts, strict=True)
        )
    # ---- per (row, obstacle) terms inside the band
    lam = fp.lambda_over_rho * rho_s
    x = (2.0 * r1 - rho_s) / (r1 * (r1 - rho_s))  # eq. 39, rho2 = rho1 - rho < 0
    y = lam * x
    g = 0.5 + y / np.sqrt(1.0 + 4.0 * y * y)  # eq. 38
    be = np.exp(-np.minimum(fp.b_over_rho2 * rho_s * rho_s * x * x, 700.0))
    tg = to_goal[rows]
    Lr = L[rows]
    cg = g2[rows] - c_s
    a_hat = cg / np.maximum(np.sqrt(np.einsum("ki,ki->k", cg, cg)), 1e-12)[:, None]
    bracket = (g * Lr)[:, None] * n_s + tg
    # rotation R by beta*theta/2 turning a_hat toward n (Rodrigues, tie-break e_z / e_y)
    k = _cross(a_hat, n_s)
    kn = np.sqrt(np.einsum("ki,ki->k", k, k))
    cos_t = np.einsum("ki,ki->k", a_hat, n_s)
    theta = np.arctan2(kn, cos_t)
    deg = kn < 1e-9
    if np.any(deg):
        ez = np.array([0.0, 0.0, 1.0])
        kz = ez - a_hat[:, 2:3] * a_hat
        kzn = np.sqrt(np.einsum("ki,ki->k", kz, kz))
        ey = np.array([0.0, 1.0, 0.0])
        ky = ey - a_hat[:, 1:2] * a_hat
        use_y = kzn < 1e-9
        kt = np.where(use_y[:, None], ky, kz)
        k = np.where(deg[:, None], kt, k)
        kn = np.where(deg, np.sqrt(np.einsum("ki,ki->k", kt, kt)), kn)
    k = k / np.where(kn > 0.0, kn, 1.0)[:, None]
    alpha = 0.5 * be * theta
    ca = np.cos(alpha)
    sa = np.sin(alpha)
    kv = np.einsum("ki,ki->k", k, bracket)
    h_static = (
        bracket * ca[:, None] + _cross(k, bracket) * sa[:, None] + k * (kv * (1.0 - ca))[:, None]
    )
    if fp.goal_exponent != 0.0:
        h_static = h_static * (Lr ** (-fp.goal_exponent))[:, None]
    vbn = np.einsum("ki,ki->k", vb_s, n_s)
    m = g[:, None] * (vb_s - np.minimum(vbn, 0.0)[:, None] * n_s)
    vr_rows = v2[rows]
    if fp.relative_velocity:
        vu1 = np.einsum("ki,ki->k", vr_rows, n_s)
        vo1 = np.einsum("ki,ki->k", vo_s, n_s)
        kf = np.minimum(
            np.abs(vu1 - vo1) / np.maximum(np.abs(vu1), fp.rv_min_uav_speed_m_s), fp.rv_k_max
        )
        gate = vo1 > 0.0 if fp.rv_gate == "obstacle" else (vo1 - vu1) > 0.0
        amp = kf * fp.rv_speed_m_s * gate
        if fp.rv_gamma_scaled:
            amp = amp * g
        if fp.rv_direction == "miss":
            # ECAVF+ : push along the miss vector (the part of n orthogonal to the relative
            # velocity), which widens the predicted closest approach instead of backing away
            # in front of a head-on mover; horizontal tie-break when n is parallel to it.
            wrel = vr_rows - vo_s
            wn = np.sqrt(np.einsum("ki,ki->k", wrel, wrel))
            w_hat = wrel / np.maximum(wn, 1e-9)[:, None]
            e = n_s - np.einsum("ki,ki->k", n_s, w_hat)[:, None] * w_hat
            en = np.sqrt(np.einsum("ki,ki->k", e, e))
            lat = _cross(np.broadcast_to(np.array([0.0, 0.0, 1.0]), w_hat.shape), w_hat)
            latn = np.sqrt(np.einsum("ki,ki->k", lat, lat))
            lat = np.where(
                (latn > 1e-9)[:, None],
                lat / np.maximum(latn, 1e-12)[:, None],
                np.array([0.0, 1.0, 0.0]),
            )
            e = np.where((en > 1e-6)[:, None], e / np.maximum(en, 1e-12)[:, None], lat)
            m = m + amp[:, None] * e
        else:
            m = m + amp[:, None] * n_s
    # ---- weights over the influencing set (eqs. 42 / 45-48), normalised per row
    inv_d = 1.0 / np.maximum(r1, 1e-12)
    w = inv_d / np.bincount(rows, weights=inv_d, minlength=R)[rows]
    if fp.hybrid_weights:
        spd = np.sqrt(np.einsum("ki,ki->k", vo_s, vo_s))
        cth = np.einsum("ki,ki->k", vo_s, d_s) / np.maximum(spd * dist_s, 1e-12)
        cth = np.maximum(np.where(spd > 1e-9, cth, fp.cos_floor), fp.cos_floor)
        raw = 1.0 / cth if fp.motion_weights == "printed" else cth
        mw = raw / np.bincount(rows, weights=raw, minlength=R)[rows]
        w = fp.a1 * w + fp.a2 * mw
    hs = np.empty((R, 3))
    mt = np.empty((R, 3))
    for i in range(3):
        hs[:, i] = np.bincount(rows, weights=w * h_static[:, i], minlength=R)
        mt[:, i] = np.bincount(rows, weights=w * m[:, i], minlength=R)
    hs_n = np.sqrt(np.einsum("ri,ri->r", hs, hs))
    mt_n = np.sqrt(np.einsum("ri,ri->r", mt, mt))
    sigma = np.minimum(1.0, np.maximum(0.0, v_max_m_s - mt_n) / np.maximum(hs_n, 1e-12))
    any_band = np.zeros(R, dtype=bool)
    any_band[rows] = True
    out = np.where(any_band[:, None], sigma[:, None] * hs + mt, goal_v)
    if fp.guard_band_m > 0.0:
        # ECAVF+ non-penetration guard: for obstacles closer than guard_band_m restore
        # v_d . n >= max(0, V_b . n) (eq. 33, moving form), which the weighted blend of several
        # nearby fields (and the hybrid weights) can violate; two projection passes.
        near = r1 < fp.guard_band_m
        if np.any(near):
            rn, nn = rows[near], n_s[near]
            target = np.maximum(vbn[near], 0.0)
            for _ in range(2):
                deficit = np.maximum(target - np.einsum("ki,ki->k", out[rn], nn), 0.0)
                for i in range(3):
                    out[:, i] += np.bincount(rn, weights=deficit * nn[:, i], minlength=R)
    return out.reshape(lead + (3,))


class FieldController:
    """Stateful (E)CAVF controller for a batch of B UAVs (B = 1 for a single vehicle).

    Per control step call :meth:`command` (desired velocity, updates the velocity buffer) or
    :meth:`acceleration` (the tracking law of reference/cavf.md 5 on top of it). Obstacles are
    given per call as arrays: ``centres_m`` (B, N, 3) or (N, 3), ``velocities_m_s`` likewise,
    ``radii_m`` (B, N) or (N,) (*un-inflated*: the UAV radius is added here) and an optional
    detection ``mask``.

    For one vehicle (B = 1) the default ``scalar_fast_path`` runs the band test vectorised over
    all obstacles and evaluates only the in-band obstacles and walls (typically 0-4) with Python
    floats (:func:`_field_single`, tested equal to the vectorised path); pass
    ``scalar_fast_path=False`` for the fully vectorised :func:`field_velocity` everywhere.
    """

    def __init__(
        self,
        field: FieldParams,
        vehicle: VehicleParams,
        goal_m: FloatArray,
        *,
        ignore_obstacles: bool = False,
        box_min_m: FloatArray | None = None,
        box_max_m: FloatArray | None = None,
        scalar_fast_path: bool = True,
    ) -> None:
        self.field = field
        self.scalar_fast_path = scalar_fast_path
        self.vehicle = vehicle
        self.ignore_obstacles = ignore_obstacles
        g = np.asarray(goal_m, dtype=float)
        self._single = g.ndim == 1
        self.goal = np.atleast_2d(g).copy()
        use_walls = field.walls and box_min_m is not None and box_max_m is not None
        self.box_min = (
            np.broadcast_to(np.asarray(box_min_m, dtype=float), self.goal.shape).copy()
            if use_walls
            else None
        )
        self.box_max = (
            np.broadcast_to(np.asarray(box_max_m, dtype=float), self.goal.shape).copy()
            if use_walls
            else None
        )
        self._buf: FloatArray | None = None
        self._was_near = True
        self._buf_i = 0
        self._buf_n = 0
        self.jacobian_step_m = vehicle.jacobian_step_over_rho * field.rho_m

    # -- state handling -----------------------------------------------------------------
    def reset(self, v0_m_s: FloatArray | None = None) -> None:
        """Clear the velocity buffer (it is re-initialised with the next current velocity)."""
        self._buf = None
        self._buf_n = 0
        self._buf_i = 0
        if v0_m_s is not None:
            self._init_buffer(np.atleast_2d(np.asarray(v0_m_s, dtype=float)))

    def _init_buffer(self, v: FloatArray) -> None:
        m = self.field.buffer_size
        self._buf = np.repeat(v[None, :, :], m, axis=0)
        self._buf_n = m
        self._buf_i = 0

    def select(self, keep: NDArray[np.bool_]) -> None:
        """Keep only the batch rows where ``keep`` is true (finished runs are dropped)."""
        self.goal = self.goal[keep]
        if self.box_min is not None and self.box_max is not None:
            self.box_min = self.box_min[keep]
            self.box_max = self.box_max[keep]
        if self._buf is not None:
            self._buf = self._buf[:, keep]

    # -- field -----------------------------------------------------------------------------
    def _field(
        self,
        p: FloatArray,
        v: FloatArray,
        goal: FloatArray,
        centres: FloatArray,
        vels: FloatArray,
        radii: FloatArray,
        mask: NDArray[np.bool_] | None,
        near_out: NDArray[np.bool_] | None = None,
        rows: NDArray[np.intp] | None = None,
    ) -> FloatArray:
        vp = self.vehicle
        bmin, bmax = self.box_min, self.box_max
        if rows is not None and bmin is not None and bmax is not None:
            bmin, bmax = bmin[rows], bmax[rows]
        n_blocks = int(np.prod(centres.shape[:-2])) if centres.ndim > 2 else 1
        rows_p = p.reshape(-1, 3)
        if self.scalar_fast_path and n_blocks == 1 and rows_p.shape[0] <= 3:
            # one vehicle (possibly with its two Jacobian probes): scalar fast path per row
            keep = 0 if self.ignore_obstacles else None
            c1 = centres.reshape(-1, 3)[:keep]
            vo1 = vels.reshape(-1, 3)[:keep]
            r1 = (radii.reshape(-1) + vp.uav_radius_m)[:keep]
            m1 = None if (mask is None or self.ignore_obstacles) else mask.reshape(-1)
            b0 = None if (self.ignore_obstacles or bmin is None) else bmin.reshape(-1, 3)[0]
            b1 = None if (self.ignore_obstacles or bmax is None) else bmax.reshape(-1, 3)[0]
            rv = np.broadcast_to(v, p.shape).reshape(-1, 3)
            rg = np.broadcast_to(goal, p.shape).reshape(-1, 3)
            margin = 2.0 * self.jacobian_step_m + 1.0
            res = np.empty_like(rows_p)
            for i in range(rows_p.shape[0]):
                res[i], nr = _field_single(
                    self.field,
                    rows_p[i],
                    rv[i],
                    rg[i],
                    c1,
                    vo1,
                    r1,
                    vp.v_max_m_s,
                    vp.a_max_m_s2,
                    m1,
                    b0,
                    b1,
                    vp.uav_radius_m,
                    margin,
                )
                if near_out is not None:
                    near_out[i] |= nr
            return res.reshape(p.shape)
        if self.ignore_obstacles:
            centres = centres[..., :0, :]
            vels = vels[..., :0, :]
            radii = radii[..., :0]
            mask = None
        return field_velocity(
            self.field,
            p,
            v,
            goal,
            centres,
            vels,
            radii + vp.uav_radius_m,
            v_max_m_s=vp.v_max_m_s,
            a_max_m_s2=vp.a_max_m_s2,
            mask=mask,
            box_min_m=None if self.ignore_obstacles else bmin,
            box_max_m=None if self.ignore_obstacles else bmax,
            wall_offset_m=vp.uav_radius_m,
            near_out=near_out,
            near_margin_m=2.0 * self.jacobian_step_m + 1.0,
        )

    def _goal_field_jv(self, p: FloatArray, v: FloatArray, goal: FloatArray) -> FloatArray:
        """Analytic J v of the (capped) goal field ``s(L) (G - P)``: ``-v`` where uncapped and
        ``-(v_max / L) (v - (u.v) u)`` where the speed is v_max (u = unit(G - P))."""
        to_goal = goal - p
        L = np.sqrt(_dot(to_goal, to_goal))
        u = to_goal / np.maximum(L, 1e-12)[:, None]
        vm = self.vehicle.v_max_m_s
        capped = vm < L
        if self.field.speed_law:
            capped = capped | (self.field.d_od_m < L)
        tang = v - _dot(u, v)[:, None] * u
        return np.where(capped[:, None], -(vm / np.maximum(L, 1e-12))[:, None] * tang, -v)

    def desired_velocity(
        self,
        p_m: FloatArray,
        v_m_s: FloatArray,
        centres_m: FloatArray,
        velocities_m_s: FloatArray,
        radii_m: FloatArray,
        mask: NDArray[np.bool_] | None = None,
    ) -> FloatArray:
        """Raw field output (no buffer, no state change)."""
        p, v, c, vo, r, mk = self._batch(p_m, v_m_s, centres_m, velocities_m_s, radii_m, mask)
        out = self._field(p, v, self.goal, c, vo, r, mk)
        return out[0] if self._single else out

    def _batch(
        self,
        p_m: FloatArray,
        v_m_s: FloatArray,
        centres_m: FloatArray,
        velocities_m_s: FloatArray,
        radii_m: FloatArray,
        mask: NDArray[np.bool_] | None,
    ) -> tuple[
        FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.bool_] | None
    ]:
        p = np.asarray(p_m, dtype=float)
        if p.ndim == 1:
            c = np.asarray(centres_m, dtype=float).reshape(1, -1, 3)
            vo = np.asarray(velocities_m_s, dtype=float).reshape(1, -1, 3)
            r = np.asarray(radii_m, dtype=float).reshape(1, -1)
            mk = None if mask is None else np.asarray(mask, dtype=bool).reshape(1, -1)
            return p[None], np.asarray(v_m_s, dtype=float)[None], c, vo, r, mk
        return (
            p,
            np.asarray(v_m_s, dtype=float),
            np.asarray(centres_m, dtype=float),
            np.asarray(velocities_m_s, dtype=float),
            np.asarray(radii_m, dtype=float),
            None if mask is None else np.asarray(mask, dtype=bool),
        )

    def _buffered(self, raw: FloatArray, v: FloatArray) -> FloatArray:
        m = self.field.buffer_size
        if m == 1:
            return raw
        if self._buf is None or self._buf.shape[1] != raw.shape[0]:
            self._init_buffer(v)
        assert self._buf is not None
        self._buf[self._buf_i] = raw
        self._buf_i = (self._buf_i + 1) % m
        return self._buf.mean(axis=0)

    def command(
        self,
        p_m: FloatArray,
        v_m_s: FloatArray,
        centres_m: FloatArray,
        velocities_m_s: FloatArray,
        radii_m: FloatArray,
        mask: NDArray[np.bool_] | None = None,
    ) -> FloatArray:
        """Commanded velocity for this control step (field + velocity buffer)."""
        if (
            self.scalar_fast_path
            and self._single
            and not self.ignore_obstacles
            and np.ndim(p_m) == 1
        ):
            # single-vehicle fast path straight to the scalar field
            vp = self.vehicle
            pa = np.asarray(p_m, dtype=float)
            va = np.asarray(v_m_s, dtype=float)
            raw, _ = _field_single(
                self.field,
                pa,
                va,
                self.goal[0],
                np.asarray(centres_m, dtype=float).reshape(-1, 3),
                np.asarray(velocities_m_s, dtype=float).reshape(-1, 3),
                np.asarray(radii_m, dtype=float).reshape(-1) + vp.uav_radius_m,
                vp.v_max_m_s,
                vp.a_max_m_s2,
                None if mask is None else np.asarray(mask, dtype=bool).reshape(-1),
                None if self.box_min is None else self.box_min[0],
                None if self.box_max is None else self.box_max[0],
                vp.uav_radius_m,
            )
            if self.field.buffer_size == 1:
                return raw
            return self._buffered(raw[None], va[None])[0]
        p, v, c, vo, r, mk = self._batch(p_m, v_m_s, centres_m, velocities_m_s, radii_m, mask)
        out = self._buffered(self._field(p, v, self.goal, c, vo, r, mk), v)
        return out[0] if self._single else out

    def acceleration(
        self,
        p_m: FloatArray,
        v_m_s: FloatArray,
        centres_m: FloatArray,
        velocities_m_s: FloatArray,
        radii_m: FloatArray,
        mask: NDArray[np.bool_] | None = None,
    ) -> FloatArray:
        """Tracking law ``u = kp (v_d - v) + kv J v`` with ``|u| <= a_max`` (reference 5).

        ``J v`` is the central difference of the raw field along ``v``:
        ``(f(p + delta v/|v|) - f(p - delta v/|v|)) |v| / (2 delta)``, delta = rho/100 -- the same
        second-order central-difference approximation as forming J column by column and
        multiplying by v, at 3 instead of 7 field evaluations. When every row is farther than
        ``rho + 2 delta + 1 m`` from every band the analytic Jacobian of the goal field is used.
        """
        from companion.avoidance.tracking import tracking_acceleration

        p, v, c, vo, r, mk = self._batch(p_m, v_m_s, centres_m, velocities_m_s, radii_m, mask)
        delta = self.jacobian_step_m
        spd = np.sqrt(_dot(v, v))
        dirn = v / np.maximum(spd, 1e-12)[..., None]
        B = p.shape[0]
        analytic_ok = self.field.goal_exponent == 0.0
        f0 = None
        if analytic_ok and not self._was_near:
            near = np.zeros(B, dtype=bool)
            f0 = self._field(p, v, self.goal, c, vo, r, mk, near_out=near)
            self._was_near = bool(np.any(near))
        if f0 is None or self._was_near:
            # numerical J v: one stacked call at p and p +- delta v/|v| (numpy call overhead
            # dominates at these sizes, so one call over 3B rows beats separate calls)
            p3 = np.stack([p, p + delta * dirn, p - delta * dirn])
            near3 = np.zeros(3 * B, dtype=bool)
            f3 = self._field(
                p3,
                v[None],
                self.goal[None],
                c[None],
                vo[None],
                r[None],
                None if mk is None else mk[None],
                near_out=near3,
            )
            self._was_near = bool(np.any(near3[:B]))
            f0 = f3[0]
            jv = (f3[1] - f3[2]) * (spd / (2.0 * delta))[..., None]
        else:
            # no band within reach of the probes: analytic Jacobian of the goal field
            jv = self._goal_field_jv(p, v, self.goal)
        vd = self._buffered(f0, v)
        u = tracking_acceleration(vd, v, jv, self.vehicle)
        return u[0] if self._single else u
