"""Deformation tools with a region of influence (von Funck, Theisel, Seidel 2006).

W. von Funck, H. Theisel, H.-P. Seidel, "Vector Field Based Shape Deformations", ACM Trans.
Graph. 25(3) (SIGGRAPH 2006), 1118-1125. A tool is ``v = grad p x grad q`` with two scalar
functions: such a field is divergence-free for ANY smooth ``p`` and ``q`` (it is
``curl(p grad q)``). Locality comes from blending ``p`` with a radial function ``b(r)``:

- inner region ``r <= r_i``: ``b = 1``, the tool acts fully;
- intermediate region: ``b = 1 - S((r - r_i) / (r_o - r_i))`` with the quintic smoothstep
  ``S(s) = 6 s^5 - 15 s^4 + 10 s^3`` (``S'`` and ``S''`` vanish at both ends);
- outer region ``r >= r_o``: ``b = 0`` and ``v = 0`` exactly.

``v`` involves ``b'`` and ``J`` involves ``b''``; both vanish at ``r_i`` and ``r_o``, so the
velocity is C1 everywhere (a cubic ``3s^2 - 2s^3`` blend would make ``J`` jump at both radii,
leaving ``v`` only Lipschitz). Here ``r = |x - c| / r_o`` measures distance to the tool center,
and the tool region is the ball of radius ``radius = r_o``.

Units: ``strength`` is a rate (1 / time). Points outside the ball never move, so a tool whose
ball does not reach the domain box leaves the box and its corners fixed bit for bit.
"""
from __future__ import annotations

import numpy as np

from . import _kernels as K
from .base import Field, Term, _finite, _positive, _vec3, frame_from_axis, frame_from_two


def _ratio(radius, inner_radius):
    radius = _positive(radius, "radius")
    inner = 0.5 * radius if inner_radius is None else float(inner_radius)
    if not (0.0 <= inner < radius):
        raise ValueError(f"inner_radius must satisfy 0 <= inner_radius < radius={radius}, "
                         f"got {inner_radius}")
    return radius, inner / radius


class _Tool(Field):
    _kind = 0

    def __init__(self, frame, center, radius, inner_radius, strength, center_velocity):
        radius, ri = _ratio(radius, inner_radius)
        self.center = _vec3(center, "center")
        self.radius = radius
        self.inner_radius = ri * radius
        self.strength = _finite(strength, "strength")
        self.center_velocity = _vec3(center_velocity, "center_velocity")
        self.frame = frame
        super().__init__([Term(self._kind, self.strength, tuple(self.center), radius,
                               tuple(frame.reshape(-1)), (ri,), tuple(self.center_velocity))])


class Translate(_Tool):
    """Translate the inner ball along ``direction`` (vFTS06 translation tool).

    Local coordinates ``y = F (x - c) / r_o`` with ``F`` a right-handed frame whose third axis is
    the direction ``d``; ``p = b(|y|) y_0``, ``q = y_1``, so

        v = strength * r_o * grad_y p x grad_y q = strength * r_o * (b d + y_0 grad b x e_1)

    (world axes). Inside ``inner_radius`` the velocity is exactly ``strength * radius * d``.

    Parameters
    ----------
    direction : (3,) float, default (1, 0, 0)
    center : (3,) float, default origin
    radius : float, default 1.0
        Outer radius ``r_o`` (no motion outside).
    inner_radius : float, default radius / 2
    strength : float, default 0.5
        Core speed in radii per unit time.
    center_velocity : (3,) float, default 0
        The tool itself moves: its center is ``center + t * center_velocity``. With
        ``center_velocity = strength * radius * direction`` the tool carries its core along.
    """

    _kind = K.K_TRANSLATE

    def __init__(self, direction=(1.0, 0.0, 0.0), center=(0.0, 0.0, 0.0), radius=1.0,
                 inner_radius=None, strength=0.5, center_velocity=(0.0, 0.0, 0.0)):
        self.direction = _vec3(direction, "direction", unit=True)
        super().__init__(frame_from_axis(self.direction), center, radius, inner_radius,
                         strength, center_velocity)


