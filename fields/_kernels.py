"""numba kernels: one jitted evaluator reads every field as a flat parameter record.

A field program is three arrays ``(kinds, offsets, data)``: term ``i`` has kind ``kinds[i]`` and
its parameters in ``data[offsets[i]:offsets[i + 1]]``, laid out as

====================  =======================================================================
``o + 0``             strength ``s``
``o + 1, o + 2``      internal clock ``tau = rate * t + tau0`` (``rate`` also scales ``v``)
``o + 3, o + 4``      number of envelopes ``ne`` and of ramps ``nr``
``o + 5``             sup of the unit-strength spatial Jacobian (Frobenius), -1 if unknown
``o + 6 .. o + 8``    center ``c``
``o + 9 .. o + 11``   center velocity (the center is ``c + tau * cv``)
``o + 12``            length scale ``L`` (local coordinates ``y = F (x - c) / L``)
``o + 13 .. o + 21``  frame ``F`` (3 x 3 rotation, row-major; rows are the local axes)
then                  ``ne`` envelopes of ``ENV_SIZE`` floats, ``nr`` ramps of ``RAMP_SIZE``
then                  the kind's own parameters
====================  =======================================================================

Every kind is written as a sum of at most three pairs ``grad p x grad q`` in local coordinates
(a vector potential ``A`` is the three pairs ``(A_k, y_k)``, since ``curl A = sum_k grad A_k x
e_k``). The velocity and its Jacobian come from the values, gradients and Hessians of ``p`` and
``q``; Hessians are stored exactly symmetric, so the trace of the Jacobian cancels to rounding.
A ramp multiplies every ``p`` by a smooth scalar ``phi``: ``grad(phi p) x grad q`` is still
divergence-free.

The public entry points for other numba code are :func:`make_work` and :func:`eval_point`.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

HEADER = 22
ENV_SIZE = 6
RAMP_SIZE = 8

# field kinds
K_ROTATION = 1
K_TRANSLATE = 2
K_TWIST = 3
K_BEND = 4
K_LEVEQUE = 5
K_ABC = 6
K_TAYLOR_GREEN = 7
K_CURL_NOISE = 8
K_SPIN = 9

# envelope kinds
E_COS = 1
E_SIN = 2
E_WINDOW = 3

# ramp kinds
R_BOX = 1
R_SPHERE = 2
R_PLANE = 3

_PI = math.pi


# ---------------------------------------------------------------------------------- scalars
@nb.njit(cache=True, inline="always")
def _smooth5(s):
    """Quintic smoothstep S(s) = 6 s^5 - 15 s^4 + 10 s^3 clamped to [0, 1]; (S, S', S'')."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    s2 = s * s
    sm = s - 1.0
    return s2 * s * (10.0 + s * (-15.0 + 6.0 * s)), 30.0 * s2 * sm * sm, 60.0 * s * (2.0 * s - 1.0) * sm


@nb.njit(cache=True)
def _env_value(data, e, t):
    kind = int(data[e])
    u = data[e + 1] * t + data[e + 2]
    if kind == E_COS:
        return math.cos(_PI * u / data[e + 3])
    if kind == E_SIN:
        return math.sin(2.0 * _PI * u / data[e + 3] + data[e + 4])
    if kind == E_WINDOW:
        start = data[e + 3]
        stop = data[e + 4]
        ramp = data[e + 5]
        if u <= start or u >= stop:
            return 0.0
        if ramp <= 0.0:
            return 1.0
        up = _smooth5((u - start) / ramp)[0]
        down = 1.0 - _smooth5((u - (stop - ramp)) / ramp)[0]
        return up * down
    return 1.0


@nb.njit(cache=True)
def _peak_between(w0, w1):
    """True when [w0, w1] contains an integer."""
    return math.floor(w1) >= math.ceil(w0)


@nb.njit(cache=True)
def _env_absmax(data, e, ta, tb):
    """max |envelope(t)| over t in [ta, tb] (exact for the shipped kinds)."""
    kind = int(data[e])
    ua = data[e + 1] * ta + data[e + 2]
    ub = data[e + 1] * tb + data[e + 2]
    if ua > ub:
        ua, ub = ub, ua
    va = abs(_env_value(data, e, ta))
    vb = abs(_env_value(data, e, tb))
    best = max(va, vb)
    if kind == E_COS:
        # |cos(pi u / T)| = 1 at u = k T
        if _peak_between(ua / data[e + 3], ub / data[e + 3]):
            return 1.0
        return best
    if kind == E_SIN:
        # |sin| = 1 where 2 (u / P + phase / 2 pi) - 1/2 is an integer
        wa = 2.0 * (ua / data[e + 3] + data[e + 4] / (2.0 * _PI)) - 0.5
        wb = 2.0 * (ub / data[e + 3] + data[e + 4] / (2.0 * _PI)) - 0.5
        if _peak_between(wa, wb):
            return 1.0
        return best
    if kind == E_WINDOW:
        if ub >= data[e + 3] + data[e + 5] and ua <= data[e + 4] - data[e + 5]:
            return 1.0
        return best
    return 1.0


# ---------------------------------------------------------------------------------- work arrays
@nb.njit(cache=True)
def make_work():
    """Scratch arrays for :func:`eval_point` (allocate once per thread / block, reuse)."""
    pv = np.zeros(3)                # p of each pair
    gp = np.zeros((3, 3))           # grad p
    Hp = np.zeros((3, 3, 3))        # Hessian p
    gq = np.zeros((3, 3))           # grad q
    Hq = np.zeros((3, 3, 3))        # Hessian q
    gf = np.zeros(3)                # grad of a scalar factor (blend / ramp)
    Hf = np.zeros((3, 3))
    gt = np.zeros(3)                # temporaries for products
    Ht = np.zeros((3, 3))
    y = np.zeros(3)
    vl = np.zeros(3)
    Jl = np.zeros((3, 3))
    return pv, gp, Hp, gq, Hq, gf, Hf, gt, Ht, y, vl, Jl


# ---------------------------------------------------------------------------------- helpers
@nb.njit(cache=True, inline="always")
def _sep3(f0, d0, dd0, f1, d1, dd1, f2, d2, dd2, scale, g, H, want_j):
    """value, gradient and Hessian of scale * f0(y0) f1(y1) f2(y2); writes g, H; returns value."""
    g[0] = scale * d0 * f1 * f2
    g[1] = scale * f0 * d1 * f2
    g[2] = scale * f0 * f1 * d2
    if want_j:
        H[0, 0] = scale * dd0 * f1 * f2
        H[1, 1] = scale * f0 * dd1 * f2
        H[2, 2] = scale * f0 * f1 * dd2
        a = scale * d0 * d1 * f2
        b = scale * d0 * f1 * d2
        c = scale * f0 * d1 * d2
        H[0, 1] = a
        H[1, 0] = a
        H[0, 2] = b
        H[2, 0] = b
        H[1, 2] = c
        H[2, 1] = c
    return scale * f0 * f1 * f2


@nb.njit(cache=True, inline="always")
def _radial(r, y, fr, frr, g, H, want_j):
    """gradient / Hessian of a radial function with f'(r)=fr, f''(r)=frr at y (|y| = r > 0)."""
    inv = 1.0 / r
    for i in range(3):
        g[i] = fr * y[i] * inv
    if want_j:
        a = fr * inv
        for i in range(3):
            for j in range(i, 3):
                uij = y[i] * y[j] * inv * inv
                val = frr * uij + a * ((1.0 if i == j else 0.0) - uij)
                H[i, j] = val
                H[j, i] = val


@nb.njit(cache=True)
def _mul_pair(k, f, gf, Hf, pv, gp, Hp, want_j):
    """p_k <- f * p_k (product rule for gradient and Hessian)."""
    p = pv[k]
    if want_j:
        for i in range(3):
            for j in range(i, 3):
                val = (f * Hp[k, i, j] + p * Hf[i, j]
                       + (gp[k, i] * gf[j] + gf[i] * gp[k, j]))
                Hp[k, i, j] = val
                Hp[k, j, i] = val
    for i in range(3):
        gp[k, i] = f * gp[k, i] + p * gf[i]
    pv[k] = f * p


@nb.njit(cache=True)
def _mul_factor(f, gf, Hf, f2, g2, H2, want_j):
    """(f, gf, Hf) <- product with (f2, g2, H2); returns the new value."""
    if want_j:
        for i in range(3):
            for j in range(i, 3):
                val = f * H2[i, j] + f2 * Hf[i, j] + (gf[i] * g2[j] + g2[i] * gf[j])
                Hf[i, j] = val
                Hf[j, i] = val
    for i in range(3):
        gf[i] = f * g2[i] + f2 * gf[i]
    return f * f2


@nb.njit(cache=True)
def _coord_q(k, gq, Hq):
    """q_k = y_k."""
    for i in range(3):
        gq[k, i] = 1.0 if i == k else 0.0
        for j in range(3):
            Hq[k, i, j] = 0.0


@nb.njit(cache=True)
def _zero_pair(k, pv, gp, Hp, gq, Hq):
    pv[k] = 0.0
    for i in range(3):
        gp[k, i] = 0.0
        gq[k, i] = 0.0
        for j in range(3):
            Hp[k, i, j] = 0.0
            Hq[k, i, j] = 0.0


@nb.njit(cache=True)
def _blend(y, ri, gf, Hf, want_j):
    """b(r) = 1 - S((r - ri) / (1 - ri)), r = |y|: 1 inside ri, 0 outside 1, C2 (quintic S)."""
    r = math.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2])
    for i in range(3):
        gf[i] = 0.0
        for j in range(3):
            Hf[i, j] = 0.0
    if r <= ri:
        return 1.0
    if r >= 1.0:
        return 0.0
    w = 1.0 - ri
    S, dS, ddS = _smooth5((r - ri) / w)
    _radial(r, y, -dS / w, -ddS / (w * w), gf, Hf, want_j)
    return 1.0 - S


