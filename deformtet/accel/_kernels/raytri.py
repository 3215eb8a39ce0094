"""Private numba kernels of the watertight ray/triangle test and the brute-force oracle.

The test is the one of Woop, Benthin and Wald, "Watertight Ray/Triangle Intersection",
JCGT 2(1), 2013: the ray is mapped by a shear/scale to the +z axis of a ray-local frame (the
dominant direction axis becomes z), the triangle vertices are transformed into that frame, and
the three 2D edge functions U, V, W are evaluated. A point on an edge shared by two triangles
gives the same edge value (up to sign) in both triangles, because it is computed from the same
transformed vertex coordinates with the same operations; so a ray can never slip through the
crack between two triangles, and a ray through a shared edge or vertex hits at least one of them.
The test is two-sided (no back-face culling). Everything is evaluated in float64; the paper's
double-precision fallback for exactly-zero edge values is therefore not needed. One addition:
when the determinant U + V + W is within the rounding error of the products that form U, V, W,
the ray lies in the triangle's plane up to roundoff and the test reports a miss (otherwise
rounding noise in a coplanar configuration gives a nonzero determinant and an arbitrary t).

Conventions: directions need not be unit for the test itself, but the package's rays have unit
directions, so ``t`` is a distance. A hit requires ``0 < t < t_best``; a miss is ``inf``.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange
from numba.types import Tuple, f8, i8

_CHUNK = 64
#: A hit is rejected as "ray parallel to the plane" when |U + V + W| is below this multiple of
#: the magnitudes of the six products that form U, V, W (16 units of float64 roundoff): their
#: rounding error bound, so det has no reliable sign (Woop et al. fall back to double precision
#: there; in double precision already, the configuration is coplanar up to roundoff).
_PARALLEL_REL = 16.0 * 2.0**-52


@njit([Tuple((i8, i8, i8, f8, f8, f8))(f8, f8, f8)], cache=True)
def _prepare_ray(dx, dy, dz):
    """Per-ray constants of the watertight test: permutation (kx, ky, kz) and shear (sx, sy, sz)."""
    ax = abs(dx)
    ay = abs(dy)
    az = abs(dz)
    kz = 0
    if ay > ax:
        kz = 1
        if az > ay:
            kz = 2
    elif az > ax:
        kz = 2
    kx = kz + 1
    if kx == 3:
        kx = 0
    ky = kx + 1
    if ky == 3:
        ky = 0
    if kz == 0:
        dkz = dx
    elif kz == 1:
        dkz = dy
    else:
        dkz = dz
    # keep the winding of the triangle when the dominant component is negative
    if dkz < 0.0:
        tmp = kx
        kx = ky
        ky = tmp
    d = (dx, dy, dz)
    sz = 1.0 / dkz
    sx = d[kx] * sz
    sy = d[ky] * sz
    return kx, ky, kz, sx, sy, sz


@njit([f8(f8, f8, f8, i8, i8, i8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8)],
      cache=True)
def _hit_t(ox, oy, oz, kx, ky, kz, sx, sy, sz,
           ax_, ay_, az_, bx_, by_, bz_, cx_, cy_, cz_, t_best):
    """Distance to the triangle (a, b, c) if ``0 < t < t_best``, else ``inf``."""
    a = (ax_ - ox, ay_ - oy, az_ - oz)
    b = (bx_ - ox, by_ - oy, bz_ - oz)
    c = (cx_ - ox, cy_ - oy, cz_ - oz)
    akz = a[kz]
    bkz = b[kz]
    ckz = c[kz]
    Ax = a[kx] - sx * akz
    Ay = a[ky] - sy * akz
    Bx = b[kx] - sx * bkz
    By = b[ky] - sy * bkz
    Cx = c[kx] - sx * ckz
    Cy = c[ky] - sy * ckz
    U = Cx * By - Cy * Bx
    V = Ax * Cy - Ay * Cx
    W = Bx * Ay - By * Ax
    if (U < 0.0 or V < 0.0 or W < 0.0) and (U > 0.0 or V > 0.0 or W > 0.0):
        return np.inf
    det = U + V + W
    # a ray (numerically) parallel to the triangle's plane: det is rounding noise, t garbage
    mag = (abs(Cx * By) + abs(Cy * Bx) + abs(Ax * Cy) + abs(Ay * Cx)
           + abs(Bx * Ay) + abs(By * Ax))
    if abs(det) <= _PARALLEL_REL * mag:
        return np.inf
    T = U * (sz * akz) + V * (sz * bkz) + W * (sz * ckz)
    if det < 0.0:
        T = -T
        det = -det
    if T <= 0.0:
        return np.inf
    # compare the rounded t itself, so that the closest hit does not depend on test order
    t = T / det
    if t >= t_best:
        return np.inf
    return t


@njit([f8(f8, f8, f8, i8, i8, i8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8)], cache=True)
def _plane_t(ox, oy, oz, kx, ky, kz, sx, sy, sz,
             ax_, ay_, az_, bx_, by_, bz_, cx_, cy_, cz_):
    """Signed distance to the triangle's plane from the same edge functions (nan if parallel)."""
    a = (ax_ - ox, ay_ - oy, az_ - oz)
    b = (bx_ - ox, by_ - oy, bz_ - oz)
    c = (cx_ - ox, cy_ - oy, cz_ - oz)
    akz = a[kz]
    bkz = b[kz]
    ckz = c[kz]
    Ax = a[kx] - sx * akz
    Ay = a[ky] - sy * akz
    Bx = b[kx] - sx * bkz
    By = b[ky] - sy * bkz
    Cx = c[kx] - sx * ckz
    Cy = c[ky] - sy * ckz
    U = Cx * By - Cy * Bx
    V = Ax * Cy - Ay * Cx
    W = Bx * Ay - By * Ax
    det = U + V + W
    if det == 0.0:
        return np.nan
    T = U * (sz * akz) + V * (sz * bkz) + W * (sz * ckz)
    return T / det


