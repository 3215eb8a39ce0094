"""The fixed false-colour scale of cost images (the seed paper's Figure 7).

One scale for every renderer: tets visited per ray by the tet walk and kd-tree nodes visited per
ray map through the same function with the same default range, so two cost images can be
compared by eye.  The scale is linear from 0 (dark blue) to ``vmax`` (dark red) through
matplotlib's "turbo" colour map (Mikhailov, "Turbo, An Improved Rainbow Colormap for
Visualization", Google AI Blog, 2019); values at or above ``vmax`` saturate at the top colour,
negative values (no data) are black.
"""
from __future__ import annotations

import numpy as np

#: Default top of the scale: 128 tets (or kd-tree nodes) per ray.  Fixed, so that images of
#: different frames and different accelerators share it.
DEFAULT_COST_VMAX = 128

_LUT = None


def _lut() -> np.ndarray:
    global _LUT
    if _LUT is None:
        from matplotlib import colormaps

        rgba = colormaps["turbo"](np.linspace(0.0, 1.0, 256))
        _LUT = np.round(rgba[:, :3] * 255.0).astype(np.uint8)
    return _LUT


def cost_to_rgb(values, vmax=DEFAULT_COST_VMAX) -> np.ndarray:
    """False-colour an array of per-ray costs on the fixed scale.

    Parameters
    ----------
    values : (...) int or float
        Tets or nodes visited per ray, e.g. an (h, w) image.
    vmax : float
        Cost that maps to the top colour (default ``DEFAULT_COST_VMAX``); larger values saturate.

    Returns
    -------
    rgb : (..., 3) uint8
        ``values = 0`` is the first colour of the map, ``values >= vmax`` the last; negative
        values and NaN are black.
    """
    v = np.asarray(values, dtype=np.float64)
    vmax = float(vmax)
    if not np.isfinite(vmax) or vmax <= 0:
        raise ValueError(f"vmax must be a positive number, got {vmax!r}")
    lut = _lut()
    idx = np.clip(np.nan_to_num(v, nan=0.0) / vmax, 0.0, 1.0) * (len(lut) - 1)
    out = lut[np.round(idx).astype(np.int64)]
    out[~(v >= 0)] = 0
    return out
