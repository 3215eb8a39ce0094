"""Private numba kernel of the packet walk: the tet walk of ``_walk_kernels`` for many rays at
once, eight rays to a vector (see ``docs/walk.md``, "The packet walk").

The scalar walk's step is one dependent chain (record, apex vertex, projection, edge signs,
next record) whose branches the CPU predicts only in part.  Here ``LANES`` rays advance
together.  Their states live in small per-task arrays, one row per quantity and one column
per ray.  One step of every lane is straight-line vector code, written as LLVM IR
(``_packet_step``): ``GROUPS`` independent groups of ``W`` lanes, so the CPU overlaps the
groups' chains.  The exit is chosen by selects, not branches.  The rows a step changes are
double-buffered: the step reads one copy and writes the other, so that it needs no branch
before committing (see ``_ND``).

A lane whose ray ends is refilled at once with the task's next ray, so the vectors stay full.
The indirect loads (tet records and vertex coordinates) are one scalar load per lane, inserted
into a vector: on the benchmark's machine these beat the CPU's gather instruction.

Bit for bit the scalar walk:

- every lane takes exactly the scalar step: the same rotation of the entry face, the same
  projection (one fused multiply-add per coordinate, ``llvm.fma``), and the same three fast
  signs.  A sign's fast stage is exact whenever its two rounded products differ (see
  ``_walk_kernels._side``).
- when a live lane's two products are equal, nothing of that step is committed.  Every live
  lane then takes the scalar ``_walk_kernels._walk`` for one step: the exact stage and the
  tie-break.
- rays whose start the fast set-up does not settle are traced by the scalar
  ``_walk_kernels._trace_chunk`` alone, with its own outputs and counts.  These are rays with
  no exit from the eye's tet (a start search), an unconfirmed tile-prefix or start-face entry,
  or a hit on their ignored triangle.

The early exit beyond the constrained faces' box (``_walk_kernels._walk``) is a variant of
the step (``_packet_step_masked``): the carried face's masks are three more rows, and the
apex's is loaded per step.  Rays with their own origins (shadow rays, ``intersect``) take the
``_world`` variants, which subtract each lane's origin from the apex before projecting it (in
the eye's frame the origin is zero and the points are already translated).  The k-DOP cull is
tested when a lane takes its ray.

It serves every trace of at least ``trace.PACKET_MIN_RAYS`` rays: camera rays, shadow rays and
``intersect``, in float64 and in float32.  With float32 points the step projects in float32
arithmetic, as ``_walk_kernels._proj`` does for them (the origin and the shears rounded to
float32, no fused operation), and its products are exact.
"""
from __future__ import annotations

import numba as nb
import numpy as np
from llvmlite import ir
from numba import prange, types
from numba.core import cgutils
from numba.extending import intrinsic

from .kdop import N_KDOP, _kdop_miss, _kdop_offsets, _ray_cull_mask
from .walk import _end_unwalked, _hit_values, _trace_chunk, _walk, _write_ray
from .walk_signs import (_FV1, _FV2, _FVA, _U1, _U2, _U3, _U4, _U8, ST_CAP, ST_HIT, ST_MISS,
                         _eye_frame, _is_f32, _pick, _pierced, _proj_at, _ray_frame, _ray_origin,
                         _side, _world_eye)

#: Lanes per vector (8 float64 = one 512-bit register; LLVM splits it where vectors are
#: narrower) and independent vector groups advanced in one step: three groups hide the
#: latency of one group's loads behind the others' arithmetic; 3 was the best of 2-5 on the
#: camera rays of ``bench/bench_walk.py`` on one and two threads (``docs/perf-log.md``).
W = 8
GROUPS = 3
LANES = W * GROUPS
# a group's lanes are one byte of the done mask, and bit 62 is _TIED
assert W == 8 and LANES <= 62

# Rows of the int64 state S (LANES columns each).  The rows that a step changes are kept
# twice, at offsets 0 and _ND (two buffers): a step reads one and writes the other, so each
# lane group's values are written as soon as they are computed (no register holds them across
# the groups), and a step left uncommitted for a tie leaves the current buffer intact.
(_S_CODE, _S_STEPS, _S_I0, _S_I1, _S_I2, _S_UT, _S_UF, _S_M0, _S_M1, _S_M2) = range(10)
_ND = 10  # M0..M2: the early-exit masks of the carried face's vertices (with masks only)
(_S_ALIVE, _S_RAY, _S_KX, _S_KY, _S_KZ, _S_OFF, _S_NPRE, _S_RMASK) = range(2 * _ND, 2 * _ND + 8)
_NS = 2 * _ND + 8
# rows of the float64 state F: the carried face's coordinates twice (offsets 0 and _NDF), then
# the ray's shears
(_F_X0, _F_Y0, _F_X1, _F_Y1, _F_X2, _F_Y2) = range(6)
_NDF = 6
(_F_SX, _F_SY, _F_OX, _F_OY, _F_OZ) = range(2 * _NDF, 2 * _NDF + 5)
_NF = 2 * _NDF + 5  # OX..OZ: the ray's origin, axes permuted (world frame only)

