"""Global divergence-free flows: rigid rotation, LeVeque, ABC, Taylor-Green, curl noise.

Each is written as ``v = curl A`` with an analytic vector potential ``A`` (so that a ramp can be
applied to ``A`` and keep ``div v = 0``). Local coordinates are ``y = F (x - c) / L`` with the
field's center ``c``, length ``L`` (from ``radius``) and frame ``F``; ``strength`` is a rate.

Boundary behaviour. These flows are not compactly supported (LeVeque's is: it vanishes outside
its cell). On their own they move the domain box: the rotation turns it rigidly (still a valid
mesh), ABC / Taylor-Green / curl noise shear it. To keep a domain box fixed, ramp the POTENTIAL
to zero on it: ``flow.ramped(BoxRamp(lo, hi, width))``: ``curl(phi A) = phi curl A + grad phi x
A`` is divergence-free, vanishes with its Jacobian on the box faces (the quintic ramp has zero
first and second derivative there) and equals the flow deeper than ``width`` inside.
:class:`CurlNoise` is ramped on its box by default.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import _kernels as K
from .base import (BoxRamp, Field, Term, TimeReversal, _finite, _positive, _vec3,
                   frame_from_axis)


class Rotation(Field):
    """Rigid rotation about an axis through ``center``: ``v = strength * axis x (x - c)``.

    Potential ``A = -(strength / 2) |P (x - c)|^2 axis`` with ``P`` the projection orthogonal to
    the axis. The field is linear, so the exact flow maps tets to tets and never inverts one; RK4
    maps ``x - c`` by the degree-4 Taylor polynomial of ``exp(h W)`` (``W`` the rotation
    generator), which scales every volume by ``|P4(i theta)|^2 = 1 - theta^6 / 72 + theta^8 /
    576`` per step, ``theta = strength * h`` (the test's "known factor").

    Parameters
    ----------
    axis : (3,) float, default (0, 0, 1)
    center : (3,) float, default origin
    strength : float, default 1.0
        Angular velocity in rad / time (a full turn takes ``2 pi / strength``).
    """

    def __init__(self, axis=(0.0, 0.0, 1.0), center=(0.0, 0.0, 0.0), strength=1.0):
        self.axis = _vec3(axis, "axis", unit=True)
        self.center = _vec3(center, "center")
        self.strength = _finite(strength, "strength")
        super().__init__([Term(K.K_ROTATION, self.strength, tuple(self.center), 1.0,
                               tuple(frame_from_axis(self.axis).reshape(-1)), (),
                               jmax=math.sqrt(2.0))])


class LeVeque(Field):
    """The LeVeque / Enright 3D deformation flow on a cube, reversed at half period.

    On the unit cube, u = (x, y, z) in [0, 1]^3:

        v(u, t) = cos(pi t / T) * ( 2 sin^2(pi x) sin(2 pi y) sin(2 pi z),
                                     -sin(2 pi x) sin^2(pi y) sin(2 pi z),
                                     -sin(2 pi x) sin(2 pi y) sin^2(pi z) )

    R. J. LeVeque, "High-resolution conservative algorithms for advection in incompressible
    flow", SIAM J. Numer. Anal. 33 (1996); used with ``T = 3`` as the 3D deformation test by
    D. Enright, R. Fedkiw, J. Ferziger, I. Mitchell, "A hybrid particle level set method for
    improved interface capturing", J. Comput. Phys. 183 (2002). Potential:
    ``A = (1 / pi) (0, -sin^2(pi x) sin(2 pi y) sin^2(pi z), sin^2(pi x) sin^2(pi y) sin(2 pi z))``.

    The cube here is ``[c - radius, c + radius]^3`` (``L = 2 radius``; velocity scaled by ``L``
    so the flow pattern is the same at every size). The velocity vanishes on the cube's faces
    and is zero outside: continuous everywhere, but its tangential Jacobian jumps across the
    faces (no point crosses them: they are invariant). At ``t = T`` every point is back where it
    started (exactly for the flow; the integrator's error is what a test measures).

    Parameters
    ----------
    center : (3,) float, default origin
    radius : float, default 1.0
        Half the cube side.
    period : float, default 3.0
        ``T``: maximal deformation at ``T / 2``, back to the start at ``T``.
    strength : float, default 1.0
        1 reproduces the published field on a unit cube.
    """

    def __init__(self, center=(0.0, 0.0, 0.0), radius=1.0, period=3.0, strength=1.0):
        self.center = _vec3(center, "center")
        self.radius = _positive(radius, "radius")
        self.period = _positive(period, "period")
        self.strength = _finite(strength, "strength")
        super().__init__([Term(K.K_LEVEQUE, self.strength, tuple(self.center), 2.0 * self.radius,
                               envelopes=(TimeReversal(self.period),))])


class ABC(Field):
    """Arnold-Beltrami-Childress flow.

        u(z) = (A sin z_2 + C cos z_1,  B sin z_0 + A cos z_2,  C sin z_1 + B cos z_0)

    with ``z = pi (x - c) / radius`` (one period cell is ``[c - radius, c + radius]^3``) and
    ``v = strength * (radius / pi) * u``. A Beltrami field (``curl u = u``), so ``u`` is its own
    vector potential; ``|J|_F = strength * sqrt(A^2 + B^2 + C^2)`` everywhere. V. I. Arnold,
    "Sur la topologie des ecoulements stationnaires des fluides parfaits", C. R. Acad. Sci.
    Paris 261 (1965); T. Dombre et al., "Chaotic streamlines in the ABC flows", J. Fluid Mech.
    167 (1986) (the default ``A, B, C = sqrt 3, sqrt 2, 1``).

    It is a sum of three shears (each depends on one coordinate and moves the other two), each
    integrable exactly: ``fields.advect(..., method="split")`` composes them (volume-preserving).

    Parameters
    ----------
    A, B, C : float, defaults sqrt(3), sqrt(2), 1
    center : (3,) float, default origin
    radius : float, default 1.0
    strength : float, default 1.0
    """

    def __init__(self, A=math.sqrt(3.0), B=math.sqrt(2.0), C=1.0, center=(0.0, 0.0, 0.0),
                 radius=1.0, strength=1.0):
        self.coefficients = (_finite(A, "A"), _finite(B, "B"), _finite(C, "C"))
        self.center = _vec3(center, "center")
        self.radius = _positive(radius, "radius")
        self.strength = _finite(strength, "strength")
        jmax = math.sqrt(sum(c * c for c in self.coefficients))
        super().__init__([Term(K.K_ABC, self.strength, tuple(self.center), self.radius,
                               params=self.coefficients, jmax=jmax)])


class TaylorGreen(Field):
    """Taylor-Green vortex (the initial field of the Taylor-Green problem).

        u(z) = (sin z_0 cos z_1 cos z_2,  -cos z_0 sin z_1 cos z_2,  0)

    with ``z = pi (x - c) / radius`` and ``v = strength * (radius / pi) * u``. Potential
    ``A = (0, 0, sin z_0 sin z_1 cos z_2)``. G. I. Taylor, A. E. Green, "Mechanism of the
    production of small eddies from large ones", Proc. R. Soc. Lond. A 158 (1937). The normal
    velocity vanishes on the planes ``z_0 = k pi`` and ``z_1 = k pi`` (the cell walls), but the
    tangential velocity does not.

    Parameters
    ----------
    center : (3,) float, default origin
    radius : float, default 1.0
    strength : float, default 1.0
    """

    def __init__(self, center=(0.0, 0.0, 0.0), radius=1.0, strength=1.0):
        self.center = _vec3(center, "center")
        self.radius = _positive(radius, "radius")
        self.strength = _finite(strength, "strength")
        super().__init__([Term(K.K_TAYLOR_GREEN, self.strength, tuple(self.center),
                               self.radius)])


class CurlNoise(Field):
    """Curl noise: ``v = curl psi`` of a smooth random vector potential, ramped at its box.

    R. Bridson, J. Hourihan, M. Nordenstam, "Curl-noise for procedural fluid flow", ACM Trans.
    Graph. 26(3) (SIGGRAPH 2007). The potential here is a random-phase Fourier (spectral) noise,
    C-infinity with exact derivatives:

        psi(y) = sum_m a_m sin(k_m . y + phi_m + omega_m t),   y = (x - c) / radius

    with ``n_modes`` wave vectors of length ``2 pi frequency (1 + 0.25 g)`` in random
    directions (``g`` uniform in [-1, 1]), Gaussian amplitudes ``a_m`` normalised so the RMS of
    ``|J|_F`` is ``strength``, and phases drifting at ``omega_m = 2 pi evolution * g'``.
    As in Bridson et al., the POTENTIAL is multiplied by a ramp that vanishes on a boundary:
    by default the box ``[c - radius, c + radius]^3`` with ramp width ``radius / 4`` (pass
    ``bounds=None`` for the unramped global field, or other ``(lo, hi)``).

    Parameters
    ----------
    center : (3,) float, default origin
    radius : float, default 1.0
    strength : float, default 1.0
    frequency : float, default 1.0
        Wavelengths per radius.
    n_modes : int, default 16
    evolution : float, default 0.0
        Phase drift rate (cycles per unit time; 0 = frozen noise).
    seed : int, default 0
    bounds : ((3,), (3,)) or None or "default"
    ramp_width : float, default radius / 4
    """

    def __init__(self, center=(0.0, 0.0, 0.0), radius=1.0, strength=1.0, frequency=1.0,
                 n_modes=16, evolution=0.0, seed=0, bounds="default", ramp_width=None):
        self.center = _vec3(center, "center")
        self.radius = _positive(radius, "radius")
        self.strength = _finite(strength, "strength")
        self.frequency = _positive(frequency, "frequency")
        n_modes = int(n_modes)
        if n_modes < 1:
            raise ValueError(f"n_modes must be >= 1, got {n_modes}")
        rng = np.random.default_rng(seed)
        d = rng.normal(size=(n_modes, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        kmag = 2.0 * math.pi * self.frequency * (1.0 + 0.25 * rng.uniform(-1.0, 1.0, n_modes))
        k = d * kmag[:, None]
        a = rng.normal(size=(n_modes, 3))
        phase = rng.uniform(0.0, 2.0 * math.pi, n_modes)
        omega = 2.0 * math.pi * float(evolution) * rng.uniform(-1.0, 1.0, n_modes)
        # E |J|_F^2 = 1/2 sum_m |k_m x a_m|^2 |k_m|^2
        norm = math.sqrt(0.5 * float((np.sum(np.cross(k, a) ** 2, axis=1) * kmag ** 2).sum()))
        a /= norm
        modes = np.column_stack([k, a, phase, omega])
        self.modes = modes
        jmax = float((np.linalg.norm(np.cross(k, a), axis=1) * kmag).sum())
        term = Term(K.K_CURL_NOISE, self.strength, tuple(self.center), self.radius,
                    params=(float(n_modes), *modes.reshape(-1)), jmax=jmax)
        if isinstance(bounds, str) and bounds == "default":
            bounds = (self.center - self.radius, self.center + self.radius)
        ramps = ()
        if bounds is not None:
            lo, hi = bounds
            w = 0.25 * self.radius if ramp_width is None else _positive(ramp_width, "ramp_width")
            ramps = (BoxRamp(lo, hi, w),)
        self.bounds = bounds
        super().__init__([dataclasses.replace(term, ramps=ramps)])
