"""One fixed false-colour scale for cost images (tets visited, kd-tree nodes visited).

Both renderers' cost images use the same scale, so they can be compared side by side as in the
seed paper's Figure 7: 0 is dark blue, ``DEFAULT_COST_MAX`` and above is dark red.
"""
from __future__ import annotations

import numpy as np

#: The top of the fixed scale (visits per ray).
DEFAULT_COST_MAX = 200.0

# a perceptually ordered ramp (dark blue -> cyan -> yellow -> red), 6 control points
_STOPS = np.array([[0.05, 0.03, 0.35], [0.10, 0.35, 0.85], [0.10, 0.80, 0.85],
                   [0.95, 0.90, 0.20], [0.95, 0.35, 0.10], [0.55, 0.00, 0.05]])


def cost_to_rgb(values, vmax: float = DEFAULT_COST_MAX) -> np.ndarray:
    """Map costs to colours on the fixed scale.

    Parameters
    ----------
    values : (...) array of float or int
        Visits per ray (tets or nodes).
    vmax : float
        Top of the scale.

    Returns
    -------
    (..., 3) uint8
    """
    v = np.clip(np.asarray(values, dtype=np.float64) / float(vmax), 0.0, 1.0)
    x = v * (len(_STOPS) - 1)
    i = np.minimum(x.astype(np.int64), len(_STOPS) - 2)
    f = (x - i)[..., None]
    rgb = _STOPS[i] * (1 - f) + _STOPS[i + 1] * f
    return (rgb * 255.0 + 0.5).astype(np.uint8)