# ---------------------------------------------------------------------------------- kinds
@nb.njit(cache=True)
def _local(kind, data, po, y, tau, want_j, work):
    """Fill the pairs of one term at local point y; return the number of pairs (0 = no effect)."""
    pv, gp, Hp, gq, Hq, gf, Hf, gt, Ht, _, _, _ = work
    if kind == K_ROTATION:
        # A = (0, 0, -(y0^2 + y1^2) / 2): v = e2 x y
        _zero_pair(0, pv, gp, Hp, gq, Hq)
        pv[0] = -0.5 * (y[0] * y[0] + y[1] * y[1])
        gp[0, 0] = -y[0]
        gp[0, 1] = -y[1]
        Hp[0, 0, 0] = -1.0
        Hp[0, 1, 1] = -1.0
        gq[0, 2] = 1.0
        return 1
    if kind == K_TRANSLATE or kind == K_TWIST or kind == K_BEND or kind == K_SPIN:
        r2 = y[0] * y[0] + y[1] * y[1] + y[2] * y[2]
        if r2 >= 1.0:
            return 0
        _zero_pair(0, pv, gp, Hp, gq, Hq)
        if kind == K_TRANSLATE:      # p0 = y0, q = y1: v = e2
            pv[0] = y[0]
            gp[0, 0] = 1.0
            gq[0, 1] = 1.0
        elif kind == K_TWIST:        # p0 = y2^2 / 2, q = (y0^2 + y1^2) / 2: v = y2 (e2 x y)
            pv[0] = 0.5 * y[2] * y[2]
            gp[0, 2] = y[2]
            Hp[0, 2, 2] = 1.0
            gq[0, 0] = y[0]
            gq[0, 1] = y[1]
            Hq[0, 0, 0] = 1.0
            Hq[0, 1, 1] = 1.0
        elif kind == K_SPIN:         # p0 = y2, q = (y0^2 + y1^2) / 2: v = e2 x y
            pv[0] = y[2]
            gp[0, 2] = 1.0
            gq[0, 0] = y[0]
            gq[0, 1] = y[1]
            Hq[0, 0, 0] = 1.0
            Hq[0, 1, 1] = 1.0
        else:                        # bend: p0 = y2, q = y0^3 / 6 + y0 y1^2 / 2
            pv[0] = y[2]
            gp[0, 2] = 1.0
            gq[0, 0] = 0.5 * (y[0] * y[0] + y[1] * y[1])
            gq[0, 1] = y[0] * y[1]
            Hq[0, 0, 0] = y[0]
            Hq[0, 1, 1] = y[0]
            Hq[0, 0, 1] = y[1]
            Hq[0, 1, 0] = y[1]
        b = _blend(y, data[po], gf, Hf, want_j)
        if b == 0.0:
            return 0
        _mul_pair(0, b, gf, Hf, pv, gp, Hp, want_j)
        return 1
    if kind == K_LEVEQUE:
        # cell [0, 1]^3 in u = y + 1/2; zero outside.
        # A = (1/pi) (0, -S(u0) C(u1) S(u2), S(u0) S(u1) C(u2)), S = sin^2(pi u), C = sin(2 pi u)
        u0 = y[0] + 0.5
        u1 = y[1] + 0.5
        u2 = y[2] + 0.5
        if u0 <= 0.0 or u0 >= 1.0 or u1 <= 0.0 or u1 >= 1.0 or u2 <= 0.0 or u2 >= 1.0:
            return 0
        s0 = math.sin(_PI * u0)
        c0 = math.cos(_PI * u0)
        s1 = math.sin(_PI * u1)
        c1 = math.cos(_PI * u1)
        s2 = math.sin(_PI * u2)
        c2 = math.cos(_PI * u2)
        # S = s^2, S' = 2 pi s c, S'' = 2 pi^2 (c^2 - s^2); C = 2 s c, C' = 2 pi (c^2 - s^2),
        # C'' = -8 pi^2 s c
        S0, dS0, ddS0 = s0 * s0, 2 * _PI * s0 * c0, 2 * _PI * _PI * (c0 * c0 - s0 * s0)
        S1, dS1, ddS1 = s1 * s1, 2 * _PI * s1 * c1, 2 * _PI * _PI * (c1 * c1 - s1 * s1)
        S2, dS2, ddS2 = s2 * s2, 2 * _PI * s2 * c2, 2 * _PI * _PI * (c2 * c2 - s2 * s2)
        C1, dC1, ddC1 = 2 * s1 * c1, 2 * _PI * (c1 * c1 - s1 * s1), -8 * _PI * _PI * s1 * c1
        C2, dC2, ddC2 = 2 * s2 * c2, 2 * _PI * (c2 * c2 - s2 * s2), -8 * _PI * _PI * s2 * c2
        inv = 1.0 / _PI
        pv[0] = _sep3(S0, dS0, ddS0, C1, dC1, ddC1, S2, dS2, ddS2, -inv, gp[0], Hp[0], want_j)
        pv[1] = _sep3(S0, dS0, ddS0, S1, dS1, ddS1, C2, dC2, ddC2, inv, gp[1], Hp[1], want_j)
        _coord_q(0, gq, Hq)
        _coord_q(1, gq, Hq)
        # pair 0 is A_1 with q = y_1, pair 1 is A_2 with q = y_2
        gq[0, 0] = 0.0
        gq[0, 1] = 1.0
        gq[1, 1] = 0.0
        gq[1, 2] = 1.0
        return 2
    if kind == K_ABC:
        # A = u(pi y) / pi^2 with u the ABC field (curl u = u)
        A = data[po]
        B = data[po + 1]
        C = data[po + 2]
        z0 = _PI * y[0]
        z1 = _PI * y[1]
        z2 = _PI * y[2]
        sx, cx = math.sin(z0), math.cos(z0)
        sy, cy = math.sin(z1), math.cos(z1)
        sz, cz = math.sin(z2), math.cos(z2)
        ip = 1.0 / _PI
        ip2 = ip * ip
        for k in range(3):
            _zero_pair(k, pv, gp, Hp, gq, Hq)
            _coord_q(k, gq, Hq)
        # u0 = A sin z2 + C cos y1
        pv[0] = ip2 * (A * sz + C * cy)
        gp[0, 1] = -ip * C * sy
        gp[0, 2] = ip * A * cz
        # u1 = B sin z0 + A cos z2
        pv[1] = ip2 * (B * sx + A * cz)
        gp[1, 0] = ip * B * cx
        gp[1, 2] = -ip * A * sz
        # u2 = C sin z1 + B cos z0
        pv[2] = ip2 * (C * sy + B * cx)
        gp[2, 0] = -ip * B * sx
        gp[2, 1] = ip * C * cy
        if want_j:
            Hp[0, 1, 1] = -C * cy
            Hp[0, 2, 2] = -A * sz
            Hp[1, 0, 0] = -B * sx
            Hp[1, 2, 2] = -A * cz
            Hp[2, 0, 0] = -B * cx
            Hp[2, 1, 1] = -C * sy
        return 3
    if kind == K_TAYLOR_GREEN:
        # A = (0, 0, sin z0 sin z1 cos z2) / pi^2, z = pi y
        z0 = _PI * y[0]
        z1 = _PI * y[1]
        z2 = _PI * y[2]
        s0, c0 = math.sin(z0), math.cos(z0)
        s1, c1 = math.sin(z1), math.cos(z1)
        s2, c2 = math.sin(z2), math.cos(z2)
        _zero_pair(0, pv, gp, Hp, gq, Hq)
        # derivatives in y: d/dy = pi d/dz; the 1/pi^2 scale leaves (1/pi) on grad, 1 on Hessian
        ip = 1.0 / _PI
        pv[0] = _sep3(s0, _PI * c0, -_PI * _PI * s0, s1, _PI * c1, -_PI * _PI * s1,
                      c2, -_PI * s2, -_PI * _PI * c2, ip * ip, gp[0], Hp[0], want_j)
        gq[0, 2] = 1.0
        return 1
    if kind == K_CURL_NOISE:
        # A = sum_m a_m sin(k_m . y + phase_m + omega_m tau)
        nm = int(data[po])
        for k in range(3):
            _zero_pair(k, pv, gp, Hp, gq, Hq)
            _coord_q(k, gq, Hq)
        base = po + 1
        for m in range(nm):
            o = base + 8 * m
            k0 = data[o]
            k1 = data[o + 1]
            k2 = data[o + 2]
            th = k0 * y[0] + k1 * y[1] + k2 * y[2] + data[o + 6] + data[o + 7] * tau
            st = math.sin(th)
            ct = math.cos(th)
            for c in range(3):
                a = data[o + 3 + c]
                pv[c] += a * st
                ac = a * ct
                gp[c, 0] += ac * k0
                gp[c, 1] += ac * k1
                gp[c, 2] += ac * k2
                if want_j:
                    a_s = -a * st
                    Hp[c, 0, 0] += a_s * k0 * k0
                    Hp[c, 1, 1] += a_s * k1 * k1
                    Hp[c, 2, 2] += a_s * k2 * k2
                    h01 = a_s * k0 * k1
                    h02 = a_s * k0 * k2
                    h12 = a_s * k1 * k2
                    Hp[c, 0, 1] += h01
                    Hp[c, 1, 0] += h01
                    Hp[c, 0, 2] += h02
                    Hp[c, 2, 0] += h02
                    Hp[c, 1, 2] += h12
                    Hp[c, 2, 1] += h12
        return 3
    return 0


