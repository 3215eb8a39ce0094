"""The kd-tree's traversal, its packed node layout, and the stitcher of the parallel build.

- ``_stitch`` replaces the placeholder leaves of a top tree by the subtrees built from its tasks.
- ``pack_nodes`` packs the flat node arrays 16 bytes a node for the traversal.
- ``_trace`` is the single-ray stack traversal (near child first; a pending far child that
  starts beyond the closest hit so far is skipped), with the watertight ray/triangle test of
  Woop, Benthin and Wald, "Watertight Ray/Triangle Intersection", JCGT 2013 (``raytri._hit_t``).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .kdtree_common import LEAF
from .raytri import _hit_t, _prepare_ray

_CHUNK = 64


@njit(cache=True)
def _stitch(split, info, count, leaf_tris, task_node, sub_split, sub_info, sub_count, sub_leaf,
            node_off, leaf_off):
    """Replace the placeholder leaves ``task_node`` of a top tree by the subtrees (concatenated
    ``sub_*`` arrays, subtree j at ``node_off[j]`` and ``leaf_off[j]``, with local indices) and
    lay the result out depth-first again (below child = node + 1)."""
    n_top = info.shape[0]
    k = task_node.shape[0]
    which = np.full(n_top, -1, dtype=np.int64)
    for j in range(k):
        which[task_node[j]] = j
    m = n_top - k + node_off[k]
    nl = leaf_tris.shape[0] + leaf_off[k]
    o_split = np.empty(m)
    o_info = np.empty(m, dtype=np.int64)
    o_count = np.empty(m, dtype=np.int32)
    o_leaf = np.empty(nl, dtype=np.int32)
    st_old = np.empty(256, dtype=np.int64)
    st_patch = np.empty(256, dtype=np.int64)
    st_old[0] = 0
    st_patch[0] = -1
    sp = 1
    cur = 0
    lcur = 0
    while sp > 0:
        sp -= 1
        old = st_old[sp]
        patch = st_patch[sp]
        new = cur
        if patch >= 0:
            o_info[patch] = o_info[patch] | (new << 2)
        j = which[old]
        if j >= 0:
            a = node_off[j]
            b = node_off[j + 1]
            la = leaf_off[j]
            lb = leaf_off[j + 1]
            for q in range(a, b):
                inf_ = sub_info[q]
                o_split[cur + q - a] = sub_split[q]
                o_count[cur + q - a] = sub_count[q]
                if (inf_ & 3) == LEAF:
                    o_info[cur + q - a] = LEAF | ((lcur + (inf_ >> 2)) << 2)
                else:
                    o_info[cur + q - a] = (inf_ & 3) | ((cur + (inf_ >> 2)) << 2)
            for q in range(la, lb):
                o_leaf[lcur + q - la] = sub_leaf[q]
            cur += b - a
            lcur += lb - la
            continue
        inf_ = info[old]
        o_split[new] = split[old]
        o_count[new] = count[old]
        cur += 1
        if (inf_ & 3) == LEAF:
            o_info[new] = LEAF | (lcur << 2)
            c = count[old]
            off = inf_ >> 2
            for q in range(c):
                o_leaf[lcur + q] = leaf_tris[off + q]
            lcur += c
            continue
        o_info[new] = inf_ & 3
        st_old[sp] = inf_ >> 2
        st_patch[sp] = new
        sp += 1
        st_old[sp] = old + 1
        st_patch[sp] = -1
        sp += 1
    return o_split, o_info, o_count, o_leaf


def pack_nodes(split, info, count):
    """(m, 2) int64: ``[info, count]`` for a leaf, ``[info, bits of split]`` for an interior
    node."""
    nodes = np.empty((len(info), 2), dtype=np.int64)
    nodes[:, 0] = info
    leaf = (info & 3) == LEAF
    nodes[:, 1] = np.where(leaf, count.astype(np.int64), split.view(np.int64))
    return nodes


@njit(parallel=True, cache=True, error_model="numpy")
def _trace(tree, tree_f, leaf_tris, tv, rlo, rhi, eps, stack_size,
           origins, directions, t_max, out_t, out_f, out_nodes, out_tests):
    """Closest hit of every ray (stack traversal, parallel over chunks of rays).

    ``tree`` (m, 2) int64 is the packed tree (16 bytes a node): column 0 is ``info``, column 1
    the leaf's triangle count, or for an interior node the bits of its float64 split position,
    read through ``tree_f``, a float64 view of the same memory.
    ``eps`` (absolute, scene units) pads the root box and the split-plane decisions so that a
    ray within ``eps`` of a split plane visits both children (robust to rounding in t_split).
    """
    n_rays = origins.shape[0]
    n_chunks = (n_rays + _CHUNK - 1) // _CHUNK
    empty_tree = tree.shape[0] == 0
    for ch in prange(n_chunks):
        st_node = np.empty(stack_size, dtype=np.int64)
        st_tmin = np.empty(stack_size)
        st_tmax = np.empty(stack_size)
        for r in range(ch * _CHUNK, min(n_rays, (ch + 1) * _CHUNK)):
            o = (origins[r, 0], origins[r, 1], origins[r, 2])
            d = (directions[r, 0], directions[r, 1], directions[r, 2])
            inv = (1.0 / d[0], 1.0 / d[1], 1.0 / d[2])
            out_t[r] = np.inf
            out_f[r] = -1
            out_nodes[r] = 0
            out_tests[r] = 0
            if empty_tree:
                continue
            # clip to the (padded) root box
            tmin = 0.0
            tmax = t_max[r]
            miss = False
            for a in range(3):
                lo = rlo[a] - eps
                hi = rhi[a] + eps
                if d[a] == 0.0:
                    if o[a] < lo or o[a] > hi:
                        miss = True
                else:
                    t0 = (lo - o[a]) * inv[a]
                    t1 = (hi - o[a]) * inv[a]
                    if t0 > t1:
                        tmp = t0
                        t0 = t1
                        t1 = tmp
                    if t0 > tmin:
                        tmin = t0
                    if t1 < tmax:
                        tmax = t1
            if miss or tmin > tmax:
                continue
            kx, ky, kz, sx, sy, sz = _prepare_ray(d[0], d[1], d[2])
            best = t_max[r]
            best_f = -1
            nodes = 0
            tests = 0
            sp = 0
            node = 0
            while True:
                nodes += 1
                inf_ = tree[node, 0]
                a = inf_ & 3
                if a != LEAF:
                    s = tree_f[node, 1]
                    oa = o[a]
                    da = d[a]
                    if oa < s or (oa == s and da <= 0.0):
                        first = node + 1
                        second = inf_ >> 2
                    else:
                        first = inf_ >> 2
                        second = node + 1
                    if da == 0.0:
                        if abs(oa - s) <= eps:  # ray in the plane (up to eps): both sides
                            st_node[sp] = second
                            st_tmin[sp] = tmin
                            st_tmax[sp] = tmax
                            sp += 1
                        node = first
                        continue
                    ts = (s - oa) * inv[a]
                    slack = eps * abs(inv[a])
                    if ts <= 0.0:
                        # the plane is behind the origin (or at it): only the origin's side,
                        # unless the origin is within eps of the plane; then the other side
                        # first, over the short stretch t <= ts + slack
                        if ts + slack > 0.0 and ts + slack >= tmin:
                            st_node[sp] = first
                            st_tmin[sp] = tmin
                            st_tmax[sp] = tmax
                            sp += 1
                            node = second
                            tmax = min(tmax, ts + slack)
                        else:
                            node = first
                        continue
                    vf = ts + slack >= tmin
                    vs = ts - slack <= tmax
                    if vf and vs:
                        st_node[sp] = second
                        st_tmin[sp] = max(tmin, ts - slack)
                        st_tmax[sp] = tmax
                        sp += 1
                        node = first
                        tmax = min(tmax, ts + slack)
                    elif vf:
                        node = first
                    else:
                        node = second
                    continue
                # leaf
                off = inf_ >> 2
                for i in range(off, off + tree[node, 1]):
                    t = leaf_tris[i]
                    tests += 1
                    th = _hit_t(o[0], o[1], o[2], kx, ky, kz, sx, sy, sz,
                                tv[t, 0], tv[t, 1], tv[t, 2], tv[t, 3], tv[t, 4], tv[t, 5],
                                tv[t, 6], tv[t, 7], tv[t, 8], best)
                    if th < best:
                        best = th
                        best_f = t
                # next pending node that starts before the best hit (pending nodes are not
                # ordered by tmin when a ray in a split plane pushed both children: skip, do not
                # stop)
                done = True
                while sp > 0:
                    sp -= 1
                    if st_tmin[sp] > best:
                        continue
                    node = st_node[sp]
                    tmin = st_tmin[sp]
                    tmax = st_tmax[sp]
                    done = False
                    break
                if done:
                    break
            if best_f >= 0:
                out_t[r] = best
                out_f[r] = best_f
            out_nodes[r] = nodes
            out_tests[r] = tests