_TIED = 1 << 62  # _packet_step's result when a lane tied (nothing committed)

_i1 = ir.IntType(1)
_i8 = ir.IntType(8)
_i32 = ir.IntType(32)
_i64 = ir.IntType(64)
_dbl = ir.DoubleType()
_flt = ir.FloatType()
_VI = ir.VectorType(_i64, W)
_VF = ir.VectorType(_dbl, W)
_VF32 = ir.VectorType(_flt, W)


def _splat(v, t):
    return ir.Constant(t, [v] * W)


class _Group:
    """IR helpers for lane group h of the state arrays (row r, lanes h*W .. h*W + W - 1); the
    step reads the dynamic rows of buffer ``cur`` and writes those of the other one."""

    def __init__(self, builder, R, P, S, F, cur, h, TM=None, world=False, f32=False):
        self.b = builder
        self.world = world  # per-ray origins (rows OX..OZ), not the eye's frame
        self.f32 = f32  # float32 points: the float32 projection (``_proj`` with exact32)
        self.R, self.P, self.S, self.F = R, P, S, F
        self.TM = TM  # the early-exit masks per vertex (uint32), or None: no early exit
        self.h = h
        one = ir.Constant(_i64, 1)
        other = builder.sub(one, cur)
        self.rs = builder.mul(cur, ir.Constant(_i64, _ND * LANES))  # element offsets
        self.ws = builder.mul(other, ir.Constant(_i64, _ND * LANES))
        self.rf = builder.mul(cur, ir.Constant(_i64, _NDF * LANES))
        self.wf = builder.mul(other, ir.Constant(_i64, _NDF * LANES))

    def _row(self, base, row, t, off=None):
        b = self.b
        i = ir.Constant(_i64, row * LANES + self.h * W)
        if off is not None:
            i = b.add(i, off)
        return b.bitcast(b.gep(base, [i]), t.as_pointer())

    def s(self, row):  # a static row
        return self.b.load(self._row(self.S, row, _VI), align=8)

    def f(self, row):
        return self.b.load(self._row(self.F, row, _VF), align=8)

    def d(self, row):  # a dynamic row of the current buffer
        return self.b.load(self._row(self.S, row, _VI, self.rs), align=8)

    def e(self, row):
        return self.b.load(self._row(self.F, row, _VF, self.rf), align=8)

    def put_d(self, row, v):  # a dynamic row of the other buffer
        self.b.store(v, self._row(self.S, row, _VI, self.ws), align=8)

    def put_e(self, row, v):
        self.b.store(v, self._row(self.F, row, _VF, self.wf), align=8)

    def gather(self, base, idx, et, unsigned=False):
        """base[idx] per lane: one scalar load per lane, inserted into a vector (int32 loads
        sign- or, if unsigned, zero-extended to int64)."""
        b = self.b
        ptr = b.bitcast(base, et.as_pointer())
        v = ir.Constant(ir.VectorType(et, W), ir.Undefined)
        for lane in range(W):
            i = b.extract_element(idx, ir.Constant(_i32, lane))
            v = b.insert_element(v, b.load(b.gep(ptr, [i])), ir.Constant(_i32, lane))
        if et in (_dbl, _flt):
            return v
        return b.zext(v, _VI) if unsigned else b.sext(v, _VI)

    def fma(self, a, x, c):
        fn = cgutils.get_or_insert_function(self.b.module, ir.FunctionType(_VF, [_VF] * 3),
                                            "llvm.fma.v8f64")
        return self.b.call(fn, [a, x, c])

    def bits(self, mask):
        """An <8 x i1> mask as bits h*W .. h*W + 7 of an int64."""
        b = self.b
        m = b.zext(b.bitcast(mask, _i8), _i64)
        return b.shl(m, ir.Constant(_i64, W * self.h))


