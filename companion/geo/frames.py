"""Frame conversions: the one place where ENU, NED and WGS84 meet.

The planner works in a local ENU frame in metres whose origin is a world's geodetic origin
(lat, lon, AMSL altitude); MAVLink local positions are NED about the autopilot's EKF origin.
Conversions use pymap3d's tangent-plane transforms on the WGS84 ellipsoid. The planner's
frame is ENU east/north with z = AMSL *altitude* (:meth:`GeoOrigin.local_to_geodetic` /
:meth:`GeoOrigin.geodetic_to_local`); the pure ENU/NED methods are the tangent plane.
Altitudes are AMSL throughout (the DEM and MAVLink ``GLOBAL_POSITION_INT.alt`` are both MSL);
feeding AMSL into pymap3d's ellipsoidal ``h`` for both the point and the origin gives a ~1e-5
relative scale error, negligible at km scale (reference/autopilot-and-ecosystem.md section 7).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pymap3d

__all__ = ["GeoOrigin", "enu_to_ned", "ned_to_enu"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class GeoOrigin:
    """Geodetic origin of a local tangent frame: latitude/longitude in degrees, AMSL metres."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float

    def enu_to_geodetic(
        self, east_m: npt.ArrayLike, north_m: npt.ArrayLike, up_m: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Local ENU metres -> (lat_deg, lon_deg, alt_amsl_m)."""
        lat, lon, alt = pymap3d.enu2geodetic(
            np.asarray(east_m, float),
            np.asarray(north_m, float),
            np.asarray(up_m, float),
            self.lat_deg,
            self.lon_deg,
            self.alt_amsl_m,
        )
        return np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float)

    def geodetic_to_enu(
        self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, alt_amsl_m: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(lat_deg, lon_deg, alt_amsl_m) -> local ENU metres."""
        e, n, u = pymap3d.geodetic2enu(
            np.asarray(lat_deg, float),
            np.asarray(lon_deg, float),
            np.asarray(alt_amsl_m, float),
            self.lat_deg,
            self.lon_deg,
            self.alt_amsl_m,
        )
        return np.asarray(e, float), np.asarray(n, float), np.asarray(u, float)

    def local_to_geodetic(
        self, east_m: npt.ArrayLike, north_m: npt.ArrayLike, alt_amsl_m: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Planner frame (ENU east/north metres, z = AMSL altitude) -> (lat, lon, alt_amsl_m).

        The planner's z is an *altitude*, not the tangent plane's up: lat/lon come from the
        tangent plane at the origin's altitude and the altitude is passed through unchanged.
        (Feeding AMSL into the tangent plane's up would add the Earth's curvature drop,
        d^2 / 2R = 1.3 m at 4 km, to every altitude.) Autopilots treat local z the same way.
        """
        e = np.asarray(east_m, float)
        n = np.asarray(north_m, float)
        lat, lon, _ = pymap3d.enu2geodetic(
            e, n, np.zeros_like(e), self.lat_deg, self.lon_deg, self.alt_amsl_m
        )
        alt = np.asarray(alt_amsl_m, float) + np.zeros_like(e)
        return np.asarray(lat, float), np.asarray(lon, float), alt

    def geodetic_to_local(
        self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, alt_amsl_m: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(lat, lon, alt_amsl_m) -> planner frame (east, north metres, z = AMSL altitude);
        the inverse of :meth:`local_to_geodetic`."""
        lat = np.asarray(lat_deg, float)
        lon = np.asarray(lon_deg, float)
        # the tangent-plane point (up = 0) above/below this lat/lon: one Newton step on the
        # ellipsoidal height makes up vanish (exact to ~1e-9 m at 10 km)
        h = np.full_like(lat, self.alt_amsl_m)
        for _ in range(2):
            e, n, u = pymap3d.geodetic2enu(lat, lon, h, self.lat_deg, self.lon_deg, self.alt_amsl_m)
            h = h - np.asarray(u, float)
        alt = np.asarray(alt_amsl_m, float) + np.zeros_like(lat)
        return np.asarray(e, float), np.asarray(n, float), alt

    def ned_to_geodetic(
        self, north_m: npt.ArrayLike, east_m: npt.ArrayLike, down_m: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Local NED metres -> (lat_deg, lon_deg, alt_amsl_m)."""
        return self.enu_to_geodetic(east_m, north_m, -np.asarray(down_m, float))

    def geodetic_to_ned(
        self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, alt_amsl_m: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(lat_deg, lon_deg, alt_amsl_m) -> local NED metres."""
        e, n, u = self.geodetic_to_enu(lat_deg, lon_deg, alt_amsl_m)
        return n, e, -u


def enu_to_ned(v_enu: npt.ArrayLike) -> FloatArray:
    """Swap a vector (or ``(..., 3)`` array) from ENU to NED: (e, n, u) -> (n, e, -u)."""
    v = np.asarray(v_enu, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v_ned: npt.ArrayLike) -> FloatArray:
    """Swap a vector (or ``(..., 3)`` array) from NED to ENU: (n, e, d) -> (e, n, -d)."""
    v = np.asarray(v_ned, dtype=float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)