# ---------------------------------------------------------------------------------- ramps
@nb.njit(cache=True, inline="always")
def _box_axis(xi, lo, hi, w):
    """Ramp along one axis of a box: S(distance to the nearer face / w), with d/dx, d2/dx2."""
    dlo = xi - lo
    dhi = hi - xi
    if dlo <= dhi:
        S, dS, ddS = _smooth5(dlo / w)
        return S, dS / w, ddS / (w * w)
    S, dS, ddS = _smooth5(dhi / w)
    return S, -dS / w, ddS / (w * w)


@nb.njit(cache=True, inline="always")
def _radial3(r, e0, e1, e2, fr, frr, g, H, want_j):
    inv = 1.0 / r
    u0 = e0 * inv
    u1 = e1 * inv
    u2 = e2 * inv
    g[0] = fr * u0
    g[1] = fr * u1
    g[2] = fr * u2
    if want_j:
        a = fr * inv
        uu = (u0, u1, u2)
        for i in range(3):
            for j in range(i, 3):
                uij = uu[i] * uu[j]
                val = frr * uij + a * ((1.0 if i == j else 0.0) - uij)
                H[i, j] = val
                H[j, i] = val

@nb.njit(cache=True)
def _ramp_factor(data, r, x, g, H, want_j):
    """One ramp factor phi at world point x: returns phi, writes grad and Hessian (world)."""
    kind = int(data[r])
    for i in range(3):
        g[i] = 0.0
        for j in range(3):
            H[i, j] = 0.0
    if kind == R_BOX:
        w = data[r + 7]
        f0, d0, dd0 = _box_axis(x[0], data[r + 1], data[r + 4], w)
        f1, d1, dd1 = _box_axis(x[1], data[r + 2], data[r + 5], w)
        f2, d2, dd2 = _box_axis(x[2], data[r + 3], data[r + 6], w)
        return _sep3(f0, d0, dd0, f1, d1, dd1, f2, d2, dd2, 1.0, g, H, want_j)
    if kind == R_SPHERE:
        R = data[r + 4]
        w = data[r + 5]
        solid = data[r + 6] != 0.0
        e0 = x[0] - data[r + 1]
        e1 = x[1] - data[r + 2]
        e2 = x[2] - data[r + 3]
        rr = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        u = rr - R
        if solid and u <= 0.0:
            return 0.0
        sgn = 1.0 if u >= 0.0 else -1.0
        S, dS, ddS = _smooth5(abs(u) / w)
        if rr > 0.0 and (dS != 0.0 or ddS != 0.0):
            _radial3(rr, e0, e1, e2, sgn * dS / w, ddS / (w * w), g, H, want_j)
        return S
    if kind == R_PLANE:
        n0 = data[r + 4]
        n1 = data[r + 5]
        n2 = data[r + 6]
        w = data[r + 7]
        s = (x[0] - data[r + 1]) * n0 + (x[1] - data[r + 2]) * n1 + (x[2] - data[r + 3]) * n2
        sgn = 1.0 if s >= 0.0 else -1.0
        S, dS, ddS = _smooth5(abs(s) / w)
        a = sgn * dS / w
        g[0] = a * n0
        g[1] = a * n1
        g[2] = a * n2
        if want_j:
            b = ddS / (w * w)
            nn = (n0, n1, n2)
            for i in range(3):
                for j in range(i, 3):
                    val = b * nn[i] * nn[j]
                    H[i, j] = val
                    H[j, i] = val
        return S
    return 1.0


