"""Measure pytetwild (fTetWild) options against build time and surface accuracy.

The pipeline tetrahedralizes the scene surface PLUS a closed axis-aligned domain box
(12 triangles) around it, keeps fTetWild's filtered output (which then fills the box),
labels every tet by the winding number of the input surface at its centroid, and takes
the label changes as the constrained surface.  This script reproduces exactly that and
measures, per configuration:

- build seconds (the pytetwild call only, in a child process with a hard timeout),
- n_points, n_tets, n_surface_tris (boundary of the label > 0 region),
- whether that constrained surface is closed (every edge in exactly two triangles),
- tets that are not positively oriented (exact predicate),
- the surface error of the constrained surface against the input: Hausdorff distance
  (max of both one-sided distances, each over dense area-uniform samples plus all
  vertices, exact point-to-triangle distances) and the symmetric mean distance,
  both RELATIVE TO THE SURFACE'S bounding-box diagonal,
- the minimum dihedral angle and the number of slivers (min dihedral < 5 degrees).

fTetWild's ``epsilon`` and ``edge_length_fac`` are relative to the INPUT's bounding-box
diagonal, which includes the domain box.  Configurations here are given relative to the
surface diagonal and converted: ``epsilon = eps_rel_surface * diag_surface / diag_box``,
``edge_length_abs = edge_rel_surface * diag_surface``.

Usage::

    PYTHONPATH=. python bench/bench_tetwild_options.py --quick      # three elephant builds, a few minutes
    PYTHONPATH=. python bench/bench_tetwild_options.py --mesh elephant bull --plan sweep
    PYTHONPATH=. python bench/bench_tetwild_options.py --mesh armadillo --plan armadillo \
        --timeout 900 --cpu-timeout 480 --log logs --jsonl results.jsonl

Each configuration runs in its own child process (one at a time); a build that exceeds
``--timeout`` seconds is killed and recorded as "timeout", a child that dies by a signal
as "crash (SIGNAME)".  Results are printed as a table and optionally appended to a JSON
lines file as they arrive.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numba as nb
import numpy as np

DATA = Path(__file__).resolve().parents[1] / "deformtet" / "data"
DEFAULT_PAD_REL = 0.25   # domain box padding, per side, as a fraction of the surface diagonal
SLIVER_DEG = 5.0


# ----------------------------------------------------------------------------------------
# configurations
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Config:
    """One pytetwild configuration, lengths relative to the SURFACE diagonal."""

    name: str
    eps_rel_surface: float = 1e-3
    edge_rel_surface: float | None = None     # None: pytetwild's edge_length_fac default
    optimize: bool = True
    num_opt_iter: int = 80
    stop_energy: float = 10.0
    coarsen: bool = False
    simplify: bool = True
    sizing: tuple[float, float] | None = None  # (near, far) target lengths rel. surface diag

    def kwargs(self, diag_surface: float, diag_input: float) -> dict:
        """The exact pytetwild.tetrahedralize keyword arguments for this input."""
        kw = dict(
            epsilon=self.eps_rel_surface * diag_surface / diag_input,
            optimize=self.optimize,
            simplify=self.simplify,
            stop_energy=self.stop_energy,
            coarsen=self.coarsen,
            num_opt_iter=self.num_opt_iter,
        )
        if self.edge_rel_surface is not None:
            kw["edge_length_abs"] = self.edge_rel_surface * diag_surface
        return kw


def _c(name, **kw) -> Config:
    return Config(name=name, **kw)


PLANS: dict[str, list[Config]] = {
    # a handful of points that show the trend in a few minutes
    "quick": [
        _c("default"),
        _c("eps2e-3_L0.1_it5", eps_rel_surface=2e-3, edge_rel_surface=0.1, num_opt_iter=5),
        _c("eps2e-3_L0.1_it0", eps_rel_surface=2e-3, edge_rel_surface=0.1, num_opt_iter=0),
    ],
    # one-factor-at-a-time around a fast base, plus combinations
    "sweep": [
        _c("default"),
        _c("noopt", optimize=False),
        _c("eps1e-3_L0.05_it80"),  # same as default but with an absolute edge length
        *[_c(f"eps{e:g}_L0.1_it20", eps_rel_surface=e, edge_rel_surface=0.1, num_opt_iter=20)
          for e in (1e-3, 2e-3, 5e-3, 1e-2)],
        *[_c(f"eps2e-3_L{L:g}_it20", eps_rel_surface=2e-3, edge_rel_surface=L, num_opt_iter=20)
          for L in (0.05, 0.2)],
        *[_c(f"eps2e-3_L0.1_it{n}", eps_rel_surface=2e-3, edge_rel_surface=0.1, num_opt_iter=n)
          for n in (0, 5, 80)],
        _c("eps2e-3_L0.1_noopt", eps_rel_surface=2e-3, edge_rel_surface=0.1, optimize=False),
        *[_c(f"eps2e-3_L0.1_it20_E{s:g}", eps_rel_surface=2e-3, edge_rel_surface=0.1,
             num_opt_iter=20, stop_energy=s) for s in (20, 50)],
        _c("eps2e-3_L0.1_it20_coarsen", eps_rel_surface=2e-3, edge_rel_surface=0.1,
           num_opt_iter=20, coarsen=True),
        _c("eps2e-3_L0.2_it5_coarsen", eps_rel_surface=2e-3, edge_rel_surface=0.2,
           num_opt_iter=5, coarsen=True),
        _c("eps2e-3_L0.2_it5_E50", eps_rel_surface=2e-3, edge_rel_surface=0.2,
           num_opt_iter=5, stop_energy=50),
        _c("eps2e-3_L0.05_it20_size0.05-0.5", eps_rel_surface=2e-3, edge_rel_surface=0.05,
           num_opt_iter=20, sizing=(0.05, 0.5)),
        _c("eps2e-3_L0.2_it20_size0.05-0.5", eps_rel_surface=2e-3, edge_rel_surface=0.2,
           num_opt_iter=20, sizing=(0.05, 0.5)),
        _c("eps2e-3_L0.1_it20_nosimplify", eps_rel_surface=2e-3, edge_rel_surface=0.1,
           num_opt_iter=20, simplify=False),
    ],
    # the few large-mesh points
    "armadillo": [
        _c("eps2e-3_L0.2_it5_nosimplify", eps_rel_surface=2e-3, edge_rel_surface=0.2,
           num_opt_iter=5, simplify=False),
        _c("eps2e-3_L0.2_it20_nosimplify", eps_rel_surface=2e-3, edge_rel_surface=0.2,
           num_opt_iter=20, simplify=False),
        _c("eps1e-3_L0.2_it5_nosimplify", eps_rel_surface=1e-3, edge_rel_surface=0.2,
           num_opt_iter=5, simplify=False),
        _c("eps2e-3_L0.2_it5", eps_rel_surface=2e-3, edge_rel_surface=0.2, num_opt_iter=5),
        _c("eps2e-3_L0.2_it0", eps_rel_surface=2e-3, edge_rel_surface=0.2, num_opt_iter=0),
        _c("eps5e-3_L0.2_it5", eps_rel_surface=5e-3, edge_rel_surface=0.2, num_opt_iter=5),
        _c("eps2e-3_L0.2_it5_coarsen", eps_rel_surface=2e-3, edge_rel_surface=0.2,
           num_opt_iter=5, coarsen=True),
        _c("eps2e-3_L0.1_it20", eps_rel_surface=2e-3, edge_rel_surface=0.1, num_opt_iter=20),
        _c("eps1e-3_L0.2_it5", eps_rel_surface=1e-3, edge_rel_surface=0.2, num_opt_iter=5),
        _c("default"),
    ],
}


# ----------------------------------------------------------------------------------------
# input
# ----------------------------------------------------------------------------------------
# the subset of "sweep" run on the 12k-triangle bull
PLANS["bull"] = [c for c in PLANS["sweep"] if c.name in {
    "default", "noopt", "eps0.001_L0.1_it20", "eps0.002_L0.1_it20", "eps0.005_L0.1_it20",
    "eps2e-3_L0.2_it20", "eps2e-3_L0.1_it0", "eps2e-3_L0.1_it5", "eps2e-3_L0.1_it20_E20",
    "eps2e-3_L0.1_it20_E50", "eps2e-3_L0.1_it20_coarsen", "eps2e-3_L0.2_it5_coarsen",
    "eps2e-3_L0.2_it5_E50"}]


def load_surface(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) float64 and faces (f, 3) int32 of a shipped mesh (no processing)."""
    import trimesh

    path = Path(name)
    if not path.exists():
        path = DATA / f"{name}.off"
    if not path.exists():
        raise ValueError(f"no mesh {name!r}: give a path or one of "
                         f"{sorted(p.stem for p in DATA.glob('*.off'))}")
    m = trimesh.load(path, process=False, force="mesh")
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int32)