def _step_values(g):
    """One step of lane group g up to its exit choice (the scalar ``_walk``'s step, lane by
    lane): (tie mask, values for ``_step_commit``)."""
    b = g.b
    zero = _splat(0, _VI)
    code = g.d(_S_CODE)
    k = b.and_(code, _splat(3, _VI))  # entry face of the tet entered
    ut = b.ashr(code, _splat(2, _VI))
    rb = b.shl(ut, _splat(3, _VI))
    l0 = b.zext(b.icmp_signed("==", k, zero), _VI)
    g0 = g.gather(g.R, b.add(rb, l0), _i32)
    ai = g.gather(g.R, b.add(rb, k), _i32)  # the apex
    I0, I1, I2 = g.d(_S_I0), g.d(_S_I1), g.d(_S_I2)
    X0, Y0, X1, Y1, X2, Y2 = (g.e(r) for r in (_F_X0, _F_Y0, _F_X1, _F_Y1, _F_X2, _F_Y2))
    r0 = b.icmp_signed("==", g0, I0)
    r2 = b.icmp_signed("==", g0, I2)

    def rot(a0, a1, a2):  # (x, y, z) = (0, 2, 1), (2, 1, 0) or (1, 0, 2) of the carried face
        return (b.select(r0, a0, b.select(r2, a2, a1)), b.select(r0, a2, b.select(r2, a1, a0)),
                b.select(r0, a1, b.select(r2, a0, a2)))
    XI, YI, ZI = rot(I0, I1, I2)
    XX, YX, ZX = rot(X0, X1, X2)
    XY, YY, ZY = rot(Y0, Y1, Y2)
    a3 = b.mul(ai, _splat(3, _VI))
    et = _flt if g.f32 else _dbl
    px = g.gather(g.P, b.add(a3, g.s(_S_KX)), et)
    py = g.gather(g.P, b.add(a3, g.s(_S_KY)), et)
    pz = g.gather(g.P, b.add(a3, g.s(_S_KZ)), et)
    if g.f32:
        # _proj with exact32: in float32 arithmetic, the origin and the shears rounded to
        # float32 (rows hold them in float64; the rounding here is numpy's float32 cast), no
        # fused operation; X and Y are then exact in float64
        r32 = lambda row: b.fptrunc(g.f(row), _VF32)  # noqa: E731
        az = b.fsub(pz, r32(_F_OZ))
        aX = b.fpext(b.fsub(b.fsub(px, r32(_F_OX)), b.fmul(r32(_F_SX), az)), _VF)
        aY = b.fpext(b.fsub(b.fsub(py, r32(_F_OY)), b.fmul(r32(_F_SY), az)), _VF)
    else:
        if g.world:  # _proj: relative to the ray's origin (in the eye's frame it is 0: no sub)
            px = b.fsub(px, g.f(_F_OX))
            py = b.fsub(py, g.f(_F_OY))
            pz = b.fsub(pz, g.f(_F_OZ))
        aX = g.fma(b.fneg(g.f(_F_SX)), pz, px)
        aY = g.fma(b.fneg(g.f(_F_SY)), pz, py)
    p1x, p2x = b.fmul(aX, XY), b.fmul(aY, XX)  # sigma(apex, v): sign of p1 - p2
    p1y, p2y = b.fmul(aX, YY), b.fmul(aY, YX)
    p1z, p2z = b.fmul(aX, ZY), b.fmul(aY, ZX)
    tie = b.or_(b.or_(b.fcmp_ordered("==", p1x, p2x), b.fcmp_ordered("==", p1y, p2y)),
                b.fcmp_ordered("==", p1z, p2z))
    tie = b.and_(tie, b.icmp_signed("!=", g.s(_S_ALIVE), zero))  # idle lanes never tie
    masks = None
    if g.TM is not None:
        # the scalar walk's early exit, tested on entering: the carried face's masks and the
        # ray's; such a lane computes no sign (no tie) and ends as a miss
        M0, M1, M2 = g.d(_S_M0), g.d(_S_M1), g.d(_S_M2)
        early = b.icmp_signed("!=", b.and_(b.and_(M0, M1), b.and_(M2, g.s(_S_RMASK))), zero)
        tie = b.and_(tie, b.not_(early))
        MX, MY, MZ = rot(M0, M1, M2)
        masks = (early, MX, MY, MZ, g.gather(g.TM, ai, _i32, unsigned=True))
    # the scalar step's exit: sigma(a, x) < 0 and sigma(a, y) > 0: opposite z (l2);
    # sigma(a, x) > 0 and sigma(a, z) < 0: opposite y (l1); otherwise opposite x (l0).  As in
    # _side, a sign is +1 when p1 > p2 and -1 otherwise (also for a NaN, which is no tie)
    cx = b.fcmp_unordered("<=", p1x, p2x)
    e2 = b.and_(cx, b.fcmp_ordered(">", p1y, p2y))
    e1 = b.and_(b.not_(cx), b.fcmp_unordered("<=", p1z, p2z))
    return tie, (k, l0, ut, rb, ai, aX, aY, e2, e1, XI, YI, ZI, XX, YX, ZX, XY, YY, ZY, masks)


