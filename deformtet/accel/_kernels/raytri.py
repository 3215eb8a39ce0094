"""Watertight ray/triangle intersection and a brute-force oracle.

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


# ----------------------------------------------------------------------------------------------
# Python layer


def as_rays(origins, directions, t_max=None):
    """Validate and convert a ray batch.

    Parameters
    ----------
    origins : (r, 3) float
    directions : (r, 3) float, nonzero (unit for ``t`` to be a distance)
    t_max : None, float or (r,) float
        Hits need ``t < t_max``; ``None`` means ``inf``.

    Returns
    -------
    origins, directions : (r, 3) float64, C-contiguous
    t_max : (r,) float64
    """
    o = np.ascontiguousarray(origins, dtype=np.float64)
    d = np.ascontiguousarray(directions, dtype=np.float64)
    # a read-only view that is already contiguous (one ray of a camera's broadcast origins) is
    # returned as it is; the kernels take writable arrays
    o = o if o.flags.writeable else o.copy()
    d = d if d.flags.writeable else d.copy()
    if o.ndim != 2 or o.shape[1] != 3:
        raise ValueError(f"origins must have shape (r, 3), got {o.shape}; reshape to (-1, 3)")
    if d.shape != o.shape:
        raise ValueError(f"directions must have the same shape as origins {o.shape}, got {d.shape}")
    bad = _check_rays(o, d)
    if bad == 1:
        raise ValueError("origins and directions must be finite; drop or fix the NaN/inf rays")
    if bad == 2:
        raise ValueError("every direction must be nonzero; normalize the directions first")
    if t_max is None:
        tm = np.full(len(o), np.inf)
    else:
        tm = np.ascontiguousarray(np.broadcast_to(np.asarray(t_max, dtype=np.float64), (len(o),)))
        if np.isnan(tm).any():
            raise ValueError("t_max must not be NaN; use inf for an unbounded ray")
    return o, d, tm


def as_mesh(vertices, faces):
    """Validate and convert a triangle mesh.

    Returns
    -------
    vertices : (n, 3) float64, C-contiguous
    faces : (f, 3) int64, C-contiguous
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (n, 3), got {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError("vertices must be finite; the mesh has NaN or inf coordinates")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (f, 3) (triangles), got {f.shape}; "
                         "triangulate the mesh first (e.g. trimesh)")
    if f.size and not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be integer vertex indices, got dtype {f.dtype}")
    f = np.ascontiguousarray(f, dtype=np.int64)
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"faces index vertices outside 0..{len(v) - 1}; "
                         "the face array does not belong to this vertex array")
    return v, f


def brute_force_intersect(vertices, faces, origins, directions, t_max=None):
    """Closest hit of every ray against every triangle (the oracle; O(r * f)).

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (f, 3) int
    origins : (r, 3) float64
    directions : (r, 3) float64, unit
    t_max : None, float or (r,) float64
        Only hits with ``0 < t < t_max`` count (``None``: unbounded).

    Returns
    -------
    t : (r,) float64
        Distance to the closest hit, ``inf`` for a miss.
    face : (r,) int64
        Index of the hit face, ``-1`` for a miss. Exact ties keep the lowest index.
    """
    v, f = as_mesh(vertices, faces)
    o, d, tm = as_rays(origins, directions, t_max)
    t = np.empty(len(o))
    face = np.empty(len(o), dtype=np.int64)
    _brute_force_kernel(v, f, o, d, tm, t, face)
    return t, face


def ray_face_distance(vertices, faces, origins, directions, face):
    """Float64 distance along each ray to its given face, from the watertight test.

    Used to refine a float32 hit distance reported by another backend.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (f, 3) int
    origins, directions : (r, 3) float64
    face : (r,) int, ``-1`` for a miss

    Returns
    -------
    t : (r,) float64
        The watertight hit distance when the float64 test accepts the face; otherwise the
        distance to the face's plane (so a near-edge hit keeps a precise depth); ``inf`` where
        ``face == -1``.
    inside : (r,) bool
        True where the float64 watertight test accepts the face.
    """
    v, f = as_mesh(vertices, faces)
    o, d, _ = as_rays(origins, directions)
    fc = np.ascontiguousarray(face, dtype=np.int64)
    if fc.shape != (len(o),):
        raise ValueError(f"face must have shape ({len(o)},), got {fc.shape}")
    t = np.empty(len(o))
    inside = np.empty(len(o), dtype=np.bool_)
    _face_distance_kernel(v, f, o, d, fc, t, inside)
    return t, inside
