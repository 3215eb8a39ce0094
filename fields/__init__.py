"""fields: continuous divergence-free deformation fields and their integration.

Every field is ``v(x, t)`` with ``div v = 0`` exactly (analytically), evaluated together with its
analytic Jacobian by one numba kernel that reads the field as a flat parameter record, so sums,
scalings, time envelopes and ramps of fields are fields too.

>>> import numpy as np, fields
>>> f = fields.Twist() + 0.5 * fields.Translate(direction=(0, 0, 1))
>>> p = np.random.default_rng(0).uniform(-1, 1, (100, 3))
>>> q = fields.advect(f, p, 0.0, 0.1)

See ``docs/fields.md`` for the formulas, units, boundary behaviour and measured costs.
"""
from ._kernels import eval_point, make_work
from .advect import CHUNK, RK4_STABILITY_LIMIT, AdvectResult, advect
from .base import (BoxRamp, Envelope, Field, FieldProgram, PlaneRamp, Ramp, Sine, SphereRamp,
                   Term, TimeReversal, Window)
from .flows import ABC, CurlNoise, LeVeque, Rotation, TaylorGreen
from .tools import Bend, Spin, Translate, Twist, blend

__all__ = [
    "ABC", "AdvectResult", "Bend", "BoxRamp", "CHUNK", "CurlNoise", "Envelope", "Field",
    "FieldProgram", "LeVeque", "PlaneRamp", "RK4_STABILITY_LIMIT", "Ramp", "Rotation", "Sine",
    "Spin", "SphereRamp", "TaylorGreen", "Term", "TimeReversal", "Translate", "Twist", "Window",
    "advect", "blend", "eval_point", "make_work",
]