def _step_commit(g, vals, cap):
    """Write group g's step (the new carried face, tet, exit face, next code and steps);
    returns the bits of its lanes that are done (a face code < 0, or the step cap)."""
    b = g.b
    (k, l0, ut, rb, ai, aX, aY, e2, e1, XI, YI, ZI, XX, YX, ZX, XY, YY, ZY, masks) = vals
    kk = b.add(k, k)
    l1 = b.and_(b.lshr(_splat(_FV1, _VI), kk), _splat(3, _VI))
    l2 = b.and_(b.lshr(_splat(_FV2, _VI), kk), _splat(3, _VI))
    uf = b.select(e2, l2, b.select(e1, l1, l0))

    def first(y, x, z):  # opposite z: (y, x, apex); y: (x, z, apex); x: (z, y, apex)
        return b.select(e2, y, b.select(e1, x, z))

    def second(x, z, y):
        return b.select(e2, x, b.select(e1, z, y))
    keep = (lambda new, row, get: new) if masks is None else \
        (lambda new, row, get: b.select(masks[0], get(row), new))  # early lanes: unchanged
    g.put_d(_S_I0, keep(first(YI, XI, ZI), _S_I0, g.d))
    g.put_e(_F_X0, keep(first(YX, XX, ZX), _F_X0, g.e))
    g.put_e(_F_Y0, keep(first(YY, XY, ZY), _F_Y0, g.e))
    g.put_d(_S_I1, keep(second(XI, ZI, YI), _S_I1, g.d))
    g.put_e(_F_X1, keep(second(XX, ZX, YX), _F_X1, g.e))
    g.put_e(_F_Y1, keep(second(XY, ZY, YY), _F_Y1, g.e))
    g.put_d(_S_I2, keep(ai, _S_I2, g.d))
    g.put_e(_F_X2, keep(aX, _F_X2, g.e))
    g.put_e(_F_Y2, keep(aY, _F_Y2, g.e))
    g.put_d(_S_UT, ut)
    g.put_d(_S_UF, keep(uf, _S_UF, g.d))
    code = g.gather(g.R, b.add(rb, b.add(uf, _splat(4, _VI))), _i32)
    if masks is not None:
        early, MX, MY, MZ, ma = masks
        g.put_d(_S_M0, keep(first(MY, MX, MZ), _S_M0, g.d))
        g.put_d(_S_M1, keep(second(MX, MZ, MY), _S_M1, g.d))
        g.put_d(_S_M2, keep(ma, _S_M2, g.d))
        code = b.select(early, _splat(-1, _VI), code)  # entered beyond the box: a miss
    g.put_d(_S_CODE, code)
    steps = b.add(g.d(_S_STEPS), _splat(1, _VI))
    g.put_d(_S_STEPS, steps)
    capv = b.insert_element(ir.Constant(_VI, ir.Undefined), cap, ir.Constant(_i32, 0))
    capv = b.shuffle_vector(capv, ir.Constant(_VI, ir.Undefined),
                            ir.Constant(ir.VectorType(_i32, W), [0] * W))
    done = b.or_(b.icmp_signed("<", code, _splat(0, _VI)), b.icmp_signed(">=", steps, capv))
    return g.bits(done)


def _packet_types_ok(R, P, S, F, TM=None):
    """The arrays the IR reads as they are laid out: int32 records, float64 or float32 points,
    int64 and float64 states, all C-contiguous (and uint32 masks)."""
    arrs = (R, P, S, F) + (() if TM is None else (TM,))
    want = ((types.int32,), (types.float64, types.float32), (types.int64,), (types.float64,),
            (types.uint32,))
    return all(isinstance(a, types.Array) and a.layout == "C" and a.dtype in t
               for a, t in zip(arrs, want))


def _packet_codegen(masked, world):
    def codegen(context, builder, signature, args):
        n = 5 if masked else 4
        ptr = [context.make_array(t)(context, builder, a).data
               for t, a in zip(signature.args[:n], args[:n])]
        tm = ptr.pop(2) if masked else None
        f32 = signature.args[1].dtype == types.float32  # the points' precision
        cur, cap = args[n], args[n + 1]
        tie = None
        done = ir.Constant(_i64, 0)
        for h in range(GROUPS):  # each group's step written as soon as it is computed
            g = _Group(builder, *ptr, cur, h, TM=tm, world=world, f32=f32)
            t, vals = _step_values(g)
            tie = t if tie is None else builder.or_(tie, t)
            done = builder.or_(done, _step_commit(g, vals, cap))
        tied = builder.icmp_unsigned("!=", builder.bitcast(tie, _i8), ir.Constant(_i8, 0))
        return builder.select(tied, ir.Constant(_i64, _TIED), done)
    return codegen


def _step_intrinsic(masked, world):
    """One walk step of every lane of the states S (int64) and F (float64), (rows, LANES) C
    arrays, from the dynamic rows of buffer cur (0 or 1) into those of the other; R the flat
    int32 records, P the flat float64 or float32 points (float32: the float32 projection; TM
    the early-exit masks per vertex, uint32, when masked: the scalar walk's early exit, with
    the rows M0..M2 and RMASK; world: the rays' origins in rows OX..OZ, else the eye's frame,
    which float32 never takes).  Returns the bits of the lanes that are
    done, or ``_TIED`` when a live lane's sign was a tie (the written buffer is then to be
    discarded: the caller takes the scalar step from buffer cur)."""
    if masked:
        def typer(typingctx, R, P, TM, S, F, cur, cap):
            if not _packet_types_ok(R, P, S, F, TM):
                return None
            return types.int64(R, P, TM, S, F, cur, cap), _packet_codegen(True, world)
    else:
        def typer(typingctx, R, P, S, F, cur, cap):
            if not _packet_types_ok(R, P, S, F):
                return None
            return types.int64(R, P, S, F, cur, cap), _packet_codegen(False, world)
    name = "_packet_step" + ("_masked" if masked else "") + ("_world" if world else "")
    typer.__name__ = typer.__qualname__ = name  # one distinct intrinsic per variant
    return intrinsic(typer)