def box_surface(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed box, 8 vertices and 12 triangles with outward normals."""
    v = np.array([[lo[0] if i & 1 == 0 else hi[0],
                   lo[1] if i & 2 == 0 else hi[1],
                   lo[2] if i & 4 == 0 else hi[2]] for i in range(8)], np.float64)
    quads = [(0, 2, 3, 1), (4, 5, 7, 6),   # z = lo, z = hi
             (0, 1, 5, 4), (2, 6, 7, 3),   # y = lo, y = hi
             (0, 4, 6, 2), (1, 3, 7, 5)]   # x = lo, x = hi
    f = []
    for a, b, c, d in quads:
        f += [(a, b, c), (a, c, d)]
    return v, np.array(f, np.int32)


def scene_input(verts, faces, pad_rel=DEFAULT_PAD_REL):
    """Surface + domain box as one triangle soup, and the two diagonals."""
    lo, hi = verts.min(0), verts.max(0)
    diag_s = float(np.linalg.norm(hi - lo))
    pad = pad_rel * diag_s
    bv, bf = box_surface(lo - pad, hi + pad)
    v = np.vstack([verts, bv])
    f = np.vstack([faces, bf + len(verts)]).astype(np.int32)
    diag_in = float(np.linalg.norm(v.max(0) - v.min(0)))
    return v, f, diag_s, diag_in, (lo - pad, hi + pad)


# ----------------------------------------------------------------------------------------
# BVH over triangles: exact point-triangle distance and a Barnes-Hut winding number
# ----------------------------------------------------------------------------------------
class TriBVH:
    """Flat median-split BVH over triangles (arrays only, walked by numba kernels)."""

    def __init__(self, verts: np.ndarray, faces: np.ndarray, leaf: int = 8):
        tri = verts[faces]                                    # (f, 3, 3)
        cen = tri.mean(1)
        nodes_lo, nodes_hi, left, right, start, count = [], [], [], [], [], []
        order = np.arange(len(faces))
        stack = [(0, len(faces), -1, 0)]
        # iterative build; children are appended after their parent
        perm = order.copy()
        out = []
        while stack:
            s, e, parent, side = stack.pop()
            idx = perm[s:e]
            t = tri[idx].reshape(-1, 3)
            k = len(nodes_lo)
            nodes_lo.append(t.min(0)); nodes_hi.append(t.max(0))
            left.append(-1); right.append(-1); start.append(s); count.append(e - s)
            if parent >= 0:
                (left if side == 0 else right)[parent] = k
            if e - s > leaf:
                c = cen[idx]
                ax = int(np.argmax(c.max(0) - c.min(0)))
                mid = (e - s) // 2
                part = np.argpartition(c[:, ax], mid)
                perm[s:e] = idx[part]
                stack.append((s + mid, e, k, 1))
                stack.append((s, s + mid, k, 0))
        self.lo = np.array(nodes_lo); self.hi = np.array(nodes_hi)
        self.left = np.array(left, np.int64); self.right = np.array(right, np.int64)
        self.start = np.array(start, np.int64); self.count = np.array(count, np.int64)
        self.tri = np.ascontiguousarray(tri[perm])           # triangles in leaf order
        # dipole data per node (area vector and area-weighted centre), from the leaves up
        a = 0.5 * np.cross(self.tri[:, 1] - self.tri[:, 0], self.tri[:, 2] - self.tri[:, 0])
        area = np.linalg.norm(a, axis=1)
        cs = np.concatenate([[[0, 0, 0]], np.cumsum(a, 0)])
        wc = np.concatenate([[[0, 0, 0]], np.cumsum(self.tri.mean(1) * area[:, None], 0)])
        wa = np.concatenate([[0], np.cumsum(area)])
        s, e = self.start, self.start + self.count
        self.nvec = cs[e] - cs[s]
        ar = wa[e] - wa[s]
        self.ctr = np.where(ar[:, None] > 0, (wc[e] - wc[s]) / np.maximum(ar, 1e-300)[:, None],
                            0.5 * (self.lo + self.hi))
        self.rad = np.linalg.norm(np.maximum(np.abs(self.lo - self.ctr),
                                             np.abs(self.hi - self.ctr)), axis=1)

    def distance(self, q: np.ndarray) -> np.ndarray:
        """Exact unsigned distance (m,) of points q (m, 3) to the triangles."""
        q = np.ascontiguousarray(q, np.float64)
        return _bvh_distance(q, self.lo, self.hi, self.left, self.right, self.start,
                             self.count, self.tri)

    def winding(self, q: np.ndarray, beta: float = 2.0) -> np.ndarray:
        """Generalized winding number (m,) at points q (m, 3): exact triangles near q,
        the node's dipole (sum of area vectors at the area-weighted centre) when q is
        farther than beta * radius (Barill et al., "Fast Winding Numbers for Soups and
        Clouds", SIGGRAPH 2018, order-1 expansion)."""
        q = np.ascontiguousarray(q, np.float64)
        return _bvh_winding(q, self.left, self.right, self.start, self.count, self.tri,
                            self.nvec, self.ctr, self.rad, beta)


@nb.njit(cache=True, inline="always")
def _closest_tri_d2(px, py, pz, t):
    # Ericson, Real-Time Collision Detection, 5.1.5 (closest point on triangle)
    ax, ay, az = t[0, 0], t[0, 1], t[0, 2]
    abx, aby, abz = t[1, 0] - ax, t[1, 1] - ay, t[1, 2] - az
    acx, acy, acz = t[2, 0] - ax, t[2, 1] - ay, t[2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return apx * apx + apy * apy + apz * apz
    bpx, bpy, bpz = px - t[1, 0], py - t[1, 1], pz - t[1, 2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bpx * bpx + bpy * bpy + bpz * bpz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        x, y, z = apx - v * abx, apy - v * aby, apz - v * abz
        return x * x + y * y + z * z
    cpx, cpy, cpz = px - t[2, 0], py - t[2, 1], pz - t[2, 2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cpx * cpx + cpy * cpy + cpz * cpz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        x, y, z = apx - w * acx, apy - w * acy, apz - w * acz
        return x * x + y * y + z * z
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        x = bpx - w * (t[2, 0] - t[1, 0])
        y = bpy - w * (t[2, 1] - t[1, 1])
        z = bpz - w * (t[2, 2] - t[1, 2])
        return x * x + y * y + z * z
    den = 1.0 / (va + vb + vc)
    v = vb * den
    w = vc * den
    x = apx - abx * v - acx * w
    y = apy - aby * v - acy * w
    z = apz - abz * v - acz * w
    return x * x + y * y + z * z


@nb.njit(cache=True, inline="always")
def _box_d2(px, py, pz, lo, hi):
    d = 0.0
    for k, p in ((0, px), (1, py), (2, pz)):
        if p < lo[k]:
            d += (lo[k] - p) ** 2
        elif p > hi[k]:
            d += (p - hi[k]) ** 2
    return d


@nb.njit(cache=True, parallel=True)
def _bvh_distance(q, lo, hi, left, right, start, count, tri):
    m = q.shape[0]
    out = np.empty(m)
    for i in nb.prange(m):
        px, py, pz = q[i, 0], q[i, 1], q[i, 2]
        best = np.inf
        stack = np.empty(128, np.int64)
        sp = 0
        stack[0] = 0
        sp = 1
        while sp > 0:
            sp -= 1
            n = stack[sp]
            if _box_d2(px, py, pz, lo[n], hi[n]) >= best:
                continue
            if left[n] < 0:
                for j in range(start[n], start[n] + count[n]):
                    d = _closest_tri_d2(px, py, pz, tri[j])
                    if d < best:
                        best = d
            else:
                a, b = left[n], right[n]
                da = _box_d2(px, py, pz, lo[a], hi[a])
                db = _box_d2(px, py, pz, lo[b], hi[b])
                if da < db:  # push the nearer child last so it is visited first
                    stack[sp] = b; stack[sp + 1] = a
                else:
                    stack[sp] = a; stack[sp + 1] = b
                sp += 2
        out[i] = np.sqrt(best)
    return out


@nb.njit(cache=True, parallel=True)
def _bvh_winding(q, left, right, start, count, tri, nvec, ctr, rad, beta):
    m = q.shape[0]
    out = np.empty(m)
    inv4pi = 1.0 / (4.0 * np.pi)
    for i in nb.prange(m):
        px, py, pz = q[i, 0], q[i, 1], q[i, 2]
        w = 0.0
        stack = np.empty(128, np.int64)
        stack[0] = 0
        sp = 1
        while sp > 0:
            sp -= 1
            n = stack[sp]
            dx, dy, dz = ctr[n, 0] - px, ctr[n, 1] - py, ctr[n, 2] - pz
            r2 = dx * dx + dy * dy + dz * dz
            if r2 > (beta * rad[n]) ** 2:
                r = np.sqrt(r2)
                w += (dx * nvec[n, 0] + dy * nvec[n, 1] + dz * nvec[n, 2]) / (r2 * r) * inv4pi
            elif left[n] < 0:
                for j in range(start[n], start[n] + count[n]):
                    ax, ay, az = tri[j, 0, 0] - px, tri[j, 0, 1] - py, tri[j, 0, 2] - pz
                    bx, by, bz = tri[j, 1, 0] - px, tri[j, 1, 1] - py, tri[j, 1, 2] - pz
                    cx, cy, cz = tri[j, 2, 0] - px, tri[j, 2, 1] - py, tri[j, 2, 2] - pz
                    la = np.sqrt(ax * ax + ay * ay + az * az)
                    lb = np.sqrt(bx * bx + by * by + bz * bz)
                    lc = np.sqrt(cx * cx + cy * cy + cz * cz)
                    det = (ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx)
                           + az * (bx * cy - by * cx))
                    den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
                           + (bx * cx + by * cy + bz * cz) * la
                           + (cx * ax + cy * ay + cz * az) * lb)
                    # Van Oosterom & Strackee (1983) solid angle of a triangle
                    w += 2.0 * np.arctan2(det, den) * inv4pi
            else:
                stack[sp] = left[n]; stack[sp + 1] = right[n]
                sp += 2
        out[i] = w
    return out


# ----------------------------------------------------------------------------------------
# measurements
# ----------------------------------------------------------------------------------------
def sample_surface(verts, faces, n, rng):
    """n area-uniform points on the triangles, plus every vertex used by a face."""
    t = verts[faces]
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    if area.sum() <= 0:
        return verts[np.unique(faces)]
    f = rng.choice(len(faces), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    p = t[f, 0] + u[:, None] * (t[f, 1] - t[f, 0]) + v[:, None] * (t[f, 2] - t[f, 0])
    return np.vstack([p, verts[np.unique(faces)]])


def region_boundary(tets, inside):
    """Oriented boundary triangles (k, 3) of the union of tets[inside]; tets positive."""
    fv = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    tri = tets[inside][:, fv].reshape(-1, 3)
    key = np.sort(tri, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return tri[cnt[inv.ravel()] == 1]


def min_dihedral_deg(points, tets):
    """Minimum dihedral angle (m,) in degrees of every tet."""
    p = points[tets]
    fv = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    n = []
    for k in range(4):
        a, b, c = p[:, fv[k, 0]], p[:, fv[k, 1]], p[:, fv[k, 2]]
        v = np.cross(b - a, c - a)
        n.append(v / np.maximum(np.linalg.norm(v, axis=1), 1e-300)[:, None])
    best = np.full(len(tets), 180.0)
    for i in range(4):
        for j in range(i + 1, 4):
            cosang = -np.einsum("ij,ij->i", n[i], n[j])   # interior angle between faces
            ang = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
            best = np.minimum(best, ang)
    return best


def edge_counts(tris):
    """(n_odd_edges, n_nonmanifold_edges): edges used an odd number of times (holes) and
    edges used by more than two triangles (surface pinched along an edge)."""
    e = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    _, cnt = np.unique(e, axis=0, return_counts=True)
    return int(np.sum(cnt % 2 == 1)), int(np.sum(cnt > 2))


def face_conformity(points, tets, box, eps_abs):
    """Faces shared by more than 2 tets, domain-boundary faces away from the box (the walls
    of a cavity: tets missing inside the domain), and the largest distance of the other
    boundary vertices from the box (fTetWild keeps the box faces only within its envelope).
    A face counts as on the box when all its vertices are within 2 eps_abs of one plane."""
    fv = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
    key = np.sort(tets[:, fv].reshape(-1, 3), axis=1)
    uk, cnt = np.unique(key, axis=0, return_counts=True)
    bnd = uk[cnt == 1]
    lo, hi = np.asarray(box[0]), np.asarray(box[1])
    p = points[bnd]                                             # (k, 3, 3)
    d = np.concatenate([np.abs(p - lo), np.abs(p - hi)], axis=2).max(axis=1)  # (k, 6)
    dev = d.min(axis=1)
    on_box = dev <= 2 * eps_abs
    return (int(np.sum(cnt > 2)), int(np.sum(~on_box)),
            float(dev[on_box].max()) if on_box.any() else float("nan"))


def analyse(points, tets, surf_v, surf_f, surf_bvh, diag_s, box, eps_abs, n_samples,
            seed=0):
    from deformtet.exact.predicates import orient_tets

    res = {}
    points = np.asarray(points, np.float64)
    tets = np.asarray(tets, np.int64)
    signs, _, _ = orient_tets(points, tets)
    neg = signs < 0
    tets = tets.copy()
    tets[neg] = tets[neg][:, [1, 0, 2, 3]]              # flip to positive orientation
    res["n_points"] = int(len(points))
    res["n_tets"] = int(len(tets))
    res["n_degenerate"] = int(np.sum(signs == 0))
    # fTetWild's tets all come out with the opposite orientation convention; a mix of
    # orientations would mean inverted tets
    res["n_inverted"] = int(min(neg.sum(), (signs > 0).sum()))
    res["n_nonconforming_faces"], res["n_cavity_faces"], dev = face_conformity(
        points, tets, box, eps_abs)
    res["box_deviation_rel"] = dev / diag_s
    t0 = time.perf_counter()
    pt = points[tets]
    wn = surf_bvh.winding(pt.mean(1))
    res["label_seconds"] = time.perf_counter() - t0
    inside = wn > 0.5                       # the pipeline's labelling: centroid only
    # alternative labelling: mean winding number over 5 interior points (the centroid and
    # the midpoints between the centroid and each vertex), a cheap estimate of the
    # fraction of the tet's volume that is inside
    w5 = wn.copy()
    for k in range(4):
        w5 += surf_bvh.winding(0.5 * pt[:, k] + 0.5 * pt.mean(1))
    inside5 = w5 / 5 > 0.5
    res["n_inside_tets"] = int(inside.sum())
    res["n_label_diff_vote5"] = int(np.sum(inside != inside5))
    dih = min_dihedral_deg(points, tets)
    res["min_dihedral_deg"] = float(dih.min()) if len(dih) else float("nan")
    res["n_slivers"] = int(np.sum(dih < SLIVER_DEG))
    res["p01_dihedral_deg"] = float(np.percentile(dih, 1)) if len(dih) else float("nan")
    res["eps_rel_surface"] = eps_abs / diag_s
    t0 = time.perf_counter()
    res.update(surface_error(points, tets, inside, surf_v, surf_f, surf_bvh, diag_s, eps_abs,
                             n_samples, seed))
    res.update({f"{k}_vote5": v for k, v in surface_error(
        points, tets, inside5, surf_v, surf_f, surf_bvh, diag_s, eps_abs, n_samples,
        seed).items()})
    res["distance_seconds"] = time.perf_counter() - t0
    return res


def surface_error(points, tets, inside, surf_v, surf_f, surf_bvh, diag_s, eps_abs, n_samples,
                  seed=0):
    """Metrics of the boundary of the tets[inside] region against the input surface."""
    res = {}
    tris = region_boundary(tets, inside)
    res["n_surface_tris"] = int(len(tris))
    res["n_odd_edges"], res["n_nonmanifold_edges"] = edge_counts(tris)
    res["surface_closed"] = bool(len(tris)) and res["n_odd_edges"] == 0
    res["surface_manifold"] = res["surface_closed"] and res["n_nonmanifold_edges"] == 0
    if len(tris) == 0:
        res.update(hausdorff_rel=float("inf"), mean_rel=float("inf"),
                   h_in_to_out_rel=float("inf"), h_out_to_in_rel=float("inf"),
                   n_verts_outside_envelope=0)
        return res
    rng = np.random.default_rng(seed)
    out_bvh = TriBVH(points, tris)
    a = sample_surface(surf_v, surf_f, n_samples, rng)
    b = sample_surface(points, tris, n_samples, rng)
    d_ab = out_bvh.distance(a)     # input -> constrained surface
    d_ba = surf_bvh.distance(b)    # constrained surface -> input
    # the envelope fTetWild guarantees for its own tracked surface; vertices of the
    # label-change surface outside it come from tets whose inside/outside label disagrees
    # with fTetWild's own (a spike made of one or a few tets)
    dv = surf_bvh.distance(points[np.unique(tris)])
    res["n_verts_outside_envelope"] = int(np.sum(dv > eps_abs))
    res["h_in_to_out_rel"] = float(d_ab.max() / diag_s)
    res["h_out_to_in_rel"] = float(d_ba.max() / diag_s)
    res["hausdorff_rel"] = max(res["h_in_to_out_rel"], res["h_out_to_in_rel"])
    res["mean_rel"] = float(0.5 * (d_ab.mean() + d_ba.mean()) / diag_s)
    return res


# ----------------------------------------------------------------------------------------
# sizing field: background tet grid over the domain box
# ----------------------------------------------------------------------------------------
def sizing_field(box, surf_bvh, diag_s, near_rel, far_rel, cells=12):
    """Kuhn-subdivided grid over the box; target length grows from near to far with the
    distance to the surface (slope 1, i.e. length ~ near + distance, clipped)."""
    lo, hi = np.asarray(box[0]), np.asarray(box[1])
    g = [np.linspace(lo[k], hi[k], cells + 1) for k in range(3)]
    X, Y, Z = np.meshgrid(*g, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)
    idx = np.arange(len(pts)).reshape(cells + 1, cells + 1, cells + 1)
    corners = []
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                corners.append(idx[dx:cells + dx, dy:cells + dy, dz:cells + dz].ravel())
    c = np.stack(corners, 1)   # corner (dx,dy,dz) -> column 4dx+2dy+dz
    # six tets of the Kuhn subdivision, all sharing the diagonal 0-7
    kuhn = [(0, 1, 3, 7), (0, 1, 5, 7), (0, 2, 3, 7), (0, 2, 6, 7), (0, 4, 5, 7), (0, 4, 6, 7)]
    tets = np.vstack([c[:, list(k)] for k in kuhn]).astype(np.int32)
    d = surf_bvh.distance(pts)
    vals = np.clip(near_rel * diag_s + d, near_rel * diag_s, far_rel * diag_s)
    return pts, tets, vals


# ----------------------------------------------------------------------------------------
# child-process build
# ----------------------------------------------------------------------------------------
def _child(path_in, path_out, kwargs, threads, log_path=None):
    import pytetwild

    # fTetWild writes __tracked_surface.stl (and sometimes __cutting.stl) into the current
    # folder, even with quiet=True: keep them in the child's temporary folder
    os.chdir(os.path.dirname(os.path.abspath(path_out)))
    quiet = True
    if log_path:  # fTetWild's own log (stage timings, pass energies) to a file
        fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        quiet = False

    z = np.load(path_in)
    extra = {}
    if "bg_vertices" in z.files:
        extra = dict(bg_vertices=z["bg_vertices"], bg_tets=z["bg_tets"],
                     bg_values=z["bg_values"])
    import resource

    r0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    p, t = pytetwild.tetrahedralize(z["v"], z["f"], num_threads=threads, quiet=quiet,
                                    loglevel=2, **kwargs, **extra)
    sec = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    np.savez(path_out, points=p, tets=t, seconds=sec, cpu_seconds=cpu)


def _cpu_seconds_of(pid):
    """user + system CPU seconds of a live process (Linux /proc), or None."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def build_in_child(v, f, kwargs, timeout, threads=2, bg=None, cpu_timeout=None,
                   log_path=None):
    """Run pytetwild in a child process.

    Returns (status, wall seconds of the call, cpu seconds of the call, points, tets);
    on a timeout or a crash the seconds are the wall time until the child was reaped.
    The child is killed after ``timeout`` wall seconds or, when ``cpu_timeout`` is given,
    once it has used that many CPU seconds (a budget that does not depend on how busy a
    shared machine is; the wall limit then only guards against a stuck child)."""
    ctx = mp.get_context("spawn")
    with tempfile.TemporaryDirectory() as d:
        pin, pout = os.path.join(d, "in.npz"), os.path.join(d, "out.npz")
        arrays = dict(v=v, f=f)
        if bg is not None:
            arrays.update(bg_vertices=bg[0], bg_tets=bg[1], bg_values=bg[2])
        np.savez(pin, **arrays)
        log_path = os.path.abspath(log_path) if log_path else None
        proc = ctx.Process(target=_child, args=(pin, pout, kwargs, threads, log_path))
        t0 = time.perf_counter()
        proc.start()
        over = None
        while proc.is_alive():
            proc.join(0.5)
            wall = time.perf_counter() - t0
            cpu = _cpu_seconds_of(proc.pid) if cpu_timeout else None
            if proc.is_alive() and wall > timeout:
                over = f"timeout (wall > {timeout:.0f} s)"
            elif proc.is_alive() and cpu is not None and cpu > cpu_timeout:
                over = f"timeout (cpu > {cpu_timeout:.0f} s)"
            if over:
                proc.kill()
                proc.join()
                return over, wall, cpu if cpu is not None else float("nan"), None, None
        wall = time.perf_counter() - t0
        if proc.exitcode != 0 or not os.path.exists(pout):
            code = proc.exitcode
            if code is not None and code < 0:
                return f"crash ({signal.Signals(-code).name})", wall, float("nan"), None, None
            return f"error (exit {code})", wall, float("nan"), None, None
        z = np.load(pout)
        return "ok", float(z["seconds"]), float(z["cpu_seconds"]), z["points"], z["tets"]


@dataclass
class Row:
    mesh: str
    config: str
    status: str
    seconds: float
    cpu_seconds: float
    kwargs: dict
    metrics: dict = field(default_factory=dict)


def run(meshes, configs, timeout, threads, n_samples, jsonl=None, pad_rel=DEFAULT_PAD_REL,
        keep=None, cpu_timeout=None, log_dir=None):
    rows = []
    for mesh in meshes:
        sv, sf = load_surface(mesh)
        v, f, diag_s, diag_in, box = scene_input(sv, sf, pad_rel)
        bvh = TriBVH(sv, sf)
        bvh.winding(sv[:2]); bvh.distance(sv[:2])          # compile outside timings
        print(f"# {mesh}: {len(sf)} triangles, diag_surface={diag_s:.4g}, "
              f"diag_input(box)={diag_in:.4g}, ratio={diag_in / diag_s:.3f}", flush=True)
        for cfg in configs:
            kw = cfg.kwargs(diag_s, diag_in)
            bg = None
            if cfg.sizing is not None:
                bg = sizing_field(box, bvh, diag_s, *cfg.sizing)
            status, sec, cpu, p, t = build_in_child(
                v, f, kw, timeout, threads, bg, cpu_timeout,
                os.path.join(log_dir, f"{mesh}_{cfg.name}.log") if log_dir else None)
            row = Row(mesh, cfg.name, status, sec, cpu, kw)
            if status == "ok" and keep:
                os.makedirs(keep, exist_ok=True)
                np.savez(os.path.join(keep, f"{mesh}_{cfg.name}.npz"), points=p, tets=t)
            if status == "ok":
                row.metrics = analyse(p, t, sv, sf, bvh, diag_s, box, kw['epsilon'] * diag_in,
                                      n_samples)
            rows.append(row)
            print(format_row(row), flush=True)
            if jsonl:
                with open(jsonl, "a") as fh:
                    fh.write(json.dumps(asdict(row)) + "\n")
    return rows


HEADER = ("| mesh | config | status | build s | cpu s | n_tets | surf tris | surface "
          "| Hausdorff/diag | mean/diag | verts off env | min dihedral | slivers <5deg |\n"
          "|---|---|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|")


def _surface_word(m):
    if m["n_surface_tris"] == 0:
        return "EMPTY"
    if m["n_odd_edges"]:
        return f"HOLES ({m['n_odd_edges']} edges)"
    if m["n_nonmanifold_edges"]:
        return f"closed, {m['n_nonmanifold_edges']} nm edges"
    return "closed manifold"


def format_row(row: Row) -> str:
    m = row.metrics
    if row.status != "ok":
        cpu = "" if row.cpu_seconds != row.cpu_seconds else f">{row.cpu_seconds:.0f}"
        return (f"| {row.mesh} | {row.config} | {row.status} | >{row.seconds:.0f} | {cpu} "
                "| | | | | | | | |")
    inv = f" ({m['n_inverted']} inverted)" if m["n_inverted"] else ""
    if m.get("n_cavity_faces"):
        inv += f"; CAVITY ({m['n_cavity_faces']} faces)"
    cpu = "" if row.cpu_seconds != row.cpu_seconds else f"{row.cpu_seconds:.1f}"
    return (f"| {row.mesh} | {row.config} | ok | {row.seconds:.1f} | {cpu} | {m['n_tets']} | "
            f"{m['n_surface_tris']} | {_surface_word(m)}{inv} | "
            f"{m['hausdorff_rel']:.2e} | {m['mean_rel']:.2e} | "
            f"{m['n_verts_outside_envelope']} | {m['min_dihedral_deg']:.2f} | "
            f"{m['n_slivers']} |")


def reanalyse(jsonl_in, keep, n_samples, jsonl_out=None, pad_rel=DEFAULT_PAD_REL):
    """Recompute the metrics of earlier rows from the meshes saved with --keep."""
    rows, cache = [], {}
    for line in open(jsonl_in):
        r = json.loads(line)
        r.setdefault("cpu_seconds", float("nan"))
        row = Row(**r)
        if row.mesh not in cache:
            sv, sf = load_surface(row.mesh)
            v, f, diag_s, diag_in, box = scene_input(sv, sf, pad_rel)
            cache[row.mesh] = (sv, sf, diag_s, diag_in, box, TriBVH(sv, sf))
        sv, sf, diag_s, diag_in, box, bvh = cache[row.mesh]
        path = os.path.join(keep, f"{row.mesh}_{row.config}.npz")
        if row.status == "ok" and os.path.exists(path):
            z = np.load(path)
            row.metrics = analyse(z["points"], z["tets"], sv, sf, bvh, diag_s, box,
                                  row.kwargs["epsilon"] * diag_in, n_samples)
        rows.append(row)
        print(format_row(row), flush=True)
        if jsonl_out:
            with open(jsonl_out, "a") as fh:
                fh.write(json.dumps(asdict(row)) + "\n")
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="elephant only, the 'quick' plan, 120 CPU s per build")
    ap.add_argument("--mesh", nargs="+", default=["elephant", "bull"])
    ap.add_argument("--plan", default="sweep", choices=sorted(PLANS))
    ap.add_argument("--only", nargs="*", help="run only configurations with these names")
    ap.add_argument("--timeout", type=float, default=240.0)
    ap.add_argument("--cpu-timeout", type=float,
                    help="kill a build after this many CPU seconds (then --timeout is only a "
                         "wall-clock guard); use on a shared machine")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--samples", type=int, default=200_000,
                    help="area-uniform samples per surface for the distances")
    ap.add_argument("--pad", type=float, default=DEFAULT_PAD_REL,
                    help="domain box padding per side, relative to the surface diagonal")
    ap.add_argument("--jsonl", help="append every result to this JSON lines file")
    ap.add_argument("--log", help="write fTetWild's own log of every build to this folder")
    ap.add_argument("--keep", help="save every built mesh (points, tets) as npz in this folder")
    ap.add_argument("--reanalyse", metavar="JSONL",
                    help="recompute the metrics of the rows in JSONL from the meshes in --keep")
    a = ap.parse_args(argv)
    if a.reanalyse:
        print(HEADER, flush=True)
        reanalyse(a.reanalyse, a.keep, a.samples, a.jsonl, a.pad)
        return 0
    if a.quick:
        a.mesh, a.plan = ["elephant"], "quick"
        a.cpu_timeout = a.cpu_timeout or 120.0
    configs = PLANS[a.plan]
    if a.only:
        configs = [c for c in configs if c.name in a.only]
        if not configs:
            raise ValueError(f"--only matched no configuration of plan {a.plan!r}")
    if a.log:
        os.makedirs(a.log, exist_ok=True)
    print(HEADER, flush=True)
    rows = run(a.mesh, configs, a.timeout, a.threads, a.samples, a.jsonl, a.pad, a.keep,
               a.cpu_timeout, a.log)
    print("\n" + HEADER)
    for r in rows:
        print(format_row(r))
    # the same run's times side by side: every row against its mesh's first row
    print("\nbuild time relative to the first configuration of the same mesh (this run):")
    first = {}
    for r in rows:
        if r.status == "ok":
            f = first.setdefault(r.mesh, r)
            print(f"  {r.mesh:10s} {r.config:34s} wall x{r.seconds / f.seconds:5.2f}  "
                  f"cpu x{r.cpu_seconds / f.cpu_seconds:5.2f}")
        else:
            print(f"  {r.mesh:10s} {r.config:34s} {r.status}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
