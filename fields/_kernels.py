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

Performance notes: the per-point functions are compiled with ``error_model="numpy"`` and
without reference counting (``_nrt=False``: they never allocate and take only arrays owned by
the caller), and they share one flat scratch array addressed by index. With reference counting
on, the atomic increments and decrements on every array argument of every inner call cost
five times the arithmetic of a whole evaluation.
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

# Explicit signatures: without them every call site with a literal argument (a constant flag
# or scratch offset) would compile a further copy of the whole evaluator.
_TYPES = {"f8": nb.float64, "i8": nb.int64, "b1": nb.boolean, "void": nb.void,
          "UniTuple": nb.types.UniTuple, "A": nb.float64[::1], "Ai": nb.int64[::1],
          "A2": nb.float64[:, ::1], "A3": nb.float64[:, :, ::1], "B": nb.boolean[::1]}


def _kernel(signature):
    """A per-point kernel: explicit signature, no reference counting, numpy error model."""
    return nb.njit(eval(signature, {}, _TYPES), cache=True, error_model="numpy", _nrt=False)


# ---------------------------------------------------------------------------------- scalars
@_kernel("UniTuple(f8, 3)(f8)")
def _smooth5(s):
    """Quintic smoothstep S(s) = 6 s^5 - 15 s^4 + 10 s^3 clamped to [0, 1]; (S, S', S'')."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    s2 = s * s
    sm = s - 1.0
    return s2 * s * (10.0 + s * (-15.0 + 6.0 * s)), 30.0 * s2 * sm * sm, 60.0 * s * (2.0 * s - 1.0) * sm


@_kernel("f8(A, i8, f8)")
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


@_kernel("b1(f8, f8)")
def _peak_between(w0, w1):
    """True when [w0, w1] contains an integer."""
    return math.floor(w1) >= math.ceil(w0)


@_kernel("f8(A, i8, f8, f8)")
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


# ---------------------------------------------------------------------------------- work array
# One flat float64 scratch array per thread; index arithmetic only (no views, no tuples), so
# the hot path has no reference counting.
W_PV = 0     # p of pair k: W_PV + k
W_GP = 3     # grad p:      W_GP + 3 k + i
W_HP = 12    # Hessian p:   W_HP + 9 k + 3 i + j
W_GQ = 39    # grad q
W_HQ = 48    # Hessian q
W_GF = 75    # grad of a scalar factor (blend / ramp product)
W_HF = 78
W_GT = 87    # temporaries
W_HT = 90
W_Y = 99     # local coordinates
W_VL = 102   # local velocity
W_JL = 105   # local Jacobian
W_SIZE = 114


@nb.njit(cache=True)
def make_work():
    """Scratch array for :func:`eval_point` (allocate one per thread or block and reuse it)."""
    return np.zeros(W_SIZE)


# ---------------------------------------------------------------------------------- building blocks
@_kernel("void(A, i8, i8)")
def _clear(w, start, n):
    for i in range(start, start + n):
        w[i] = 0.0


@_kernel("f8(f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, A, i8, i8, b1)")
def _sep3(f0, d0, dd0, f1, d1, dd1, f2, d2, dd2, scale, w, g, H, want_j):
    """scale * f0(y0) f1(y1) f2(y2): gradient to w[g:g+3], Hessian to w[H:H+9]; returns value."""
    w[g] = scale * d0 * f1 * f2
    w[g + 1] = scale * f0 * d1 * f2
    w[g + 2] = scale * f0 * f1 * d2
    if want_j:
        w[H] = scale * dd0 * f1 * f2
        w[H + 4] = scale * f0 * dd1 * f2
        w[H + 8] = scale * f0 * f1 * dd2
        a = scale * d0 * d1 * f2
        b = scale * d0 * f1 * d2
        c = scale * f0 * d1 * d2
        w[H + 1] = a
        w[H + 3] = a
        w[H + 2] = b
        w[H + 6] = b
        w[H + 5] = c
        w[H + 7] = c
    return scale * f0 * f1 * f2


@_kernel("void(f8, f8, f8, f8, f8, f8, A, i8, i8, b1)")
def _radial(r, e0, e1, e2, fr, frr, w, g, H, want_j):
    """grad / Hessian of a radial function f(r) (f' = fr, f'' = frr) at e (|e| = r > 0)."""
    inv = 1.0 / r
    u0 = e0 * inv
    u1 = e1 * inv
    u2 = e2 * inv
    w[g] = fr * u0
    w[g + 1] = fr * u1
    w[g + 2] = fr * u2
    if want_j:
        a = fr * inv
        d = frr - a
        w[H] = d * u0 * u0 + a
        w[H + 4] = d * u1 * u1 + a
        w[H + 8] = d * u2 * u2 + a
        h01 = d * u0 * u1
        h02 = d * u0 * u2
        h12 = d * u1 * u2
        w[H + 1] = h01
        w[H + 3] = h01
        w[H + 2] = h02
        w[H + 6] = h02
        w[H + 5] = h12
        w[H + 7] = h12


@_kernel("void(i8, f8, A, i8, i8, b1)")
def _mul_pair(k, f, w, g, H, want_j):
    """p_k <- f * p_k, with f's gradient at w[g:g+3] and Hessian at w[H:H+9]."""
    p = w[W_PV + k]
    gp = W_GP + 3 * k
    if want_j:
        hp = W_HP + 9 * k
        for i in range(3):
            for j in range(i, 3):
                val = (f * w[hp + 3 * i + j] + p * w[H + 3 * i + j]
                       + (w[gp + i] * w[g + j] + w[g + i] * w[gp + j]))
                w[hp + 3 * i + j] = val
                w[hp + 3 * j + i] = val
    for i in range(3):
        w[gp + i] = f * w[gp + i] + p * w[g + i]
    w[W_PV + k] = f * p


@_kernel("f8(f8, f8, A, b1)")
def _mul_factor(f, f2, w, want_j):
    """(f, GF, HF) <- product with (f2, GT, HT); returns the new value."""
    if want_j:
        for i in range(3):
            for j in range(i, 3):
                val = (f * w[W_HT + 3 * i + j] + f2 * w[W_HF + 3 * i + j]
                       + (w[W_GF + i] * w[W_GT + j] + w[W_GT + i] * w[W_GF + j]))
                w[W_HF + 3 * i + j] = val
                w[W_HF + 3 * j + i] = val
    for i in range(3):
        w[W_GF + i] = f * w[W_GT + i] + f2 * w[W_GF + i]
    return f * f2


@_kernel("void(A, i8, b1)")
def _clear_pairs(w, n, want_j):
    """Zero p, grad p, grad q and, when want_j, Hess p and Hess q of the first n pairs (the
    Hessians are read only when want_j)."""
    for k in range(n):
        w[W_PV + k] = 0.0
        for i in range(3):
            w[W_GP + 3 * k + i] = 0.0
            w[W_GQ + 3 * k + i] = 0.0
        if want_j:
            for i in range(9):
                w[W_HP + 9 * k + i] = 0.0
                w[W_HQ + 9 * k + i] = 0.0


@_kernel("f8(f8, f8, f8, f8, A, b1)")
def _blend(y0, y1, y2, ri, w, want_j):
    """b(r) = 1 - S((r - ri) / (1 - ri)), r = |y|: to (return, GF, HF). C2 (quintic S)."""
    r = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    _clear(w, W_GF, 3)
    if want_j:
        _clear(w, W_HF, 9)
    if r <= ri:
        return 1.0
    if r >= 1.0:
        return 0.0
    wd = 1.0 - ri
    S, dS, ddS = _smooth5((r - ri) / wd)
    _radial(r, y0, y1, y2, -dS / wd, -ddS / (wd * wd), w, W_GF, W_HF, want_j)
    return 1.0 - S


# ---------------------------------------------------------------------------------- kinds
@_kernel("i8(i8, f8, f8, f8, f8, A, b1)")
def _tool(kind, ri, y0, y1, y2, w, want_j):
    """vFTS06 tools: one pair, p = b(|y|) p0, q."""
    if y0 * y0 + y1 * y1 + y2 * y2 >= 1.0:
        return 0
    _clear_pairs(w, 1, want_j)
    if kind == K_TRANSLATE:      # p0 = y0, q = y1: v = e2
        w[W_PV] = y0
        w[W_GP] = 1.0
        w[W_GQ + 1] = 1.0
    elif kind == K_TWIST:        # p0 = y2^2 / 2, q = (y0^2 + y1^2) / 2: v = y2 (e2 x y)
        w[W_PV] = 0.5 * y2 * y2
        w[W_GP + 2] = y2
        w[W_HP + 8] = 1.0
        w[W_GQ] = y0
        w[W_GQ + 1] = y1
        w[W_HQ] = 1.0
        w[W_HQ + 4] = 1.0
    elif kind == K_SPIN:         # p0 = y2, q = (y0^2 + y1^2) / 2: v = e2 x y
        w[W_PV] = y2
        w[W_GP + 2] = 1.0
        w[W_GQ] = y0
        w[W_GQ + 1] = y1
        w[W_HQ] = 1.0
        w[W_HQ + 4] = 1.0
    else:                        # bend: p0 = y2, q = y0^3 / 6 + y0 y1^2 / 2
        w[W_PV] = y2
        w[W_GP + 2] = 1.0
        w[W_GQ] = 0.5 * (y0 * y0 + y1 * y1)
        w[W_GQ + 1] = y0 * y1
        w[W_HQ] = y0
        w[W_HQ + 4] = y0
        w[W_HQ + 1] = y1
        w[W_HQ + 3] = y1
    b = _blend(y0, y1, y2, ri, w, want_j)
    if b == 0.0:
        return 0
    if b != 1.0 or w[W_GF] != 0.0 or w[W_GF + 1] != 0.0 or w[W_GF + 2] != 0.0:
        _mul_pair(0, b, w, W_GF, W_HF, want_j)
    return 1


@_kernel("void(A, i8, i8)")
def _coord_q(w, k, axis):
    """q of pair k is the local coordinate y_axis (its Hessian stays zero)."""
    w[W_GQ + 3 * k + axis] = 1.0


@_kernel("i8(f8, f8, f8, A, b1)")
def _leveque(y0, y1, y2, w, want_j):
    """Cell [0, 1]^3 in u = y + 1/2; zero outside.

    A = (1/pi) (0, -S(u0) C(u1) S(u2), S(u0) S(u1) C(u2)), S = sin^2(pi u), C = sin(2 pi u).
    """
    u0 = y0 + 0.5
    u1 = y1 + 0.5
    u2 = y2 + 0.5
    if u0 <= 0.0 or u0 >= 1.0 or u1 <= 0.0 or u1 >= 1.0 or u2 <= 0.0 or u2 >= 1.0:
        return 0
    _clear_pairs(w, 2, want_j)
    s0 = math.sin(_PI * u0)
    c0 = math.cos(_PI * u0)
    s1 = math.sin(_PI * u1)
    c1 = math.cos(_PI * u1)
    s2 = math.sin(_PI * u2)
    c2 = math.cos(_PI * u2)
    p2 = 2.0 * _PI * _PI
    # S = s^2, S' = 2 pi s c, S'' = 2 pi^2 (c^2 - s^2)
    # C = 2 s c, C' = 2 pi (c^2 - s^2), C'' = -8 pi^2 s c
    S0, dS0, ddS0 = s0 * s0, 2.0 * _PI * s0 * c0, p2 * (c0 * c0 - s0 * s0)
    S1, dS1, ddS1 = s1 * s1, 2.0 * _PI * s1 * c1, p2 * (c1 * c1 - s1 * s1)
    S2, dS2, ddS2 = s2 * s2, 2.0 * _PI * s2 * c2, p2 * (c2 * c2 - s2 * s2)
    C1, dC1, ddC1 = 2.0 * s1 * c1, 2.0 * _PI * (c1 * c1 - s1 * s1), -4.0 * p2 * s1 * c1
    C2, dC2, ddC2 = 2.0 * s2 * c2, 2.0 * _PI * (c2 * c2 - s2 * s2), -4.0 * p2 * s2 * c2
    inv = 1.0 / _PI
    # pair 0: A_1 with q = y_1; pair 1: A_2 with q = y_2
    w[W_PV] = _sep3(S0, dS0, ddS0, C1, dC1, ddC1, S2, dS2, ddS2, -inv, w, W_GP, W_HP, want_j)
    w[W_PV + 1] = _sep3(S0, dS0, ddS0, S1, dS1, ddS1, C2, dC2, ddC2, inv, w, W_GP + 3,
                        W_HP + 9, want_j)
    _coord_q(w, 0, 1)
    _coord_q(w, 1, 2)
    return 2


@_kernel("i8(f8, f8, f8, f8, f8, f8, A, b1)")
def _abc(A, B, C, y0, y1, y2, w, want_j):
    """A = u(pi y) / pi^2 with u the ABC field (curl u = u): three pairs (A_k, y_k)."""
    _clear_pairs(w, 3, want_j)
    z0 = _PI * y0
    z1 = _PI * y1
    z2 = _PI * y2
    sx, cx = math.sin(z0), math.cos(z0)
    sy, cy = math.sin(z1), math.cos(z1)
    sz, cz = math.sin(z2), math.cos(z2)
    ip = 1.0 / _PI
    ip2 = ip * ip
    # u0 = A sin z2 + C cos z1
    w[W_PV] = ip2 * (A * sz + C * cy)
    w[W_GP + 1] = -ip * C * sy
    w[W_GP + 2] = ip * A * cz
    # u1 = B sin z0 + A cos z2
    w[W_PV + 1] = ip2 * (B * sx + A * cz)
    w[W_GP + 3] = ip * B * cx
    w[W_GP + 5] = -ip * A * sz
    # u2 = C sin z1 + B cos z0
    w[W_PV + 2] = ip2 * (C * sy + B * cx)
    w[W_GP + 6] = -ip * B * sx
    w[W_GP + 7] = ip * C * cy
    if want_j:
        w[W_HP + 4] = -C * cy
        w[W_HP + 8] = -A * sz
        w[W_HP + 9] = -B * sx
        w[W_HP + 9 + 8] = -A * cz
        w[W_HP + 18] = -B * cx
        w[W_HP + 18 + 4] = -C * sy
    for k in range(3):
        _coord_q(w, k, k)
    return 3


@_kernel("i8(f8, f8, f8, A, b1)")
def _taylor_green(y0, y1, y2, w, want_j):
    """A = (0, 0, sin z0 sin z1 cos z2) / pi^2, z = pi y: one pair (A_2, y_2)."""
    _clear_pairs(w, 1, want_j)
    z0 = _PI * y0
    z1 = _PI * y1
    z2 = _PI * y2
    s0, c0 = math.sin(z0), math.cos(z0)
    s1, c1 = math.sin(z1), math.cos(z1)
    s2, c2 = math.sin(z2), math.cos(z2)
    ip = 1.0 / _PI
    pp = _PI * _PI
    w[W_PV] = _sep3(s0, _PI * c0, -pp * s0, s1, _PI * c1, -pp * s1, c2, -_PI * s2, -pp * c2,
                    ip * ip, w, W_GP, W_HP, want_j)
    _coord_q(w, 0, 2)
    return 1


@_kernel("i8(A, i8, f8, f8, f8, f8, A, b1)")
def _curl_noise(data, po, y0, y1, y2, tau, w, want_j):
    """A = sum_m a_m sin(k_m . y + phase_m + omega_m tau): three pairs (A_k, y_k)."""
    _clear_pairs(w, 3, want_j)
    nm = int(data[po])
    base = po + 1
    for m in range(nm):
        o = base + 8 * m
        k0 = data[o]
        k1 = data[o + 1]
        k2 = data[o + 2]
        th = k0 * y0 + k1 * y1 + k2 * y2 + data[o + 6] + data[o + 7] * tau
        st = math.sin(th)
        ct = math.cos(th)
        if want_j:
            q00 = k0 * k0
            q11 = k1 * k1
            q22 = k2 * k2
            q01 = k0 * k1
            q02 = k0 * k2
            q12 = k1 * k2
        for c in range(3):
            a = data[o + 3 + c]
            w[W_PV + c] += a * st
            ac = a * ct
            g = W_GP + 3 * c
            w[g] += ac * k0
            w[g + 1] += ac * k1
            w[g + 2] += ac * k2
            if want_j:
                a_s = -a * st
                h = W_HP + 9 * c
                w[h] += a_s * q00
                w[h + 4] += a_s * q11
                w[h + 8] += a_s * q22
                h01 = a_s * q01
                h02 = a_s * q02
                h12 = a_s * q12
                w[h + 1] += h01
                w[h + 3] += h01
                w[h + 2] += h02
                w[h + 6] += h02
                w[h + 5] += h12
                w[h + 7] += h12
    for k in range(3):
        _coord_q(w, k, k)
    return 3


@_kernel("i8(f8, f8, A, b1)")
def _rotation(y0, y1, w, want_j):
    """A = (0, 0, -(y0^2 + y1^2) / 2): v = e2 x y."""
    _clear_pairs(w, 1, want_j)
    w[W_PV] = -0.5 * (y0 * y0 + y1 * y1)
    w[W_GP] = -y0
    w[W_GP + 1] = -y1
    w[W_HP] = -1.0
    w[W_HP + 4] = -1.0
    _coord_q(w, 0, 2)
    return 1


@_kernel("i8(i8, A, i8, f8, f8, f8, f8, b1, A)")
def _local(kind, data, po, y0, y1, y2, tau, want_j, w):
    """Fill the pairs of one term at local point y; return the number of pairs (0 = no effect)."""
    if kind == K_ROTATION:
        return _rotation(y0, y1, w, want_j)
    if kind == K_TRANSLATE or kind == K_TWIST or kind == K_BEND or kind == K_SPIN:
        return _tool(kind, data[po], y0, y1, y2, w, want_j)
    if kind == K_LEVEQUE:
        return _leveque(y0, y1, y2, w, want_j)
    if kind == K_ABC:
        return _abc(data[po], data[po + 1], data[po + 2], y0, y1, y2, w, want_j)
    if kind == K_TAYLOR_GREEN:
        return _taylor_green(y0, y1, y2, w, want_j)
    if kind == K_CURL_NOISE:
        return _curl_noise(data, po, y0, y1, y2, tau, w, want_j)
    return 0


# ---------------------------------------------------------------------------------- ramps
@_kernel("UniTuple(f8, 3)(f8, f8, f8, f8)")
def _box_axis(xi, lo, hi, wd):
    """Ramp along one axis of a box: S(distance to the nearer face / width), d/dx, d2/dx2."""
    dlo = xi - lo
    dhi = hi - xi
    if dlo <= dhi:
        S, dS, ddS = _smooth5(dlo / wd)
        return S, dS / wd, ddS / (wd * wd)
    S, dS, ddS = _smooth5(dhi / wd)
    return S, -dS / wd, ddS / (wd * wd)


@_kernel("f8(A, i8, f8, f8, f8, A, b1)")
def _ramp_factor(data, r, x0, x1, x2, w, want_j):
    """One ramp factor phi at world x: returns phi; gradient to GT, Hessian to HT (world)."""
    kind = int(data[r])
    _clear(w, W_GT, 3)
    if want_j:
        _clear(w, W_HT, 9)
    if kind == R_BOX:
        wd = data[r + 7]
        f0, d0, dd0 = _box_axis(x0, data[r + 1], data[r + 4], wd)
        f1, d1, dd1 = _box_axis(x1, data[r + 2], data[r + 5], wd)
        f2, d2, dd2 = _box_axis(x2, data[r + 3], data[r + 6], wd)
        return _sep3(f0, d0, dd0, f1, d1, dd1, f2, d2, dd2, 1.0, w, W_GT, W_HT, want_j)
    if kind == R_SPHERE:
        R = data[r + 4]
        wd = data[r + 5]
        solid = data[r + 6] != 0.0
        e0 = x0 - data[r + 1]
        e1 = x1 - data[r + 2]
        e2 = x2 - data[r + 3]
        rr = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        u = rr - R
        if solid and u <= 0.0:
            return 0.0
        sgn = 1.0 if u >= 0.0 else -1.0
        S, dS, ddS = _smooth5(abs(u) / wd)
        if rr > 0.0 and (dS != 0.0 or ddS != 0.0):
            _radial(rr, e0, e1, e2, sgn * dS / wd, ddS / (wd * wd), w, W_GT, W_HT, want_j)
        return S
    if kind == R_PLANE:
        n0 = data[r + 4]
        n1 = data[r + 5]
        n2 = data[r + 6]
        wd = data[r + 7]
        s = (x0 - data[r + 1]) * n0 + (x1 - data[r + 2]) * n1 + (x2 - data[r + 3]) * n2
        sgn = 1.0 if s >= 0.0 else -1.0
        S, dS, ddS = _smooth5(abs(s) / wd)
        a = sgn * dS / wd
        w[W_GT] = a * n0
        w[W_GT + 1] = a * n1
        w[W_GT + 2] = a * n2
        if want_j:
            b = ddS / (wd * wd)
            w[W_HT] = b * n0 * n0
            w[W_HT + 4] = b * n1 * n1
            w[W_HT + 8] = b * n2 * n2
            h01 = b * n0 * n1
            h02 = b * n0 * n2
            h12 = b * n1 * n2
            w[W_HT + 1] = h01
            w[W_HT + 3] = h01
            w[W_HT + 2] = h02
            w[W_HT + 6] = h02
            w[W_HT + 5] = h12
            w[W_HT + 7] = h12
        return S
    return 1.0


@_kernel("b1(A, i8, i8, i8, f8, f8, f8, f8, i8, b1, A)")
def _apply_ramps(data, ro, nr, npairs, x0, x1, x2, L, f, want_j, w):
    """Multiply every pair's p by the product of the term's ramps; False if it is zero."""
    phi = 1.0
    _clear(w, W_GF, 3)
    if want_j:
        _clear(w, W_HF, 9)
    for k in range(nr):
        f2 = _ramp_factor(data, ro + RAMP_SIZE * k, x0, x1, x2, w, want_j)
        phi = _mul_factor(phi, f2, w, want_j)
    if phi == 0.0 and w[W_GF] == 0.0 and w[W_GF + 1] == 0.0 and w[W_GF + 2] == 0.0:
        return False
    # to local coordinates: grad_y = L F grad_x ; H_y = L^2 F H_x F^T (kept exactly symmetric)
    for i in range(3):
        w[W_GT + i] = L * (data[f + 3 * i] * w[W_GF] + data[f + 3 * i + 1] * w[W_GF + 1]
                           + data[f + 3 * i + 2] * w[W_GF + 2])
    if want_j:
        for i in range(3):
            for j in range(i, 3):
                s = 0.0
                for a in range(3):
                    fia = data[f + 3 * i + a]
                    for b in range(3):
                        s += fia * w[W_HF + 3 * a + b] * data[f + 3 * j + b]
                w[W_HT + 3 * i + j] = L * L * s
                w[W_HT + 3 * j + i] = L * L * s
    for k in range(npairs):
        _mul_pair(k, phi, w, W_GT, W_HT, want_j)
    return True


# ---------------------------------------------------------------------------------- one term
@_kernel("void(Ai, Ai, A, i8, f8, f8, f8, f8, f8, b1, A, A)")
def _term_add(kinds, offsets, data, term, x0, x1, x2, t, coef, want_j, out, w):
    """out[0:3] += coef * v_term(x, t); out[3:12] += coef * J_term (row-major) when want_j."""
    o = offsets[term]
    kind = kinds[term]
    tau = data[o + 1] * t + data[o + 2]
    ne = int(data[o + 3])
    nr = int(data[o + 4])
    L = data[o + 12]
    f = o + 13
    d0 = x0 - (data[o + 6] + tau * data[o + 9])
    d1 = x1 - (data[o + 7] + tau * data[o + 10])
    d2 = x2 - (data[o + 8] + tau * data[o + 11])
    inv_l = 1.0 / L
    y0 = (data[f] * d0 + data[f + 1] * d1 + data[f + 2] * d2) * inv_l
    y1 = (data[f + 3] * d0 + data[f + 4] * d1 + data[f + 5] * d2) * inv_l
    y2 = (data[f + 6] * d0 + data[f + 7] * d1 + data[f + 8] * d2) * inv_l
    po = o + HEADER + ENV_SIZE * ne + RAMP_SIZE * nr
    npairs = _local(kind, data, po, y0, y1, y2, tau, want_j, w)
    if npairs == 0:
        return
    if nr > 0:
        if not _apply_ramps(data, o + HEADER + ENV_SIZE * ne, nr, npairs, x0, x1, x2, L, f,
                            want_j, w):
            return
    # local velocity and Jacobian: v = sum_k grad p_k x grad q_k
    v0 = 0.0
    v1 = 0.0
    v2 = 0.0
    if want_j:
        _clear(w, W_JL, 9)
    for k in range(npairs):
        gp = W_GP + 3 * k
        gq = W_GQ + 3 * k
        a0, a1, a2 = w[gp], w[gp + 1], w[gp + 2]
        b0, b1, b2 = w[gq], w[gq + 1], w[gq + 2]
        v0 += a1 * b2 - a2 * b1
        v1 += a2 * b0 - a0 * b2
        v2 += a0 * b1 - a1 * b0
        if want_j:
            hp = W_HP + 9 * k
            hq = W_HQ + 9 * k
            for l in range(3):
                h0, h1, h2 = w[hp + l], w[hp + 3 + l], w[hp + 6 + l]
                m0, m1, m2 = w[hq + l], w[hq + 3 + l], w[hq + 6 + l]
                w[W_JL + l] += (h1 * b2 - h2 * b1) + (a1 * m2 - a2 * m1)
                w[W_JL + 3 + l] += (h2 * b0 - h0 * b2) + (a2 * m0 - a0 * m2)
                w[W_JL + 6 + l] += (h0 * b1 - h1 * b0) + (a0 * m1 - a1 * m0)
    # back to world: v = coef L F^T vl ; J = coef F^T Jl F
    cl = coef * L
    for i in range(3):
        out[i] += cl * (data[f + i] * v0 + data[f + 3 + i] * v1 + data[f + 6 + i] * v2)
    if want_j:
        for i in range(3):
            for a in range(3):
                fai = data[f + 3 * a + i]
                if fai != 0.0:
                    for j in range(3):
                        s = 0.0
                        for b in range(3):
                            s += w[W_JL + 3 * a + b] * data[f + 3 * b + j]
                        out[3 + 3 * i + j] += coef * fai * s


@_kernel("f8(A, i8, f8)")
def term_coef(data, o, t):
    """strength * rate * product of envelopes of the term at offset o, at time t."""
    c = data[o] * data[o + 1]
    ne = int(data[o + 3])
    for e in range(ne):
        if c == 0.0:
            break
        c *= _env_value(data, o + HEADER + ENV_SIZE * e, t)
    return c


@_kernel("void(Ai, Ai, A, f8, f8, f8, f8, b1, A, A)")
def eval_point(kinds, offsets, data, x0, x1, x2, t, want_j, out, w):
    """Velocity (and Jacobian when want_j) of a field program at world point x, time t.

    Parameters: kinds (m,) int64, offsets (m+1,) int64, data (k,) float64, x0, x1, x2 floats,
    t float, want_j bool, out (12,) float64 receives v in out[0:3] and, when want_j, the
    Jacobian J[a, b] = d v_a / d x_b in out[3 + 3 a + b]; w from :func:`make_work`.
    """
    n = 12 if want_j else 3
    for i in range(n):
        out[i] = 0.0
    for term in range(len(kinds)):
        c = term_coef(data, offsets[term], t)
        if c != 0.0:
            _term_add(kinds, offsets, data, term, x0, x1, x2, t, c, want_j, out, w)


@_kernel("void(Ai, Ai, A, f8, f8, f8, f8, A2, i8, A, A)")
def _velocity_coefs(kinds, offsets, data, x0, x1, x2, t, coefs, row, out, w):
    """Velocity only (out[0:3]) with the terms' coefficients at t given: coefs[row, term]
    (:func:`term_coef` depends on t only, so a batch computes it once per stage time)."""
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    for term in range(len(kinds)):
        c = coefs[row, term]
        if c != 0.0:
            _term_add(kinds, offsets, data, term, x0, x1, x2, t, c, False, out, w)


@nb.njit(cache=True, error_model="numpy")
def _rk4_coefs(kinds, offsets, data, t0, h, n_steps):
    """(3 n_steps, m) term coefficients at the RK4 stage times t, t + h / 2, t + h of every
    step (t = t0 + s h, the times ``_rk4_range`` evaluates at)."""
    m = len(kinds)
    coefs = np.empty((3 * n_steps, m))
    hh = 0.5 * h
    for s in range(n_steps):
        t = t0 + s * h
        for term in range(m):
            o = offsets[term]
            coefs[3 * s, term] = term_coef(data, o, t)
            coefs[3 * s + 1, term] = term_coef(data, o, t + hh)
            coefs[3 * s + 2, term] = term_coef(data, o, t + h)
    return coefs


# ---------------------------------------------------------------------------------- batches
# Each batch operation is a range kernel (no allocation, no reference counting) driven either
# serially or by a prange over blocks. Small batches run serially: a parallel launch costs far
# more than the work when the machine is busy.
_BLOCKS = 64


@_kernel("void(Ai, Ai, A, A2, f8, b1, A2, A3, i8, i8, A, A)")
def _eval_range(kinds, offsets, data, pts, t, want_j, v_out, j_out, lo, hi, out, w):
    for i in range(lo, hi):
        eval_point(kinds, offsets, data, pts[i, 0], pts[i, 1], pts[i, 2], t, want_j, out, w)
        v_out[i, 0] = out[0]
        v_out[i, 1] = out[1]
        v_out[i, 2] = out[2]
        if want_j:
            for a in range(3):
                for c in range(3):
                    j_out[i, a, c] = out[3 + 3 * a + c]


@_kernel("void(Ai, Ai, A, A2, f8, A, B, f8, A, i8, i8, A, A)")
def _bound_range(kinds, offsets, data, pts, ta, cmax, moving, const, bound, lo, hi, res, w):
    m = len(kinds)
    for i in range(lo, hi):
        tot = const
        for term in range(m):
            if cmax[term] == 0.0 or moving[term]:
                continue
            for c in range(12):
                res[c] = 0.0
            _term_add(kinds, offsets, data, term, pts[i, 0], pts[i, 1], pts[i, 2], ta, 1.0,
                      True, res, w)
            s = 0.0
            for c in range(3, 12):
                s += res[c] * res[c]
            tot += cmax[term] * math.sqrt(s)
        bound[i] = tot


@_kernel("void(Ai, Ai, A, A2, f8, f8, i8, A2, A2, i8, i8, A2, A)")
def _rk4_range(kinds, offsets, data, pts, t0, h, n_steps, coefs, out, lo, hi, k, w):
    hh = 0.5 * h
    h6 = h / 6.0
    for i in range(lo, hi):
        x0 = pts[i, 0]
        x1 = pts[i, 1]
        x2 = pts[i, 2]
        for s in range(n_steps):
            t = t0 + s * h
            # one call site for the four stages keeps a single inlined copy of the evaluator
            for st in range(4):
                if st == 0:  # (k is not read: 0 * garbage could be NaN)
                    y0, y1, y2, ts = x0, x1, x2, t
                else:
                    a = h if st == 3 else hh
                    y0 = x0 + a * k[st - 1, 0]
                    y1 = x1 + a * k[st - 1, 1]
                    y2 = x2 + a * k[st - 1, 2]
                    ts = t + a
                row = 3 * s + (0 if st == 0 else (2 if st == 3 else 1))
                _velocity_coefs(kinds, offsets, data, y0, y1, y2, ts, coefs, row, k[st], w)
            # an increment of exactly 0 is skipped: fixed points (and signed zeros) stay bit
            # for bit
            inc = h6 * ((k[0, 0] + k[3, 0]) + 2.0 * (k[1, 0] + k[2, 0]))
            if inc != 0.0:
                x0 += inc
            inc = h6 * ((k[0, 1] + k[3, 1]) + 2.0 * (k[1, 1] + k[2, 1]))
            if inc != 0.0:
                x1 += inc
            inc = h6 * ((k[0, 2] + k[3, 2]) + 2.0 * (k[1, 2] + k[2, 2]))
            if inc != 0.0:
                x2 += inc
        out[i, 0] = x0
        out[i, 1] = x1
        out[i, 2] = x2


@nb.njit(cache=True, error_model="numpy")
def _term_bounds(kinds, offsets, data, ta, tb):
    """Largest |coef| of every term over [ta, tb], moving flags, and the moving terms' sum."""
    m = len(kinds)
    cmax = np.empty(m)
    moving = np.zeros(m, dtype=np.bool_)
    const = 0.0
    for term in range(m):
        o = offsets[term]
        c = abs(data[o] * data[o + 1])
        for e in range(int(data[o + 3])):
            c *= _env_absmax(data, o + HEADER + ENV_SIZE * e, ta, tb)
        cmax[term] = c
        moving[term] = (data[o + 9] != 0.0 or data[o + 10] != 0.0 or data[o + 11] != 0.0)
        if moving[term] and c > 0.0:
            const += c * data[o + 5]
    return cmax, moving, const


@nb.njit(parallel=True, cache=True, error_model="numpy")
def eval_batch(kinds, offsets, data, pts, t, want_j, v_out, j_out):
    """v_out (n, 3) and, when want_j, j_out (n, 3, 3) at pts (n, 3) (parallel)."""
    n = pts.shape[0]
    nb_ = max(1, min(n, _BLOCKS))
    for b in nb.prange(nb_):
        _eval_range(kinds, offsets, data, pts, t, want_j, v_out, j_out, b * n // nb_,
                    (b + 1) * n // nb_, np.empty(12), make_work())


@nb.njit(cache=True, error_model="numpy")
def eval_serial(kinds, offsets, data, pts, t, want_j, v_out, j_out):
    """Serial :func:`eval_batch`."""
    _eval_range(kinds, offsets, data, pts, t, want_j, v_out, j_out, 0, pts.shape[0],
                np.empty(12), make_work())


@nb.njit(parallel=True, cache=True, error_model="numpy")
def jacobian_bound_batch(kinds, offsets, data, pts, ta, tb, out):
    """Per point: sum over terms of max|coef| on [ta, tb] * |J_term(x, ta)|_F (unit coef).

    Terms whose center moves use their spatial sup (header slot 5) instead of the value at x.
    """
    cmax, moving, const = _term_bounds(kinds, offsets, data, ta, tb)
    n = pts.shape[0]
    nb_ = max(1, min(n, _BLOCKS))
    for b in nb.prange(nb_):
        _bound_range(kinds, offsets, data, pts, ta, cmax, moving, const, out, b * n // nb_,
                     (b + 1) * n // nb_, np.empty(12), make_work())


@nb.njit(cache=True, error_model="numpy")
def jacobian_bound_serial(kinds, offsets, data, pts, ta, tb, out):
    """Serial :func:`jacobian_bound_batch`."""
    cmax, moving, const = _term_bounds(kinds, offsets, data, ta, tb)
    _bound_range(kinds, offsets, data, pts, ta, cmax, moving, const, out, 0, pts.shape[0],
                 np.empty(12), make_work())


@nb.njit(parallel=True, cache=True, error_model="numpy")
def rk4_batch(kinds, offsets, data, pts, t0, h, n_steps, out):
    """Classical RK4 with n_steps uniform steps of h from t0, every point independently."""
    n = pts.shape[0]
    nb_ = max(1, min(n, _BLOCKS))
    coefs = _rk4_coefs(kinds, offsets, data, t0, h, n_steps)
    for b in nb.prange(nb_):
        _rk4_range(kinds, offsets, data, pts, t0, h, n_steps, coefs, out, b * n // nb_,
                   (b + 1) * n // nb_, np.zeros((4, 12)), make_work())


@nb.njit(cache=True, error_model="numpy")
def rk4_serial(kinds, offsets, data, pts, t0, h, n_steps, out):
    """Serial :func:`rk4_batch`."""
    _rk4_range(kinds, offsets, data, pts, t0, h, n_steps,
               _rk4_coefs(kinds, offsets, data, t0, h, n_steps), out, 0, pts.shape[0],
               np.zeros((4, 12)), make_work())


# ---------------------------------------------------------------------------------- splitting
@_kernel("void(A, i8, i8, A, f8)")
def _abc_shear(data, o, part, x, h):
    """Exact flow for time h of one shear part (0: A, 1: B, 2: C) of the ABC term at offset o."""
    L = data[o + 12]
    f = o + 13
    po = o + HEADER + ENV_SIZE * int(data[o + 3]) + RAMP_SIZE * int(data[o + 4])
    amp = data[po + part]
    coef = data[o] * data[o + 1] * h * L / _PI * amp
    if coef == 0.0:
        return
    # the layer coordinate: A -> z2, B -> z0, C -> z1
    j = 2 if part == 0 else (0 if part == 1 else 1)
    z = _PI / L * (data[f + 3 * j] * (x[0] - data[o + 6]) + data[f + 3 * j + 1] * (x[1] - data[o + 7])
                   + data[f + 3 * j + 2] * (x[2] - data[o + 8]))
    sz = math.sin(z)
    cz = math.cos(z)
    if part == 0:    # (A sin z2, A cos z2, 0)
        ea, eb, fa, fb = 0, 1, sz, cz
    elif part == 1:  # (0, B sin z0, B cos z0)
        ea, eb, fa, fb = 1, 2, sz, cz
    else:            # (C cos z1, 0, C sin z1)
        ea, eb, fa, fb = 0, 2, cz, sz
    for c in range(3):
        inc = coef * (fa * data[f + 3 * ea + c] + fb * data[f + 3 * eb + c])
        if inc != 0.0:
            x[c] += inc


@_kernel("void(Ai, A, A, f8)")
def _strang(offsets, data, x, h):
    m = len(offsets) - 1
    ns = 3 * m
    for k in range(ns - 1):
        _abc_shear(data, offsets[k // 3], k % 3, x, 0.5 * h)
    _abc_shear(data, offsets[(ns - 1) // 3], (ns - 1) % 3, x, h)
    for k in range(ns - 2, -1, -1):
        _abc_shear(data, offsets[k // 3], k % 3, x, 0.5 * h)


@_kernel("void(Ai, A, A2, f8, i8, i8, A2, i8, i8, A)")
def _split_range(offsets, data, pts, h, n_steps, order, out, lo, hi, x):
    w1 = 1.0 / (2.0 - 2.0 ** (1.0 / 3.0))
    w0 = 1.0 - 2.0 * w1
    for i in range(lo, hi):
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


@nb.njit(parallel=True, cache=True, error_model="numpy")
def split_batch(offsets, data, pts, h, n_steps, order, out):
    """Strang (order 2) or Yoshida triple-jump (order 4) splitting of sums of ABC shears."""
    n = pts.shape[0]
    nb_ = max(1, min(n, _BLOCKS))
    for b in nb.prange(nb_):
        _split_range(offsets, data, pts, h, n_steps, order, out, b * n // nb_,
                     (b + 1) * n // nb_, np.empty(3))


@nb.njit(cache=True, error_model="numpy")
def split_serial(offsets, data, pts, h, n_steps, order, out):
    """Serial :func:`split_batch`."""
    _split_range(offsets, data, pts, h, n_steps, order, out, 0, pts.shape[0], np.empty(3))
