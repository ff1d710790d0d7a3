"""Velocity-field tracking for the double-integrator UAV (paper eq. 16) and controller factory.

Source: reference/cavf.md section 2.7 (u = k_p (h - V) + k_v dh/dt with dh/dt = (dh/dP) V,
Jacobian by central differences with step rho/100, input limit by radial scaling) and section 5
(the benchmark's common law ``u = 3 (v_d - v) + J v`` with ``|u| <= a_max`` for every method).
Deviation: the explicit time dependence dh/dt of moving obstacles is ignored, as in the
authors' code.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from companion.avoidance.params import MethodParams, VehicleParams
from companion.errors import CompanionError

__all__ = ["tracking_acceleration", "clip_norm", "Controller", "make_controller"]

FloatArray = NDArray[np.float64]


def clip_norm(x: FloatArray, limit: float) -> FloatArray:
    """Scale rows of ``x`` (last axis) radially so that ``|x| <= limit``."""
    nx = np.sqrt(np.einsum("...i,...i->...", x, x))
    return x * np.minimum(1.0, limit / np.maximum(nx, 1e-300))[..., None]


def tracking_acceleration(
    v_d_m_s: FloatArray, v_m_s: FloatArray, jv_m_s2: FloatArray, vehicle: VehicleParams
) -> FloatArray:
    """``u = kp (v_d - v) + kv (J v)``, radially limited to ``a_max`` (reference 2.7 / 5)."""
    u = vehicle.kp_1_s * (v_d_m_s - v_m_s) + vehicle.kv * jv_m_s2
    return clip_norm(u, vehicle.a_max_m_s2)


class Controller(Protocol):
    """What the simulator needs from a method: a batched acceleration law with row selection."""

    def acceleration(
        self,
        p_m: FloatArray,
        v_m_s: FloatArray,
        centres_m: FloatArray,
        velocities_m_s: FloatArray,
        radii_m: FloatArray,
        mask: NDArray[np.bool_] | None = None,
    ) -> FloatArray: ...

    def select(self, keep: NDArray[np.bool_]) -> None: ...


def make_controller(
    method: MethodParams,
    vehicle: VehicleParams,
    goal_m: FloatArray,
    box_min_m: FloatArray | None = None,
    box_max_m: FloatArray | None = None,
) -> Controller:
    """Controller of one benchmark row (``straight``, ``field`` = (E)CAVF, ``cbf``); the box,
    when given, is avoided as six walls by the methods that model walls."""
    from companion.avoidance.ecavf import FieldController

    if method.kind == "straight":
        return FieldController(method.field, vehicle, goal_m, ignore_obstacles=True)
    if method.kind == "field":
        return FieldController(
            method.field, vehicle, goal_m, box_min_m=box_min_m, box_max_m=box_max_m
        )
    if method.kind == "cbf":
        from companion.avoidance.cbf import CbfController

        return CbfController(
            method.cbf, method.field, vehicle, goal_m, box_min_m=box_min_m, box_max_m=box_max_m
        )
    raise CompanionError(f"unknown controller kind {method.kind!r}")