# ---------------------------------------------------------------------------------- one term
@nb.njit(cache=True)
def _term_add(kinds, offsets, data, term, x, t, coef, want_j, v, J, work):
    """Add coef * (unit-strength velocity of term at world x, time t) to v (and J)."""
    o = offsets[term]
    kind = kinds[term]
    pv, gp, Hp, gq, Hq, gf, Hf, gt, Ht, y, vl, Jl = work
    tau = data[o + 1] * t + data[o + 2]
    ne = int(data[o + 3])
    nr = int(data[o + 4])
    L = data[o + 12]
    F = data[o + 13:o + 22]
    d0 = x[0] - (data[o + 6] + tau * data[o + 9])
    d1 = x[1] - (data[o + 7] + tau * data[o + 10])
    d2 = x[2] - (data[o + 8] + tau * data[o + 11])
    inv_l = 1.0 / L
    for i in range(3):
        y[i] = (F[3 * i] * d0 + F[3 * i + 1] * d1 + F[3 * i + 2] * d2) * inv_l
    po = o + HEADER + ENV_SIZE * ne + RAMP_SIZE * nr
    npairs = _local(kind, data, po, y, tau, want_j, work)
    if npairs == 0:
        return
    if nr > 0:
        # product of all ramp factors at the world point, then to local coordinates
        phi = 1.0
        for i in range(3):
            gf[i] = 0.0
            for j in range(3):
                Hf[i, j] = 0.0
        ro = o + HEADER + ENV_SIZE * ne
        for k in range(nr):
            f2 = _ramp_factor(data, ro + RAMP_SIZE * k, x, gt, Ht, want_j)
            phi = _mul_factor(phi, gf, Hf, f2, gt, Ht, want_j)
        if phi == 0.0 and gf[0] == 0.0 and gf[1] == 0.0 and gf[2] == 0.0:
            return
        # grad_y = L F grad_x ; H_y = L^2 F H_x F^T (symmetrised)
        for i in range(3):
            gt[i] = L * (F[3 * i] * gf[0] + F[3 * i + 1] * gf[1] + F[3 * i + 2] * gf[2])
        if want_j:
            for i in range(3):
                for j in range(i, 3):
                    s = 0.0
                    for a in range(3):
                        for b in range(3):
                            s += F[3 * i + a] * Hf[a, b] * F[3 * j + b]
                    Ht[i, j] = L * L * s
                    Ht[j, i] = L * L * s
        for k in range(npairs):
            _mul_pair(k, phi, gt, Ht, pv, gp, Hp, want_j)
    # local velocity and Jacobian: v = sum grad p x grad q
    for i in range(3):
        vl[i] = 0.0
        for j in range(3):
            Jl[i, j] = 0.0
    for k in range(npairs):
        a0, a1, a2 = gp[k, 0], gp[k, 1], gp[k, 2]
        b0, b1, b2 = gq[k, 0], gq[k, 1], gq[k, 2]
        vl[0] += a1 * b2 - a2 * b1
        vl[1] += a2 * b0 - a0 * b2
        vl[2] += a0 * b1 - a1 * b0
        if want_j:
            for l in range(3):
                h0, h1, h2 = Hp[k, 0, l], Hp[k, 1, l], Hp[k, 2, l]
                m0, m1, m2 = Hq[k, 0, l], Hq[k, 1, l], Hq[k, 2, l]
                Jl[0, l] += (h1 * b2 - h2 * b1) + (a1 * m2 - a2 * m1)
                Jl[1, l] += (h2 * b0 - h0 * b2) + (a2 * m0 - a0 * m2)
                Jl[2, l] += (h0 * b1 - h1 * b0) + (a0 * m1 - a1 * m0)
    # back to world: v = coef L F^T vl ; J = coef F^T Jl F
    cl = coef * L
    for i in range(3):
        v[i] += cl * (F[i] * vl[0] + F[3 + i] * vl[1] + F[6 + i] * vl[2])
    if want_j:
        for i in range(3):
            for j in range(3):
                s = 0.0
                for a in range(3):
                    fa = F[3 * a + i]
                    if fa != 0.0:
                        for b in range(3):
                            s += fa * Jl[a, b] * F[3 * b + j]
                J[i, j] += coef * s


