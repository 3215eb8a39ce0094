"""Fields: divergence, analytic Jacobians, independent formulas, continuity, algebra, ramps."""
from __future__ import annotations

import math

import numpy as np
import pytest

import fields
from fields.tools import blend

RNG = np.random.default_rng(20240607)


def _cube(n, half=1.2, rng=RNG):
    return rng.uniform(-half, half, (n, 3))


def _catalogue():
    """(name, field, sample points) for every shipped field and for composites."""
    p = _cube(400)
    tools_pts = np.vstack([_cube(300, 1.05), _sphere_shell(200, 0.3, 1.0)])
    moving = fields.Translate(center_velocity=(0.2, 0.0, 0.1))
    return [
        ("rotation", fields.Rotation(axis=(1, 2, 3), center=(0.1, -0.2, 0.3), strength=0.7), p),
        ("translate", fields.Translate(direction=(1, -1, 2), center=(0.1, 0.0, 0.0)), tools_pts),
        ("spin", fields.Spin(axis=(0, 1, 1)), tools_pts),
        ("twist", fields.Twist(axis=(0.3, 0.2, 1.0), inner_radius=0.2), tools_pts),
        ("bend", fields.Bend(axis=(1, 1, 0), direction=(0, 0, 1), inner_radius=0.0), tools_pts),
        ("leveque", fields.LeVeque(), _cube(400, 0.99)),
        ("abc", fields.ABC(center=(0.3, 0.1, -0.2), radius=0.8), p),
        ("taylor_green", fields.TaylorGreen(radius=0.9), p),
        ("curl_noise", fields.CurlNoise(n_modes=8, evolution=0.3), p),
        ("curl_noise_global", fields.CurlNoise(bounds=None, seed=3), p),
        ("abc_box_ramp", fields.ABC().ramped(fields.BoxRamp((-1, -1, -1), (1, 1, 1), 0.4)), p),
        ("tg_sphere_ramp", fields.TaylorGreen().ramped(
            fields.SphereRamp((0.1, 0, 0), 0.6, 0.3, solid=True),
            fields.PlaneRamp((0, 0, 0.2), (0, 1, 1), 0.5)), p),
        ("sum", fields.Twist() + 0.3 * fields.ABC() - fields.Rotation(axis=(1, 0, 0)), tools_pts),
        ("modulated", fields.Bend().modulated(fields.Sine(0.7, 0.2)), tools_pts),
        ("retimed", fields.LeVeque().retimed(2.0, 0.3), _cube(300, 0.99)),
        ("moving_tool", moving, tools_pts),
        ("ramped_tool", fields.Translate().ramped(fields.PlaneRamp((0, 0, 0), (1, 0, 0), 0.3)),
         tools_pts),
    ]


def _sphere_shell(n, r0, r1, rng=RNG):
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * rng.uniform(r0, r1, n)[:, None]


CATALOGUE = _catalogue()
IDS = [c[0] for c in CATALOGUE]


@pytest.mark.parametrize("name,field,pts", CATALOGUE, ids=IDS)
def test_divergence_is_zero_to_rounding(name, field, pts):
    for t in (0.0, 0.37, 1.3):
        v, J = field.velocity_jacobian(pts, t)
        assert np.isfinite(J).all()
        div = np.trace(J, axis1=1, axis2=2)
        scale = 1.0 + np.abs(J).max()
        assert np.abs(div).max() <= 1e-13 * scale * 10, name
        # the field is not trivially zero where we test (else the check means nothing)
        if t == 0.37:
            assert np.abs(J).max() > 1e-3, name


def _fd_jacobian(field, pts, t, eps):
    J = np.empty((len(pts), 3, 3))
    for b in range(3):
        e = np.zeros(3)
        e[b] = eps
        J[:, :, b] = (field.velocity(pts + e, t) - field.velocity(pts - e, t)) / (2 * eps)
    return J


