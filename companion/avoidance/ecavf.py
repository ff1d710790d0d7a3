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
   and ``P_e - P`` inside ``D_od``. With p = 0, a v_max cap and ``D_od = v_max * 1 s`` this equals
   the CAVF goal field; it differs only for other ``D_od``.

Speed cap (reference/cavf.md 3.6): ``v_d = sigma * h_static + m`` with
``sigma = min(1, max(0, v_max - |m|) / |h_static|)``, ``h_static = sum_j w_j R_j[gamma_j L n_j +
(P_e - P)]`` and ``m = sum_j w_j (gamma_j V_b,j' + rv term_j)``, so at a boundary
``v_d . n >= max(0, V_b . n)`` survives the cap.

Project improvements (``ecavf-plus`` row; off in the paper's rows):

* ``rho_horizon_s``: per-obstacle influence distance ``rho_i = min(rho + T_h * c_i, rho_max)``
  with ``c_i = max(0, -(V - V_b,i) . n_i)`` the closing speed; lambda and b scale with rho_i
  (reference 2.9). A fast head-on mover enters the band seconds earlier, which the 10 m/s^2
  acceleration limit needs.
* ``braking_inflation`` (reference 2.8, also in the CAVF row): ``rho1_eff = max(rho1 - c^2/(2 a_max),
  eps)``.

Obstacles are spheres (centre, velocity, radius, optional radius rate); radii passed here must
already include the UAV radius. Everything is vectorised over obstacles and batch rows; shapes:
``p, v, goal`` (..., 3); ``centres, velocities`` (..., N, 3); ``radii`` (..., N).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.avoidance.cavf import (
    beta,
    gamma_x,
    inverse_distance_weights,
    moving_boundary_term,
    rotate_towards_normal,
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
) -> FloatArray:
    """Desired velocity (..., 3) of the (E)CAVF for UAV state ``(p, v)`` and the obstacles.

    ``mask`` (..., N) marks the detected obstacles (others are ignored). ``v`` enters only through
    the braking inflation, ``rho_horizon_s`` and the relative-velocity factor. With
    ``box_min_m``/``box_max_m`` the six box walls are added as planar obstacles (reference 2.6),
    their distance reduced by ``wall_offset_m`` (the UAV radius).
    """
    p = np.asarray(p_m, dtype=float)
    v = np.asarray(v_m_s, dtype=float)
    goal = np.asarray(goal_m, dtype=float)
    c = np.asarray(centres_m, dtype=float)
    vo = np.asarray(velocities_m_s, dtype=float)
    r = np.asarray(radii_m, dtype=float)
    to_goal = goal - p
    L = np.sqrt(_dot(to_goal, to_goal))
    # ---- goal field outside every band (p = 0 or eq. 50), capped at v_max
    if fp.speed_law:
        far = L > fp.d_od_m
        scale = np.where(far, v_max_m_s / np.maximum(L, 1e-12), 1.0)
        goal_v = to_goal * np.minimum(scale, v_max_m_s / np.maximum(L, 1e-12))[..., None]
    else:
        s = L ** (-fp.goal_exponent) if fp.goal_exponent != 0.0 else np.ones_like(L)
        gv = to_goal * s[..., None]
        gn = np.sqrt(_dot(gv, gv))
        goal_v = gv * np.minimum(1.0, v_max_m_s / np.maximum(gn, 1e-12))[..., None]
    # ---- sphere geometry (closed form), vectorised over obstacles
    d = p[..., None, :] - c
    dist = np.sqrt(_dot(d, d))
    n = d / np.maximum(dist, 1e-12)[..., None]
    rho1 = dist - r
    lead = n.shape[:-2]
    vo = np.broadcast_to(vo, n.shape)
    c = np.broadcast_to(c, n.shape)
    v_b = vo if radius_rates_m_s is None else vo + np.asarray(radius_rates_m_s)[..., None] * n
    if mask is not None:
        mask = np.broadcast_to(mask, rho1.shape)
    if box_min_m is not None and box_max_m is not None:
        # reference/cavf.md 2.6: the box walls as (flat) obstacles. Planes: rho1 = distance to
        # the wall minus the UAV radius, n = inward normal, centre = face centre, V_b = 0.
        bmin = np.asarray(box_min_m, dtype=float)
        bmax = np.asarray(box_max_m, dtype=float)
        mid = 0.5 * (bmin + bmax)
        pw = np.broadcast_to(p, lead + (3,))
        rho_w = np.concatenate([pw - bmin, bmax - pw], axis=-1) - wall_offset_m
        eye = np.eye(3)
        n_w = np.broadcast_to(np.concatenate([eye, -eye]), lead + (6, 3))
        cw = np.broadcast_to(mid, lead + (3,))[..., None, :] * (1.0 - np.concatenate([eye, eye]))
        cw = cw + np.concatenate(
            [
                np.broadcast_to(bmin, lead + (3,))[..., None, :] * eye,
                np.broadcast_to(bmax, lead + (3,))[..., None, :] * eye,
            ],
            axis=-2,
        )
        zw = np.zeros(lead + (6, 3))
        n = np.concatenate([n, n_w], axis=-2)
        rho1 = np.concatenate([rho1, rho_w], axis=-1)
        d = np.concatenate([d, n_w * rho_w[..., None]], axis=-2)
        dist = np.concatenate([dist, rho_w], axis=-1)
        c = np.concatenate([c, cw], axis=-2)
        vo = np.concatenate([vo, zw], axis=-2)
        v_b = np.concatenate([v_b, zw], axis=-2)
        if mask is not None:
            mask = np.concatenate([mask, np.ones(lead + (6,), dtype=bool)], axis=-1)
    if n.shape[-2] == 0:
        return goal_v
    closing = np.maximum(-_dot(v[..., None, :] - v_b, n), 0.0)
    rho_i = fp.rho_m + fp.rho_horizon_s * closing if fp.rho_horizon_s > 0.0 else None
    if rho_i is not None:
        rho_i = np.minimum(rho_i, fp.rho_max_m)
        rho_arr: FloatArray | float = rho_i
    else:
        rho_arr = fp.rho_m
    if fp.braking_inflation:
        rho1e = np.maximum(rho1 - closing * closing / (2.0 * a_max_m_s2), fp.min_distance_m)
    else:
        rho1e = np.maximum(rho1, fp.min_distance_m)
    in_band = rho1e < rho_arr
    if mask is not None:
        in_band &= mask
    any_band = in_band.any(axis=-1)
    if not np.any(any_band):
        return goal_v
    lam = fp.lambda_over_rho * np.asarray(rho_arr)
    bb = fp.b_over_rho2 * np.asarray(rho_arr) ** 2
    x = gamma_x(rho1e, rho_arr)
    y = lam * x
    g = np.where(in_band, 0.5 + y / np.sqrt(1.0 + 4.0 * y * y), 0.0)
    be = beta(x, bb)
    cg = goal[..., None, :] - c
    a_hat = cg / np.maximum(np.sqrt(_dot(cg, cg)), 1e-12)[..., None]
    if fp.goal_exponent != 0.0:
        sL = (L ** (-fp.goal_exponent))[..., None, None]
    else:
        sL = 1.0
    bracket = (g * L[..., None])[..., None] * n + to_goal[..., None, :]
    h_static = sL * rotate_towards_normal(bracket, a_hat, n, be)
    m = g[..., None] * moving_boundary_term(v_b, n)
    if fp.relative_velocity:
        k = relative_velocity_factor(
            v, vo, n, v_floor_m_s=fp.rv_min_uav_speed_m_s, k_max=fp.rv_k_max
        )
        vo1 = _dot(vo, n)
        if fp.rv_gate == "obstacle":
            gate = vo1 > 0.0
        else:
            gate = (vo1 - _dot(v[..., None, :], n)) > 0.0
        amp = k * fp.rv_speed_m_s * (gate & in_band)
        if fp.rv_gamma_scaled:
            amp = amp * g
        m = m + amp[..., None] * n
    if fp.hybrid_weights:
        spd = np.sqrt(_dot(vo, vo))
        cos_t = _dot(vo, d) / np.maximum(spd * dist, 1e-12)
        cos_t = np.where(spd > 1e-9, cos_t, fp.cos_floor)
        w = hybrid_weights(
            rho1e,
            in_band,
            cos_t,
            a1=fp.a1,
            a2=fp.a2,
            cos_floor=fp.cos_floor,
            motion=fp.motion_weights,
        )
    else:
        w = inverse_distance_weights(rho1e, in_band)
    hs = np.einsum("...j,...ji->...i", w, h_static)
    mt = np.einsum("...j,...ji->...i", w, m)
    hs_n = np.sqrt(_dot(hs, hs))
    mt_n = np.sqrt(_dot(mt, mt))
    sigma = np.minimum(1.0, np.maximum(0.0, v_max_m_s - mt_n) / np.maximum(hs_n, 1e-12))
    v_band = sigma[..., None] * hs + mt
    return np.where(any_band[..., None], v_band, goal_v)


class FieldController:
    """Stateful (E)CAVF controller for a batch of B UAVs (B = 1 for a single vehicle).

    Per control step call :meth:`command` (desired velocity, updates the velocity buffer) or
    :meth:`acceleration` (the tracking law of reference/cavf.md 5 on top of it). Obstacles are
    given per call as arrays: ``centres_m`` (B, N, 3) or (N, 3), ``velocities_m_s`` likewise,
    ``radii_m`` (B, N) or (N,) (*un-inflated*: the UAV radius is added here) and an optional
    detection ``mask``.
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
    ) -> None:
        self.field = field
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
    ) -> FloatArray:
        vp = self.vehicle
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
            box_min_m=None if self.ignore_obstacles else self.box_min,
            box_max_m=None if self.ignore_obstacles else self.box_max,
            wall_offset_m=vp.uav_radius_m,
        )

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
        multiplying by v, at 3 instead of 7 field evaluations.
        """
        from companion.avoidance.tracking import tracking_acceleration

        p, v, c, vo, r, mk = self._batch(p_m, v_m_s, centres_m, velocities_m_s, radii_m, mask)
        delta = self.jacobian_step_m
        spd = np.sqrt(_dot(v, v))
        dirn = v / np.maximum(spd, 1e-12)[..., None]
        p3 = np.stack([p, p + delta * dirn, p - delta * dirn])
        f3 = self._field(
            p3,
            v[None],
            self.goal[None],
            c[None],
            vo[None],
            r[None],
            None if mk is None else mk[None],
        )
        vd = self._buffered(f3[0], v)
        jv = (f3[1] - f3[2]) * (spd / (2.0 * delta))[..., None]
        u = tracking_acceleration(vd, v, jv, self.vehicle)
        return u[0] if self._single else u