@nb.njit(cache=True)
def term_coef(data, o, t):
    """strength * rate * product of envelopes of the term at offset o, at time t."""
    c = data[o] * data[o + 1]
    ne = int(data[o + 3])
    for e in range(ne):
        if c == 0.0:
            break
        c *= _env_value(data, o + HEADER + ENV_SIZE * e, t)
    return c


@nb.njit(cache=True)
def eval_point(kinds, offsets, data, x, t, want_j, v, J, work):
    """Velocity (and Jacobian when want_j) of a field program at world point x, time t.

    Parameters: kinds (m,) int64, offsets (m+1,) int64, data (k,) float64, x (3,) float64,
    t float, want_j bool, v (3,) out, J (3, 3) out (untouched unless want_j), work from
    :func:`make_work`.
    """
    v[0] = 0.0
    v[1] = 0.0
    v[2] = 0.0
    if want_j:
        for i in range(3):
            for j in range(3):
                J[i, j] = 0.0
    for term in range(len(kinds)):
        c = term_coef(data, offsets[term], t)
        if c != 0.0:
            _term_add(kinds, offsets, data, term, x, t, c, want_j, v, J, work)


# ---------------------------------------------------------------------------------- batches
@nb.njit(cache=True)
def _n_blocks(n):
    return max(1, min(n, 256))