@pytest.mark.parametrize("name,field,pts", CATALOGUE, ids=IDS)
def test_analytic_jacobian_matches_central_differences(name, field, pts):
    t = 0.37
    J = field.jacobian(pts, t)
    Jfd = _fd_jacobian(field, pts, t, 1e-6)
    err = np.linalg.norm(J - Jfd, axis=(1, 2))
    scale = np.abs(J).max()
    assert scale > 1e-3
    assert err.max() <= 1e-6 * scale, (name, err.max(), scale)


def test_velocity_at_scalar_point_and_shapes():
    f = fields.Twist()
    v = f.velocity([0.1, 0.2, 0.3])
    assert v.shape == (1, 3)
    assert f.jacobian(np.zeros((0, 3))).shape == (0, 3, 3)
    assert f.divergence(np.zeros((4, 3))).shape == (4,)


# ------------------------------------------------------------------ independent formulas
def test_rotation_formula():
    a = np.array([1.0, 2.0, -0.5])
    a /= np.linalg.norm(a)
    c = np.array([0.3, -0.1, 0.2])
    f = fields.Rotation(axis=a, center=c, strength=1.7)
    x = _cube(100)
    np.testing.assert_allclose(f.velocity(x), 1.7 * np.cross(a, x - c), atol=1e-14, rtol=1e-12)
    W = 1.7 * np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    np.testing.assert_allclose(f.jacobian(x), np.broadcast_to(W, (100, 3, 3)), atol=1e-14)


def test_leveque_matches_published_formula():
    f = fields.LeVeque(center=(0.5, 0.5, 0.5), radius=0.5, period=3.0)  # the unit cube
    u = RNG.uniform(0.0, 1.0, (200, 3))
    x, y, z = u.T
    s, pi = np.sin, np.pi
    for t in (0.0, 0.4, 2.2):
        g = np.cos(pi * t / 3.0)
        ref = g * np.column_stack([2 * s(pi * x) ** 2 * s(2 * pi * y) * s(2 * pi * z),
                                   -s(2 * pi * x) * s(pi * y) ** 2 * s(2 * pi * z),
                                   -s(2 * pi * x) * s(2 * pi * y) * s(pi * z) ** 2])
        np.testing.assert_allclose(f.velocity(u, t), ref, atol=1e-13)
    # zero outside the cube
    out = np.array([[1.2, 0.5, 0.5], [-0.1, 0.3, 0.3], [0.5, 0.5, 1.0001]])
    assert not f.velocity(out, 0.0).any()


def test_abc_and_taylor_green_formulas():
    A, B, C = 1.3, 0.7, -0.4
    c = np.array([0.2, 0.0, -0.3])
    R = 0.8
    f = fields.ABC(A, B, C, center=c, radius=R, strength=1.5)
    x = _cube(200)
    z = np.pi * (x - c) / R
    u = np.column_stack([A * np.sin(z[:, 2]) + C * np.cos(z[:, 1]),
                         B * np.sin(z[:, 0]) + A * np.cos(z[:, 2]),
                         C * np.sin(z[:, 1]) + B * np.cos(z[:, 0])])
    np.testing.assert_allclose(f.velocity(x), 1.5 * R / np.pi * u, atol=1e-14)
    # |J|_F is constant = strength * sqrt(A^2 + B^2 + C^2)
    nj = np.linalg.norm(f.jacobian(x), axis=(1, 2))
    np.testing.assert_allclose(nj, 1.5 * math.sqrt(A * A + B * B + C * C), rtol=1e-13)

    g = fields.TaylorGreen(center=c, radius=R, strength=2.0)
    ref = np.column_stack([np.sin(z[:, 0]) * np.cos(z[:, 1]) * np.cos(z[:, 2]),
                           -np.cos(z[:, 0]) * np.sin(z[:, 1]) * np.cos(z[:, 2]),
                           np.zeros(len(z))])
    np.testing.assert_allclose(g.velocity(x), 2.0 * R / np.pi * ref, atol=1e-14)