class Spin(_Tool):
    """Rigidly rotate the inner ball about ``axis`` (vFTS06 rotation tool).

    ``p = b(|y|) y_2``, ``q = (y_0^2 + y_1^2) / 2`` in the frame whose third axis is ``axis``:
    inside ``inner_radius`` ``v = strength * axis x (x - c)`` (angular velocity ``strength``).
    Parameters as :class:`Translate` with ``axis`` (default (0, 0, 1)) and strength in rad / time
    (default 1.0).
    """

    _kind = K.K_SPIN

    def __init__(self, axis=(0.0, 0.0, 1.0), center=(0.0, 0.0, 0.0), radius=1.0,
                 inner_radius=None, strength=1.0, center_velocity=(0.0, 0.0, 0.0)):
        self.axis = _vec3(axis, "axis", unit=True)
        super().__init__(frame_from_axis(self.axis), center, radius, inner_radius, strength,
                         center_velocity)


class Twist(_Tool):
    """Twist about ``axis``: the rotation rate grows linearly along the axis.

    ``p = b(|y|) y_2^2 / 2``, ``q = (y_0^2 + y_1^2) / 2``; inside ``inner_radius``

        v = strength * (h / r_o) * axis x (x - c),   h = axis . (x - c),

    so the slices above and below the center rotate in opposite senses (angular velocity
    ``strength`` at height ``h = radius``). A vFTS06 tool (``grad p x grad q`` with a blended
    ``p``); the linear rate profile is the twist of Barr, "Global and local deformations of
    solid primitives" (SIGGRAPH 1984). Parameters as :class:`Spin` (default strength 1.0).
    """

    _kind = K.K_TWIST

    def __init__(self, axis=(0.0, 0.0, 1.0), center=(0.0, 0.0, 0.0), radius=1.0,
                 inner_radius=None, strength=1.0, center_velocity=(0.0, 0.0, 0.0)):
        self.axis = _vec3(axis, "axis", unit=True)
        super().__init__(frame_from_axis(self.axis), center, radius, inner_radius, strength,
                         center_velocity)


class Bend(_Tool):
    """Bend a bar lying along ``axis`` towards ``direction``.

    Frame: ``u`` = ``axis`` (the bar), ``d`` = ``direction`` made orthogonal to ``u``,
    ``a = u x d`` (the bending axis); ``s = u . y``, ``h = d . y``. With ``p = b(|y|) (a . y)``
    and ``q = s^3 / 6 + s h^2 / 2``, inside ``inner_radius``

        v = strength * r_o * ( (s^2 + h^2) / 2 * d  -  s h * u ),

    the incompressible bending flow whose neutral line ``h = 0`` deflects as the parabola
    ``s^2 / 2`` while each cross-section ``s = const`` turns about ``a`` at the rate
    ``strength * s`` (linearised Euler-Bernoulli bending, with the ``h^2 / 2`` term that makes it
    divergence-free). A vFTS06 tool (``grad p x grad q`` with a blended ``p``).

    Parameters as :class:`Translate`, with ``axis`` default (1, 0, 0), ``direction`` default
    (0, 0, 1) and strength default 0.5.
    """

    _kind = K.K_BEND

    def __init__(self, axis=(1.0, 0.0, 0.0), direction=(0.0, 0.0, 1.0), center=(0.0, 0.0, 0.0),
                 radius=1.0, inner_radius=None, strength=0.5, center_velocity=(0.0, 0.0, 0.0)):
        frame = frame_from_two(axis, direction)
        self.axis = frame[0]
        self.direction = frame[1]
        super().__init__(frame, center, radius, inner_radius, strength, center_velocity)


def blend(r, inner=0.5, outer=1.0):
    """The vFTS06 region-of-influence weight ``b(r)`` (numpy), with ``b'`` and ``b''``.

    Parameters
    ----------
    r : (n,) float64
        Distances to the tool center.

    Returns
    -------
    b, db, ddb : (n,) float64
    """
    r = np.asarray(r, dtype=np.float64)
    w = outer - inner
    s = np.clip((r - inner) / w, 0.0, 1.0)
    S = s ** 3 * (10 - 15 * s + 6 * s * s)
    dS = 30 * s * s * (s - 1) ** 2
    ddS = 60 * s * (2 * s - 1) * (s - 1)
    return 1.0 - S, -dS / w, -ddS / (w * w)
