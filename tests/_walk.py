"""Shared helpers of the walk's tests: one frame of a mesh's points in a given precision, the
start tets of ray origins, and the culls the tests trace with."""
from __future__ import annotations

import numpy as np

from deformtet.accel import tetwalk as tr
from deformtet.accel.locate import origin_tets
from deformtet.accel.topology import layout
from deformtet.accel.walkframe import WalkFrame

#: Every ray walked to its end: no early-exit masks and no k-DOP cull.
TO_THE_END = tr.Culls(masks=tr.OFF, kdop=tr.OFF)


def walk_frame(mesh, precision="float64") -> WalkFrame:
    """The frame of ``mesh``'s current points traced in ``precision`` exactly as asked: float32
    rounds the layout's points without :func:`check_float32` (the raw float32 walk of them)."""
    lay = layout(mesh)
    pts64 = lay.points(mesh, "float64")
    pts = pts64 if precision == "float64" else lay.points(mesh, "float32")
    return WalkFrame(lay, pts64, pts, precision, "", 0.0)


def start_tets(frame: WalkFrame, origins, hint=None) -> np.ndarray:
    """The layout tet of every ray origin ((n, 3) or (3,) for one)."""
    o = np.ascontiguousarray(np.asarray(origins, np.float64).reshape(-1, 3))
    return origin_tets(frame.layout, frame.pts64, o, hint)[0]