def _curl_noise_numpy(f: fields.CurlNoise, x, t):
    """v = curl(phi psi) = phi curl psi + grad phi x psi, written out in numpy."""
    k, a, ph, om = f.modes[:, 0:3], f.modes[:, 3:6], f.modes[:, 6], f.modes[:, 7]
    y = (x - f.center) / f.radius
    th = y @ k.T + ph + om * t                                     # (n, m)
    psi = np.sin(th) @ a                                           # (n, 3)
    curl = np.cos(th) @ np.cross(k, a)                             # (n, 3), d/dy
    if f.bounds is None:
        return f.strength * f.radius * curl
    lo, hi = (np.asarray(b, float) for b in f.bounds)
    w = 0.25 * f.radius
    dlo, dhi = x - lo, hi - x
    d = np.minimum(dlo, dhi)
    sgn = np.where(dlo <= dhi, 1.0, -1.0)
    s = np.clip(d / w, 0, 1)
    S = s ** 3 * (10 - 15 * s + 6 * s * s)
    dS = 30 * s * s * (s - 1) ** 2 * sgn / w
    phi = S.prod(axis=1)
    grad = np.column_stack([dS[:, 0] * S[:, 1] * S[:, 2], S[:, 0] * dS[:, 1] * S[:, 2],
                            S[:, 0] * S[:, 1] * dS[:, 2]])
    # world potential is strength * R^2 * psi(y); grad_x of it is strength * R * grad_y psi
    v = f.strength * (f.radius * phi[:, None] * curl
                      + f.radius ** 2 * np.cross(grad, psi))
    return v


def test_curl_noise_matches_numpy_formula_with_ramp():
    f = fields.CurlNoise(center=(0.1, 0.2, -0.1), radius=0.9, strength=1.3, n_modes=12,
                         evolution=0.5, seed=7)
    x = _cube(300, 1.0)
    for t in (0.0, 0.8):
        np.testing.assert_allclose(f.velocity(x, t), _curl_noise_numpy(f, x, t), atol=1e-12)
    g = fields.CurlNoise(bounds=None, seed=2)
    np.testing.assert_allclose(g.velocity(x), _curl_noise_numpy(g, x, 0.0), atol=1e-12)


def test_curl_noise_rms_jacobian_is_strength():
    f = fields.CurlNoise(bounds=None, strength=2.0, n_modes=64, seed=1)
    nj = np.linalg.norm(f.jacobian(_cube(20000, 3.0)), axis=(1, 2))
    assert 1.8 < np.sqrt((nj ** 2).mean()) < 2.2