@njit(parallel=True, cache=True)
def _brute_force_kernel(vertices, faces, origins, directions, t_max, out_t, out_f):
    n_rays = origins.shape[0]
    n_faces = faces.shape[0]
    n_chunks = (n_rays + _CHUNK - 1) // _CHUNK
    for c in prange(n_chunks):
        for r in range(c * _CHUNK, min(n_rays, (c + 1) * _CHUNK)):
            ox = origins[r, 0]
            oy = origins[r, 1]
            oz = origins[r, 2]
            kx, ky, kz, sx, sy, sz = _prepare_ray(directions[r, 0], directions[r, 1],
                                                  directions[r, 2])
            best = t_max[r]
            best_f = -1
            for f in range(n_faces):
                i0 = faces[f, 0]
                i1 = faces[f, 1]
                i2 = faces[f, 2]
                t = _hit_t(ox, oy, oz, kx, ky, kz, sx, sy, sz,
                           vertices[i0, 0], vertices[i0, 1], vertices[i0, 2],
                           vertices[i1, 0], vertices[i1, 1], vertices[i1, 2],
                           vertices[i2, 0], vertices[i2, 1], vertices[i2, 2], best)
                if t < best:  # strict: ties keep the lowest face index
                    best = t
                    best_f = f
            if best_f >= 0:
                out_t[r] = best
            else:
                out_t[r] = np.inf
            out_f[r] = best_f


@njit(parallel=True, cache=True)
def _face_distance_kernel(vertices, faces, origins, directions, face, out_t, out_inside):
    n_rays = origins.shape[0]
    for r in prange(n_rays):
        f = face[r]
        if f < 0:
            out_t[r] = np.inf
            out_inside[r] = False
            continue
        ox = origins[r, 0]
        oy = origins[r, 1]
        oz = origins[r, 2]
        kx, ky, kz, sx, sy, sz = _prepare_ray(directions[r, 0], directions[r, 1],
                                              directions[r, 2])
        i0 = faces[f, 0]
        i1 = faces[f, 1]
        i2 = faces[f, 2]
        t = _hit_t(ox, oy, oz, kx, ky, kz, sx, sy, sz,
                   vertices[i0, 0], vertices[i0, 1], vertices[i0, 2],
                   vertices[i1, 0], vertices[i1, 1], vertices[i1, 2],
                   vertices[i2, 0], vertices[i2, 1], vertices[i2, 2], np.inf)
        if t < np.inf:
            out_t[r] = t
            out_inside[r] = True
        else:
            out_t[r] = _plane_t(ox, oy, oz, kx, ky, kz, sx, sy, sz,
                                vertices[i0, 0], vertices[i0, 1], vertices[i0, 2],
                                vertices[i1, 0], vertices[i1, 1], vertices[i1, 2],
                                vertices[i2, 0], vertices[i2, 1], vertices[i2, 2])
            out_inside[r] = False


@njit([i8(f8[:, ::1], f8[:, ::1])], cache=True)
def _check_rays(origins, directions):
    """0 if all rays are valid, 1 for a non-finite value, 2 for a zero direction."""
    for r in range(origins.shape[0]):
        for c in range(3):
            x = origins[r, c]
            if not (x - x == 0.0):  # nan or inf
                return 1
        dx = directions[r, 0]
        dy = directions[r, 1]
        dz = directions[r, 2]
        if not (dx - dx == 0.0 and dy - dy == 0.0 and dz - dz == 0.0):
            return 1
        if dx == 0.0 and dy == 0.0 and dz == 0.0:
            return 2
    return 0
