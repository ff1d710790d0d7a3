"""companion.geo: frames (ENU/NED <-> WGS84, :mod:`companion.geo.frames`) and terrain (DEM grid
plus Peak mountains of eq. 1 with vectorised nearest_spso / bilinear lookup,
:mod:`companion.geo.terrain`). Import the submodules directly."""