_packet_step = _step_intrinsic(False, False)
_packet_step_masked = _step_intrinsic(True, False)
_packet_step_world = _step_intrinsic(False, True)
_packet_step_masked_world = _step_intrinsic(True, True)


@intrinsic
def _lowest_bit(typingctx, x):
    """Index of the lowest set bit of a nonzero int64 (``llvm.cttz``)."""
    sig = types.int64(x)

    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module,
                                            ir.FunctionType(_i64, [_i64, _i1]), "llvm.cttz.i64")
        return builder.call(fn, [args[0], ir.Constant(_i1, 1)])
    return sig, codegen


_JIT = dict(cache=True, error_model="numpy", nogil=True)


@nb.njit(inline="always", **_JIT)
def _put_face(S, F, cs, cf, lane, i0, X0, Y0, i1, X1, Y1, i2, X2, Y2):
    """The carried face (vertex ids and projected coordinates) of a lane."""
    S[_S_I0 + cs, lane] = np.int64(i0)
    S[_S_I1 + cs, lane] = np.int64(i1)
    S[_S_I2 + cs, lane] = np.int64(i2)
    F[_F_X0 + cf, lane] = X0
    F[_F_Y0 + cf, lane] = Y0
    F[_F_X1 + cf, lane] = X1
    F[_F_Y1 + cf, lane] = Y1
    F[_F_X2 + cf, lane] = X2
    F[_F_Y2 + cf, lane] = Y2


@nb.njit(inline="always", **_JIT)
def _put_masks(S, TM, cs, lane):
    """The early-exit masks of a lane's carried face (with masks only)."""
    S[_S_M0 + cs, lane] = TM[S[_S_I0 + cs, lane]]
    S[_S_M1 + cs, lane] = TM[S[_S_I1 + cs, lane]]
    S[_S_M2 + cs, lane] = TM[S[_S_I2 + cs, lane]]


@nb.njit(inline="always", **_JIT)
def _lane_face(S, F, cs, cf, lane):
    """The carried face of a lane: (i0, X0, Y0, i1, X1, Y1, i2, X2, Y2), ids as uint64."""
    return (np.uint64(S[_S_I0 + cs, lane]), F[_F_X0 + cf, lane], F[_F_Y0 + cf, lane],
            np.uint64(S[_S_I1 + cs, lane]), F[_F_X1 + cf, lane], F[_F_Y1 + cf, lane],
            np.uint64(S[_S_I2 + cs, lane]), F[_F_X2 + cf, lane], F[_F_Y2 + cf, lane])


@nb.njit(**_JIT)
def _alone(ins, outs, i):
    """Ray i by the scalar walk alone (``_trace_chunk``): (start searches, k-DOP culls)."""
    (R2, NB, pts2, exact32, origins, dirs, start, start_face, ignore_tri, t_max, step_cap, TM, KD,
     PT, PG, PX, CV) = ins
    one = np.full(1, i, np.int64)
    # chunk bounds typed int64, as _trace_rays passes them (literal 0 and 1 would compile a
    # second specialisation of _trace_chunk)
    return _trace_chunk(R2, NB, pts2, exact32, origins, dirs, start, start_face, ignore_tri,
                        t_max, step_cap, one, TM, KD, PT, PG, PX, CV, np.int64(0), np.int64(1),
                        *outs)