def _tool_numpy(kind, x, c, R, ri, s, frame):
    """vFTS06 tools from blend() in numpy: v = s R (grad_y p x grad_y q)."""
    y = (x - c) @ frame.T / R
    r = np.linalg.norm(y, axis=1)
    b, db, _ = blend(r, ri, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        gb = np.where(r[:, None] > 0, db[:, None] * y / r[:, None], 0.0)
    y0, y1, y2 = y.T
    z = np.zeros(len(y))
    if kind == "translate":
        p0, gp0 = y0, np.column_stack([z + 1, z, z])
        gq = np.column_stack([z, z + 1, z])
    elif kind == "spin":
        p0, gp0 = y2, np.column_stack([z, z, z + 1])
        gq = np.column_stack([y0, y1, z])
    elif kind == "twist":
        p0, gp0 = 0.5 * y2 ** 2, np.column_stack([z, z, y2])
        gq = np.column_stack([y0, y1, z])
    else:  # bend
        p0, gp0 = y2, np.column_stack([z, z, z + 1])
        gq = np.column_stack([0.5 * (y0 ** 2 + y1 ** 2), y0 * y1, z])
    gp = b[:, None] * gp0 + p0[:, None] * gb
    vloc = np.cross(gp, gq)
    return s * R * vloc @ frame


@pytest.mark.parametrize("kind", ["translate", "spin", "twist", "bend"])
def test_tools_match_numpy_formula(kind):
    c = np.array([0.2, -0.1, 0.05])
    R, ri, s = 1.1, 0.35, 0.8
    if kind == "translate":
        f = fields.Translate((1, 2, 2), c, R, ri * R, s)
    elif kind == "spin":
        f = fields.Spin((0, 1, 2), c, R, ri * R, s)
    elif kind == "twist":
        f = fields.Twist((2, 1, 0), c, R, ri * R, s)
    else:
        f = fields.Bend((1, 0, 1), (0, 1, 0), c, R, ri * R, s)
    x = c + _sphere_shell(500, 0.0, 1.2 * R)
    np.testing.assert_allclose(f.velocity(x), _tool_numpy(kind, x, c, R, ri, s, f.frame),
                               atol=1e-13)


def test_tools_inner_region_motion():
    x = _sphere_shell(200, 0.0, 0.49)  # inside the default inner radius 0.5
    d = np.array([1.0, 2.0, 2.0]) / 3.0
    np.testing.assert_allclose(fields.Translate(d, strength=0.4).velocity(x),
                               np.broadcast_to(0.4 * d, x.shape), atol=1e-15)
    a = np.array([0.0, 0.6, 0.8])
    np.testing.assert_allclose(fields.Spin(a, strength=1.5).velocity(x), 1.5 * np.cross(a, x),
                               atol=1e-15)
    h = x @ a
    np.testing.assert_allclose(fields.Twist(a, strength=1.5).velocity(x),
                               1.5 * h[:, None] * np.cross(a, x), atol=1e-15)
    f = fields.Bend()  # u = x, d = z
    s, hh = x[:, 0], x[:, 2]
    ref = 0.5 * np.column_stack([-s * hh, 0 * s, 0.5 * (s * s + hh * hh)])
    np.testing.assert_allclose(f.velocity(x), ref, atol=1e-15)


# ------------------------------------------------------------------ region of influence
TOOLS = [fields.Translate(direction=(0.3, -1, 0.5)), fields.Spin(axis=(1, 1, 0)),
         fields.Twist(axis=(0, 1, 1)), fields.Bend(axis=(0, 1, 0), direction=(1, 0, 1))]


@pytest.mark.parametrize("tool", TOOLS, ids=lambda t: type(t).__name__)
@pytest.mark.parametrize("which", ["inner", "outer"])
def test_tools_continuous_across_region_boundaries(tool, which):
    d = RNG.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = tool.inner_radius if which == "inner" else tool.radius
    jumps = []
    for delta in (1e-4, 1e-6):
        lo = tool.velocity_jacobian(d * r * (1 - delta))
        hi = tool.velocity_jacobian(d * r * (1 + delta))
        jumps.append((np.abs(lo[0] - hi[0]).max(), np.abs(lo[1] - hi[1]).max()))
    (dv1, dj1), (dv2, dj2) = jumps
    # a continuous v and J: the differences vanish with delta (at least linearly)
    assert dv2 <= 1e-5 and dj2 <= 1e-3
    assert dj2 <= dj1 * 0.05 + 1e-12
    if which == "outer":
        # approaching r_o from inside, v -> 0 like delta^2 and J -> 0 like delta
        v1, J1 = tool.velocity_jacobian(d * r * (1 - 1e-4))
        v2, J2 = tool.velocity_jacobian(d * r * (1 - 1e-6))
        assert np.abs(v1).max() > 0 and np.abs(J1).max() > 0
        assert np.abs(v2).max() <= 1e-3 * np.abs(v1).max()
        assert np.abs(J2).max() <= 0.05 * np.abs(J1).max()
        v, J = tool.velocity_jacobian(d * r * (1 + 1e-12))
        assert not v.any() and not J.any()


def test_cubic_blend_would_fail_the_continuity_check():
    """The check above detects a Jacobian jump: the cubic 3s^2 - 2s^3 blend has one at r_o."""
    def cubic_translate_jacobian(x, h=1e-7):
        def vel(x):
            r = np.linalg.norm(x, axis=1)
            s = np.clip((r - 0.5) / 0.5, 0, 1)
            b = 1 - (3 * s * s - 2 * s ** 3)
            db = np.where((s > 0) & (s < 1), -(6 * s - 6 * s * s) / 0.5, 0.0)
            gb = db[:, None] * x / r[:, None]
            gp = b[:, None] * np.array([1.0, 0, 0]) + x[:, :1] * gb
            return np.cross(gp, np.array([0, 1.0, 0]))
        return np.stack([(vel(x + h * e) - vel(x - h * e)) / (2 * h) for e in np.eye(3)], axis=2)

    d = np.array([[0.6, 0.0, 0.8]])
    jump = np.abs(cubic_translate_jacobian(d * (1 - 1e-4)) - cubic_translate_jacobian(
        d * (1 + 1e-4))).max()
    assert jump > 0.5  # a jump of order 1: such a blend would fail test_tools_continuous_...
    ours = fields.Translate()
    assert np.abs(ours.jacobian(d * (1 - 1e-4)) - ours.jacobian(d * (1 + 1e-4))).max() < 1e-2


def test_compact_support_is_exactly_zero_outside():
    far = np.array([[1.0, 1.0, 1.0], [-1, -1, -1], [1.0001, 0, 0], [0, -1.5, 0.2]])
    for tool in TOOLS:
        v, J = tool.velocity_jacobian(far)
        assert not v.any() and not J.any()


# ------------------------------------------------------------------ algebra and time
def test_sum_scale_and_sum_builtin():
    f, g = fields.Twist(), fields.ABC(strength=0.3)
    x = _cube(50)
    np.testing.assert_allclose((f + g).velocity(x, 0.2),
                               f.velocity(x, 0.2) + g.velocity(x, 0.2), atol=1e-15)
    np.testing.assert_allclose((2.5 * f - g).jacobian(x),
                               2.5 * f.jacobian(x) - g.jacobian(x), atol=1e-14)
    np.testing.assert_allclose(sum([f, g, f]).velocity(x), (2 * f + g).velocity(x), atol=1e-15)
    assert not fields.Field().velocity(x).any()
    np.testing.assert_allclose((f / 2).velocity(x), 0.5 * f.velocity(x), atol=1e-16)


def test_modulated_and_retimed():
    f = fields.CurlNoise(evolution=0.7, seed=4)
    x = _cube(60)
    w = fields.Window(0.2, 1.0, 0.3)
    for t in (0.0, 0.3, 0.6, 0.95, 1.2):
        np.testing.assert_allclose(f.modulated(w).velocity(x, t), w(t) * f.velocity(x, t),
                                   atol=1e-15)
        g = f.retimed(2.5, 0.4)
        np.testing.assert_allclose(g.velocity(x, t), 2.5 * f.velocity(x, 2.5 * (t - 0.4)),
                                   atol=1e-14)
        # an envelope attached before retiming follows the retimed clock
        h = f.modulated(w).retimed(-1.5, 0.1)
        np.testing.assert_allclose(
            h.velocity(x, t), -1.5 * w(-1.5 * (t - 0.1)) * f.velocity(x, -1.5 * (t - 0.1)),
            atol=1e-14)


def test_envelope_values():
    tr = fields.TimeReversal(3.0)
    np.testing.assert_allclose(tr([0.0, 1.5, 3.0]), [1.0, 0.0, -1.0], atol=1e-15)
    w = fields.Window(1.0, 2.0, 0.25)
    assert w(0.5) == 0 and w(1.5) == 1 and w(2.5) == 0 and 0 < w(1.1) < 1
    np.testing.assert_allclose(fields.Sine(2.0, 0.5)(0.3), math.sin(math.pi * 0.3 + 0.5))


@pytest.mark.parametrize("env", [fields.TimeReversal(1.3), fields.Sine(0.8, 1.1),
                                 fields.Window(0.3, 1.4, 0.2)], ids=["cos", "sin", "window"])
def test_jacobian_bound_covers_time_window(env):
    f = fields.Rotation(strength=2.0).modulated(env)  # |J|_F = 2 sqrt 2 |env(t)|
    x = _cube(5)
    rng = np.random.default_rng(5)
    for _ in range(30):
        ta, tb = np.sort(rng.uniform(-0.5, 2.5, 2))
        sampled = 2 * math.sqrt(2) * np.abs(env(np.linspace(ta, tb, 2001))).max()
        bound = f.jacobian_bound(x, ta, tb)
        assert sampled <= bound * (1 + 1e-12)
        assert bound <= sampled + 2 * math.sqrt(2) * 0.02  # tight (only sampling slack)


# ------------------------------------------------------------------ ramps
def test_box_ramp_fixes_the_box_and_keeps_the_core():
    f = fields.ABC()
    lo, hi, w = np.array([-1.0, -0.8, -1.2]), np.array([1.0, 0.9, 1.1]), 0.3
    g = f.ramped(fields.BoxRamp(lo, hi, w))
    outside = np.array([[1.0, 0, 0], [1.3, 0.2, 0.1], [0, 0.9, 0], [0.2, 0.1, -1.2],
                        [1, 0.9, 1.1], [-1, -0.8, -1.2]])
    v, J = g.velocity_jacobian(outside)
    assert not v.any() and not J.any()
    core = RNG.uniform(lo + w, hi - w, (200, 3))
    np.testing.assert_allclose(g.velocity_jacobian(core)[0], f.velocity(core), atol=1e-15)
    # near a face the ramp changes the field but keeps it divergence-free (tested above too)
    near = RNG.uniform(lo, hi, (200, 3))
    assert np.abs(np.trace(g.jacobian(near), axis1=1, axis2=2)).max() < 1e-12


def test_solid_sphere_ramp_holds_the_inside_fixed():
    g = fields.TaylorGreen().ramped(fields.SphereRamp((0.2, 0, 0), 0.5, 0.2, solid=True))
    inside = (0.2, 0, 0) + _sphere_shell(100, 0.0, 0.5)
    v, J = g.velocity_jacobian(inside)
    assert not v.any() and not J.any()


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("make", [
    lambda: fields.Translate(radius=0.0),
    lambda: fields.Translate(radius=1.0, inner_radius=1.0),
    lambda: fields.Twist(axis=(0, 0, 0)),
    lambda: fields.Bend(axis=(1, 0, 0), direction=(2, 0, 0)),
    lambda: fields.LeVeque(period=-1.0),
    lambda: fields.Rotation(center=(0, 0)),
    lambda: fields.BoxRamp((0, 0, 0), (1, 1, 1), 0.6),
    lambda: fields.SphereRamp((0, 0, 0), 0.5, 0.5),
    lambda: fields.Window(1.0, 0.5),
    lambda: fields.CurlNoise(n_modes=0),
    lambda: fields.Rotation().velocity(np.zeros((3, 2))),
    lambda: fields.Rotation().velocity([[0.0, np.nan, 0.0]]),
    lambda: fields.Rotation().retimed(0.0),
    lambda: fields.Rotation().modulated(2.0),
    lambda: fields.Rotation() * np.ones(3),
    lambda: fields.Twist(strength=float("nan")),
    lambda: fields.Twist() * float("inf"),
])
def test_bad_input_raises_value_error(make):
    with pytest.raises((ValueError, TypeError)):
        make()


# ------------------------------------------------------------------ numba interface and bound
def test_eval_point_callable_from_a_user_numba_kernel():
    import numba as nb

    @nb.njit
    def user_kernel(kinds, offsets, data, pts, t, v, J):
        w = fields.make_work()
        res = np.empty(12)
        for i in range(pts.shape[0]):
            fields.eval_point(kinds, offsets, data, pts[i, 0], pts[i, 1], pts[i, 2], t, True,
                              res, w)
            for a in range(3):
                v[i, a] = res[a]
                for b in range(3):
                    J[i, a, b] = res[3 + 3 * a + b]

    f = fields.Twist() + fields.CurlNoise(seed=5) - 0.5 * fields.LeVeque()
    x = _cube(100)
    v = np.empty((100, 3))
    J = np.empty((100, 3, 3))
    prog = f.program
    user_kernel(prog.kinds, prog.offsets, prog.data, x, 0.4, v, J)
    np.testing.assert_array_equal(v, f.velocity(x, 0.4))
    np.testing.assert_array_equal(J, f.jacobian(x, 0.4))


def test_jacobian_bound_bounds_the_jacobian_at_the_points():
    f = (fields.Twist(strength=2.0) + fields.ABC(strength=0.5).modulated(fields.Sine(1.0))
         - fields.Bend(center=(0.3, 0, 0)))
    x = _cube(300, 1.0)
    b = f.jacobian_bound(x, 0.1, 0.6)
    worst = max(np.linalg.norm(f.jacobian(x, t), axis=(1, 2)).max()
                for t in np.linspace(0.1, 0.6, 11))
    assert worst <= b <= 3 * worst


@pytest.mark.parametrize("cls", [fields.Rotation, fields.Translate, fields.Spin, fields.Twist,
                                 fields.Bend, fields.LeVeque, fields.ABC, fields.TaylorGreen,
                                 fields.CurlNoise])
def test_defaults_act_on_the_unit_region(cls):
    f = cls()
    inside = _cube(500, 0.9)
    v = f.velocity(inside, 0.1)
    assert np.isfinite(v).all() and np.abs(v).max() > 1e-2
    if cls not in (fields.Rotation, fields.ABC, fields.TaylorGreen):  # compact by default
        far = np.array([[1.0, 1.0, 1.0], [-1.0, 1.0, -1.0], [2.0, 0.0, 0.0], [0.0, 0.0, -1.5]])
        assert not f.velocity(far, 0.1).any()


def test_a_subclass_overriding_velocity_is_refused_with_the_way_to_write_one():
    """Every evaluation reads a field's terms through one compiled kernel, so an overridden
    velocity would be ignored silently (the points would not move): the class is refused when
    it is defined, and the message says how to build a field instead."""
    with pytest.raises(TypeError, match=r"overrides velocity.*Build your field from the shipped"):
        class Mine(fields.Field):  # noqa: F841 - its definition is what is tested
            def velocity(self, x, t=0.0):
                return np.zeros_like(x)
    with pytest.raises(TypeError, match="overrides jacobian"):
        class Mine2(fields.Field):  # noqa: F841
            def jacobian(self, x, t=0.0):
                return np.zeros((len(x), 3, 3))

    class Built(fields.Field):  # a constructor that composes shipped fields is fine
        def __init__(self, strength=1.0):
            super().__init__((fields.Twist(axis=(0, 1, 0), radius=0.8, strength=strength)
                              + 0.1 * fields.Translate(direction=(0, 0, 1))).terms)

    p = np.random.default_rng(2).uniform(-1, 1, (200, 3))
    ref = fields.Twist(axis=(0, 1, 0), radius=0.8) + 0.1 * fields.Translate(direction=(0, 0, 1))
    moved = fields.advect(Built(), p, 0.0, 0.4)
    assert np.abs(moved - p).max() > 1e-2
    np.testing.assert_array_equal(moved, fields.advect(ref, p, 0.0, 0.4))