@nb.njit(parallel=True, cache=True)
def eval_batch(kinds, offsets, data, pts, t, want_j, v_out, j_out):
    """v_out (n, 3) and, when want_j, j_out (n, 3, 3) at pts (n, 3)."""
    n = pts.shape[0]
    nb_ = _n_blocks(n)
    for b in nb.prange(nb_):
        work = make_work()
        x = np.empty(3)
        v = np.empty(3)
        J = np.empty((3, 3))
        for i in range(b * n // nb_, (b + 1) * n // nb_):
            x[0] = pts[i, 0]
            x[1] = pts[i, 1]
            x[2] = pts[i, 2]
            eval_point(kinds, offsets, data, x, t, want_j, v, J, work)
            v_out[i, 0] = v[0]
            v_out[i, 1] = v[1]
            v_out[i, 2] = v[2]
            if want_j:
                for a in range(3):
                    for c in range(3):
                        j_out[i, a, c] = J[a, c]


@nb.njit(parallel=True, cache=True)
def jacobian_bound_batch(kinds, offsets, data, pts, ta, tb, out):
    """Per point: sum over terms of max|coef| on [ta, tb] * |J_term(x, ta)|_F (unit coef).

    Terms whose center moves use their spatial sup (header slot 5) instead of the value at x.
    """
    n = pts.shape[0]
    m = len(kinds)
    cmax = np.empty(m)
    moving = np.zeros(m, dtype=np.bool_)
    for term in range(m):
        o = offsets[term]
        c = abs(data[o] * data[o + 1])
        for e in range(int(data[o + 3])):
            c *= _env_absmax(data, o + HEADER + ENV_SIZE * e, ta, tb)
        cmax[term] = c
        moving[term] = (data[o + 9] != 0.0 or data[o + 10] != 0.0 or data[o + 11] != 0.0)
    const = 0.0
    for term in range(m):
        if moving[term] and cmax[term] > 0.0:
            const += cmax[term] * data[offsets[term] + 5]
    nb_ = _n_blocks(n)
    for b in nb.prange(nb_):
        work = make_work()
        x = np.empty(3)
        v = np.empty(3)
        J = np.empty((3, 3))
        for i in range(b * n // nb_, (b + 1) * n // nb_):
            x[0] = pts[i, 0]
            x[1] = pts[i, 1]
            x[2] = pts[i, 2]
            tot = const
            for term in range(m):
                if cmax[term] == 0.0 or moving[term]:
                    continue
                v[:] = 0.0
                J[:, :] = 0.0
                _term_add(kinds, offsets, data, term, x, ta, 1.0, True, v, J, work)
                s = 0.0
                for a in range(3):
                    for c in range(3):
                        s += J[a, c] * J[a, c]
                tot += cmax[term] * math.sqrt(s)
            out[i] = tot


@nb.njit(parallel=True, cache=True)
def rk4_batch(kinds, offsets, data, pts, t0, h, n_steps, out):
    """Classical RK4 with n_steps uniform steps of h from t0, every point independently."""
    n = pts.shape[0]
    nb_ = _n_blocks(n)
    for b in nb.prange(nb_):
        work = make_work()
        x = np.empty(3)
        xs = np.empty(3)
        k1 = np.empty(3)
        k2 = np.empty(3)
        k3 = np.empty(3)
        k4 = np.empty(3)
        J = np.empty((3, 3))
        for i in range(b * n // nb_, (b + 1) * n // nb_):
            x[0] = pts[i, 0]
            x[1] = pts[i, 1]
            x[2] = pts[i, 2]
            for s in range(n_steps):
                t = t0 + s * h
                eval_point(kinds, offsets, data, x, t, False, k1, J, work)
                for c in range(3):
                    xs[c] = x[c] + 0.5 * h * k1[c]
                eval_point(kinds, offsets, data, xs, t + 0.5 * h, False, k2, J, work)
                for c in range(3):
                    xs[c] = x[c] + 0.5 * h * k2[c]
                eval_point(kinds, offsets, data, xs, t + 0.5 * h, False, k3, J, work)
                for c in range(3):
                    xs[c] = x[c] + h * k3[c]
                eval_point(kinds, offsets, data, xs, t + h, False, k4, J, work)
                for c in range(3):
                    inc = (h / 6.0) * ((k1[c] + k4[c]) + 2.0 * (k2[c] + k3[c]))
                    if inc != 0.0:  # keeps fixed points (and signed zeros) bit for bit
                        x[c] += inc
            out[i, 0] = x[0]
            out[i, 1] = x[1]
            out[i, 2] = x[2]


# ---------------------------------------------------------------------------------- splitting
@nb.njit(cache=True)
def _abc_shear(data, o, part, x, h):
    """Exact flow for time h of one shear part (0: A, 1: B, 2: C) of the ABC term at offset o."""
    L = data[o + 12]
    F = data[o + 13:o + 22]
    po = o + HEADER + ENV_SIZE * int(data[o + 3]) + RAMP_SIZE * int(data[o + 4])
    amp = data[po + part]
    if amp == 0.0:
        return
    coef = data[o] * data[o + 1] * h * L / _PI * amp
    if coef == 0.0:
        return
    # the layer coordinate: A -> z2, B -> z0, C -> z1
    j = 2 if part == 0 else (0 if part == 1 else 1)
    z = _PI / L * (F[3 * j] * (x[0] - data[o + 6]) + F[3 * j + 1] * (x[1] - data[o + 7])
                   + F[3 * j + 2] * (x[2] - data[o + 8]))
    sz = math.sin(z)
    cz = math.cos(z)
    if part == 0:    # (A sin z2, A cos z2, 0)
        ea, eb, fa, fb = 0, 1, sz, cz
    elif part == 1:  # (0, B sin z0, B cos z0)
        ea, eb, fa, fb = 1, 2, sz, cz
    else:            # (C cos z1, 0, C sin z1)
        ea, eb, fa, fb = 0, 2, cz, sz
    for c in range(3):
        inc = coef * (fa * F[3 * ea + c] + fb * F[3 * eb + c])
        if inc != 0.0:
            x[c] += inc


@nb.njit(cache=True)
def _strang(offsets, data, x, h):
    m = len(offsets) - 1
    ns = 3 * m
    for k in range(ns - 1):
        _abc_shear(data, offsets[k // 3], k % 3, x, 0.5 * h)
    _abc_shear(data, offsets[(ns - 1) // 3], (ns - 1) % 3, x, h)
    for k in range(ns - 2, -1, -1):
        _abc_shear(data, offsets[k // 3], k % 3, x, 0.5 * h)


@nb.njit(parallel=True, cache=True)
def split_batch(offsets, data, pts, h, n_steps, order, out):
    """Strang (order 2) or Yoshida triple-jump (order 4) splitting of sums of ABC shears."""
    n = pts.shape[0]
    w1 = 1.0 / (2.0 - 2.0 ** (1.0 / 3.0))
    w0 = 1.0 - 2.0 * w1
    nb_ = _n_blocks(n)
    for b in nb.prange(nb_):
        x = np.empty(3)
        for i in range(b * n // nb_, (b + 1) * n // nb_):
            x[0] = pts[i, 0]
            x[1] = pts[i, 1]
            x[2] = pts[i, 2]
            for s in range(n_steps):
                if order == 2:
                    _strang(offsets, data, x, h)
                else:
                    _strang(offsets, data, x, w1 * h)
                    _strang(offsets, data, x, w0 * h)
                    _strang(offsets, data, x, w1 * h)
            out[i, 0] = x[0]
            out[i, 1] = x[1]
            out[i, 2] = x[2]