@nb.njit(**_JIT)
def _packet_chunk(R2, NB, pts2, exact32, origins, dirs, start, start_face, ignore_tri, t_max,
                  step_cap, seq, TM, KD, PT, PG, PX, CV, lo, hi, out_t, out_face, out_steps,
                  out_status, out_tet, out_lface, out_bary, out_vid):
    """Rays seq[lo:hi] in LANES lanes (see the module docstring); returns (start searches and
    k-DOP culls of the rays handed to the scalar walk, packet steps taken by the scalar step
    because a lane tied).

    Long by necessity: lane refill (each new ray's set-up, as ``_trace_chunk``'s), the vector
    step and the retirement of finished lanes share the lane state of the rows S and F inside
    one loop; the set-up keeps its own copy of the scalar kernel's start because shared start
    helpers made both kernels slower on ``bench/bench_walk.py`` (``docs/perf-log.md``)."""
    R = R2.ravel()
    P = pts2.ravel()
    exact32 = _is_f32(pts2)  # compile-time: float32 points, the float32 projection (as _walk)
    ins = (R2, NB, pts2, exact32, origins, dirs, start, start_face, ignore_tri, t_max, step_cap,
           TM, KD, PT, PG, PX, CV)
    outs = (out_t, out_face, out_steps, out_status, out_tet, out_lface, out_bary, out_vid)
    S = np.zeros((_NS, LANES), np.int64)
    F = np.zeros((_NF, LANES), np.float64)
    searched = 0
    culled = 0
    tied = 0
    use_pre = PT.shape[0] > 0
    pw = PG[0]
    ptile = PG[1]
    pnt = PG[2]
    use_px = PX.shape[0] > 0
    use_cv = CV.shape[0] > 0
    use_tm = TM.shape[0] > 0  # early exit (as _trace_chunk)
    use_kd = KD.shape[0] == 2 * N_KDOP  # k-DOP cull (offsets once for a shared origin)
    eye = _eye_frame(origins)  # compile-time: one origin, the points translated to it
    shared = eye or origins.shape[0] == 1
    shared_start = start.shape[0] == 1
    AB = np.empty(2 * N_KDOP)
    if use_kd and shared:
        ex, ey, ez = _world_eye(origins)
        _kdop_offsets(ex, ey, ez, KD, AB)
    cur = 0  # the current buffer of the dynamic rows (see _ND)
    cs = 0
    cf = 0
    nxt = lo
    alive = 0
    for lane in range(LANES):
        S[_S_CODE + cs, lane] = -1
    done = (1 << LANES) - 1
    while True:
        # ---- retire the lanes whose rays ended, refill them with the next rays
        while done:
            lane = _lowest_bit(done)
            done &= done - 1
            while S[_S_CODE + cs, lane] < 0 or S[_S_STEPS + cs, lane] >= step_cap:
                if S[_S_ALIVE, lane]:
                    # the ray's outputs, as _trace_chunk writes them (written out here, not in
                    # an inlined helper taking S and F: see _walk_kernels._write_ray)
                    i = S[_S_RAY, lane]
                    code = S[_S_CODE + cs, lane]
                    status = ST_CAP if code >= 0 else (ST_MISS if code == -1 else ST_HIT)
                    tri = -2 - code if code < -1 else -1
                    i0 = np.uint64(S[_S_I0 + cs, lane])
                    i1 = np.uint64(S[_S_I1 + cs, lane])
                    i2 = np.uint64(S[_S_I2 + cs, lane])
                    th = np.inf
                    bp = bq = br = 0.0
                    if status == ST_HIT:
                        ukz = np.uint64(S[_S_KZ, lane])
                        okz = F[_F_OZ, lane]
                        sz = 1.0 / dirs[i, ukz]
                        status, th, bp, bq, br = _hit_values(
                            i0, F[_F_X0 + cf, lane], F[_F_Y0 + cf, lane],
                            sz * (P[i0 * _U3 + ukz] - okz), i1, F[_F_X1 + cf, lane],
                            F[_F_Y1 + cf, lane], sz * (P[i1 * _U3 + ukz] - okz), i2,
                            F[_F_X2 + cf, lane], F[_F_Y2 + cf, lane],
                            sz * (P[i2 * _U3 + ukz] - okz), t_max[i])
                    _write_ray(i, th, tri if status == ST_HIT else -1,
                               S[_S_STEPS + cs, lane] - S[_S_OFF, lane] + S[_S_NPRE, lane],
                               status, S[_S_UT + cs, lane], S[_S_UF + cs, lane], bp, bq, br,
                               np.int64(i0), np.int64(i1), np.int64(i2), out_t, out_face,
                               out_steps, out_status, out_tet, out_lface, out_bary, out_vid)
                    S[_S_ALIVE, lane] = 0
                    alive -= 1
                    if tri >= 0 and tri == ignore_tri[i]:
                        # its ignored triangle: the scalar walk passes through it
                        s_, c_ = _alone(ins, outs, i)
                        searched += s_
                        culled += c_
                got = False
                while nxt < hi:
                    i = seq[nxt]
                    nxt += 1
                    if use_cv and CV[i] == 0:  # as _trace_chunk: only what a miss is read for
                        out_t[i] = np.inf
                        out_face[i] = -1
                        out_steps[i] = 0
                        out_status[i] = ST_MISS
                        continue
                    # the set-up below repeats _trace_chunk's (start, k-DOP, entry face, exit
                    # from the start tet): the same steps as shared inlined helpers made both
                    # kernels slower (docs/perf-log.md), so each keeps its copy
                    kx, ky, kz, sx, sy, sz = _ray_frame(dirs[i, 0], dirs[i, 1], dirs[i, 2])
                    ukx = np.uint64(kx)
                    uky = np.uint64(ky)
                    ukz = np.uint64(kz)
                    ox, oy, oz = _ray_origin(origins, i)
                    okx = _pick(kx, ox, oy, oz)
                    oky = _pick(ky, ox, oy, oz)
                    okz = _pick(kz, ox, oy, oz)
                    t0 = np.int64(start[0] if shared_start else start[i])
                    ef = np.int64(start_face[i])
                    npre = 0
                    if use_pre:
                        tl = PX[i] if use_px else ((i // pw) // ptile) * pnt + (i % pw) // ptile
                        if PT[tl, 2] > 0:
                            t0 = PT[tl, 0]
                            ef = PT[tl, 1]
                            npre = PT[tl, 2]
                    at_origin = ef < 0 or npre > 0
                    if use_kd and at_origin and not shared:
                        _kdop_offsets(ox, oy, oz, KD, AB)
                    if use_kd and at_origin and _kdop_miss(dirs[i, 0], dirs[i, 1], dirs[i, 2],
                                                           AB):
                        culled += 1  # the half-line misses the constrained faces' k-DOP
                        _end_unwalked(i, ST_MISS, 0, t0, out_t, out_face, out_steps,
                                      out_status, out_tet, out_lface, out_bary, out_vid)
                        continue
                    rmask = (_ray_cull_mask(dirs[i, 0], dirs[i, 1], dirs[i, 2]) if use_tm
                             else np.uint32(0))
                    rb = np.uint64(t0) * _U8
                    ok = False
                    if ef >= 0:  # entered through ef: its three signs must all be -1
                        a = np.uint64(R[rb + np.uint64(_FVA[ef, 0])])
                        b = np.uint64(R[rb + np.uint64(_FVA[ef, 1])])
                        c = np.uint64(R[rb + np.uint64(_FVA[ef, 2])])
                        Xa, Ya = _proj_at(P, a, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                        Xb, Yb = _proj_at(P, b, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                        Xc, Yc = _proj_at(P, c, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                        if (_side(a, Xa, Ya, b, Xb, Yb, exact32) < 0
                                and _side(b, Xb, Yb, c, Xc, Yc, exact32) < 0
                                and _side(c, Xc, Yc, a, Xa, Ya, exact32) < 0):
                            ok = True  # the carried face (a, c, b), as _trace_chunk
                            _put_face(S, F, cs, cf, lane, a, Xa, Ya, c, Xc, Yc, b, Xb, Yb)
                            S[_S_CODE + cs, lane] = 4 * t0 + ef
                            S[_S_UT + cs, lane] = t0
                            S[_S_UF + cs, lane] = ef
                            steps = 0
                    else:  # starts inside the eye's tet: its exit face
                        j0 = np.uint64(R[rb])
                        j1 = np.uint64(R[rb + _U1])
                        j2 = np.uint64(R[rb + _U2])
                        j3 = np.uint64(R[rb + _U3])
                        X0, Y0 = _proj_at(P, j0, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                        X1, Y1 = _proj_at(P, j1, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                        X2, Y2 = _proj_at(P, j2, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                        X3, Y3 = _proj_at(P, j3, ukx, uky, ukz, okx, oky, okz, sx, sy, exact32)
                        f, en = _pierced(j0, X0, Y0, j1, X1, Y1, j2, X2, Y2, j3, X3, Y3, exact32)
                        if (f >= 0 and en >= 0 and use_tm
                                and TM[j0] & TM[j1] & TM[j2] & TM[j3] & rmask):
                            # the whole start tet is beyond the box, moving away
                            _end_unwalked(i, ST_MISS, 1, t0, out_t, out_face, out_steps,
                                          out_status, out_tet, out_lface, out_bary, out_vid)
                            continue
                        if f >= 0 and en >= 0:
                            ok = True
                            q0 = _FVA[f, 0]
                            q1 = _FVA[f, 1]
                            q2 = _FVA[f, 2]
                            _put_face(S, F, cs, cf, lane, R[rb + np.uint64(q0)],
                                      _pick(q0, X0, X1, _pick(q0 - 2, X2, X3, X3)),
                                      _pick(q0, Y0, Y1, _pick(q0 - 2, Y2, Y3, Y3)),
                                      R[rb + np.uint64(q1)],
                                      _pick(q1, X0, X1, _pick(q1 - 2, X2, X3, X3)),
                                      _pick(q1, Y0, Y1, _pick(q1 - 2, Y2, Y3, Y3)),
                                      R[rb + np.uint64(q2)],
                                      _pick(q2, X0, X1, _pick(q2 - 2, X2, X3, X3)),
                                      _pick(q2, Y0, Y1, _pick(q2 - 2, Y2, Y3, Y3)))
                            S[_S_CODE + cs, lane] = R[rb + _U4 + np.uint64(f)]
                            S[_S_UT + cs, lane] = t0
                            S[_S_UF + cs, lane] = f
                            steps = 1
                    if not ok:  # anything else: the scalar walk, for this ray alone
                        s_, c_ = _alone(ins, outs, i)
                        searched += s_
                        culled += c_
                        continue
                    # the walk's own cap is max(1, step_cap - npre) (as _trace_chunk); the lane
                    # counts from step_cap - that, so that every lane is done at step_cap
                    off = step_cap - max(1, step_cap - npre)
                    if use_tm:
                        _put_masks(S, TM, cs, lane)
                        S[_S_RMASK, lane] = np.int64(rmask)
                    S[_S_STEPS + cs, lane] = steps + off
                    S[_S_OFF, lane] = off
                    S[_S_NPRE, lane] = npre
                    S[_S_KX, lane] = kx
                    S[_S_KY, lane] = ky
                    S[_S_KZ, lane] = kz
                    F[_F_SX, lane] = sx
                    F[_F_SY, lane] = sy
                    F[_F_OX, lane] = okx
                    F[_F_OY, lane] = oky
                    F[_F_OZ, lane] = okz
                    S[_S_RAY, lane] = i
                    S[_S_ALIVE, lane] = 1
                    alive += 1
                    got = True
                    break
                if not got:
                    # no rays left: an idle lane in a valid state that steps harmlessly (tet
                    # 0, never at the cap, never a tie) until the chunk's last ray ends
                    S[_S_CODE + cs, lane] = 0
                    S[_S_STEPS + cs, lane] = -(1 << 40)
                    break
        if alive == 0:
            break
        # ---- one step of every lane
        if eye and use_tm:  # (eye is a compile-time constant: two of the four compile)
            r = _packet_step_masked(R, P, TM, S, F, np.int64(cur), np.int64(step_cap))
        elif eye:
            r = _packet_step(R, P, S, F, np.int64(cur), np.int64(step_cap))
        elif use_tm:
            r = _packet_step_masked_world(R, P, TM, S, F, np.int64(cur), np.int64(step_cap))
        else:
            r = _packet_step_world(R, P, S, F, np.int64(cur), np.int64(step_cap))
        if r != _TIED:  # the step is in the other buffer
            cur = 1 - cur
            cs = cur * _ND
            cf = cur * _NDF
        else:  # a tie: every live lane takes the scalar step (exact stage, tie-break)
            tied += 1
            r = 0
            for lane in range(LANES):
                if S[_S_ALIVE, lane] == 0:
                    continue
                i0, X0, Y0, i1, X1, Y1, i2, X2, Y2 = _lane_face(S, F, cs, cf, lane)
                steps = S[_S_STEPS + cs, lane]
                ukx = np.uint64(S[_S_KX, lane])
                uky = np.uint64(S[_S_KY, lane])
                ukz = np.uint64(S[_S_KZ, lane])
                code = S[_S_CODE + cs, lane]
                ut = np.uint64(S[_S_UT + cs, lane])
                uf = np.uint64(S[_S_UF + cs, lane])
                # one step of the scalar walk (its step cap one step ahead), the early exit
                # compiled in only with masks, as in _trace_chunk
                if use_tm:
                    (st, tri, ut, uf, steps, i0, X0, Y0, i1, X1, Y1, i2, X2,
                     Y2) = _walk(R, NB, P, exact32, F[_F_OX, lane], F[_F_OY, lane],
                                 F[_F_OZ, lane], ukx, uky, ukz, F[_F_SX, lane],
                                 F[_F_SY, lane], code, steps, ut, uf, i0, X0, Y0, i1, X1, Y1, i2,
                                 X2, Y2, np.int64(-1), steps + 1, True, TM,
                                 np.uint32(S[_S_RMASK, lane]))
                else:
                    (st, tri, ut, uf, steps, i0, X0, Y0, i1, X1, Y1, i2, X2,
                     Y2) = _walk(R, NB, P, exact32, F[_F_OX, lane], F[_F_OY, lane],
                                 F[_F_OZ, lane], ukx, uky, ukz, F[_F_SX, lane],
                                 F[_F_SY, lane], code, steps, ut, uf, i0, X0, Y0, i1, X1, Y1, i2,
                                 X2, Y2, np.int64(-1), steps + 1, False, TM, np.uint32(0))
                # the face code the walk stands at: the next one (capped), the hit triangle's,
                # or -1 (the domain boundary, or an early exit)
                code = (np.int64(R[ut * _U8 + _U4 + uf]) if st == ST_CAP
                        else (-2 - tri if st == ST_HIT else np.int64(-1)))
                S[_S_CODE + cs, lane] = code
                S[_S_STEPS + cs, lane] = steps
                S[_S_UT + cs, lane] = np.int64(ut)
                S[_S_UF + cs, lane] = np.int64(uf)
                _put_face(S, F, cs, cf, lane, i0, X0, Y0, i1, X1, Y1, i2, X2, Y2)
                if use_tm:
                    _put_masks(S, TM, cs, lane)
                if code < 0 or steps >= step_cap:
                    r |= 1 << lane
        done = r
    return searched, culled, tied


@nb.njit(cache=True, parallel=True, error_model="numpy")
def _trace_packets(R, NB, pts, exact32, origins, dirs, start, start_face, ignore_tri, t_max,
                   step_cap, seq, TM, KD, PT, PG, PX, CV, ch, out_t, out_face, out_steps,
                   out_status, out_tet, out_lface, out_bary, out_vid):
    """``_walk_kernels._trace_rays`` (the same arguments and outputs, bit for bit) by packets:
    prange over chunks of ch rays, float64 or float32 points.  Returns (start searches, k-DOP
    culls, packet steps taken by the scalar step because a lane tied)."""
    n = dirs.shape[0]
    nchunk = (n + ch - 1) // ch
    searched = np.zeros(nchunk, np.int64)
    culled = np.zeros(nchunk, np.int64)
    tied = np.zeros(nchunk, np.int64)
    for c in prange(nchunk):
        lo = c * ch
        hi = min(n, lo + ch)
        searched[c], culled[c], tied[c] = _packet_chunk(
            R, NB, pts, exact32, origins, dirs, start, start_face, ignore_tri, t_max, step_cap,
            seq, TM, KD, PT, PG, PX, CV, lo, hi, out_t, out_face, out_steps, out_status, out_tet,
            out_lface, out_bary, out_vid)
    return searched.sum(), culled.sum(), tied.sum()
