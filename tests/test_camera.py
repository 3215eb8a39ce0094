"""Camera: pixel-centre rays in row-major order, the one source of rays for every renderer."""
import numpy as np
import pytest

from deformtet.renderer.camera import Camera


def test_rays_shape_order_and_unit_length():
    cam = Camera([0, 0, 5], [0, 0, 0], fov_deg=50, width=7, height=5)
    o, d = cam.rays()
    assert o.shape == d.shape == (35, 3)
    np.testing.assert_array_equal(o, np.broadcast_to([0.0, 0.0, 5.0], (35, 3)))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-15)
    # odd sizes: the centre pixel looks exactly at the target
    np.testing.assert_allclose(d[2 * 7 + 3], [0, 0, -1], atol=1e-15)
    # row-major: the row index changes the vertical component, the column the horizontal one
    grid = d.reshape(5, 7, 3)
    assert (np.diff(grid[:, 3, 1]) < 0).all()   # rows go down the image
    assert (np.diff(grid[2, :, 0]) > 0).all()   # columns go right (+x for this view)


def test_field_of_view_and_aspect():
    fov, w, h = 40.0, 9, 5
    cam = Camera([1, 2, 3], [1, 2, -7], fov_deg=fov, width=w, height=h)
    grid = cam.directions().reshape(h, w, 3)
    top, bottom = grid[0, w // 2], grid[-1, w // 2]
    ty = (1 - 1 / h) * np.tan(np.radians(fov) / 2)
    np.testing.assert_allclose(np.arccos(top @ bottom), 2 * np.arctan(ty), rtol=1e-12)
    left, right = grid[h // 2, 0], grid[h // 2, -1]
    tx = (1 - 1 / w) * np.tan(np.radians(fov) / 2) * w / h
    np.testing.assert_allclose(np.arccos(left @ right), 2 * np.arctan(tx), rtol=1e-12)


def test_up_and_right_follow_the_basis():
    cam = Camera([0, 0, 0], [0, 0, 1], up=[0, 1, 0], width=4, height=4)
    fwd, right, up = cam.basis
    np.testing.assert_allclose(np.cross(fwd, up), right, atol=1e-15)
    grid = cam.directions().reshape(4, 4, 3)
    assert (grid[0] @ up > 0).all() and (grid[-1] @ up < 0).all()
    assert (grid[:, 0] @ right < 0).all() and (grid[:, -1] @ right > 0).all()


def test_project_inverts_rays():
    cam = Camera([0.3, -1.0, 4.0], [0.0, 0.5, 0.0], up=[0, 0, 1], fov_deg=70, width=6,
                 height=4)
    o, d = cam.rays()
    pix = cam.project(o + 2.5 * d)
    ii, jj = np.meshgrid(np.arange(4), np.arange(6), indexing="ij")
    np.testing.assert_allclose(pix[:, 0], ii.ravel() + 0.5, atol=1e-9)
    np.testing.assert_allclose(pix[:, 1], jj.ravel() + 0.5, atol=1e-9)
    assert np.isnan(cam.project(cam.eye - (cam.target - cam.eye))).all()


def test_framing_fills_the_view():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3)) * [3.0, 1.0, 0.5] + [10, -2, 4]
    cam = Camera.framing(pts, direction=(0.2, -0.1, -1.0), fov_deg=35, width=64, height=48)
    pix = cam.project(pts)
    assert np.isfinite(pix).all()
    assert (pix[:, 0] >= -1e-9).all() and (pix[:, 0] <= 48 + 1e-9).all()
    assert (pix[:, 1] >= -1e-9).all() and (pix[:, 1] <= 64 + 1e-9).all()
    # fill=1: some point touches the border
    margin = min(pix[:, 0].min(), 48 - pix[:, 0].max(), pix[:, 1].min(), 64 - pix[:, 1].max())
    assert margin < 1e-6


@pytest.mark.parametrize("kwargs, match", [
    (dict(eye=[0, 0, 0], target=[0, 0, 0]), "coincide"),
    (dict(eye=[0, 0, 0], target=[0, 1, 0], up=[0, 2, 0]), "parallel"),
    (dict(eye=[0, 0, 0], target=[0, 0, 1], fov_deg=180), "fov_deg"),
    (dict(eye=[0, 0, 0], target=[0, 0, 1], width=0), "width"),
    (dict(eye=[0, 0, 0], target=[0, 0, 1], height=2.5), "height"),
    (dict(eye=[0, 0], target=[0, 0, 1]), "eye"),
    (dict(eye=[0, 0, np.nan], target=[0, 0, 1]), "eye"),
])
def test_bad_camera_is_a_clear_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Camera(**kwargs)


def test_directions_of_chosen_pixels_are_the_same_rows():
    """directions(pixels): the rows of the full array for those pixels, bit for bit, in their
    order (the render driver traces every accelerator's camera rays in tile order from it, and
    accelerators compare rays by pixel)."""
    cam = Camera([0.3, -0.2, 4.0], [0.1, 0.0, 0.0], fov_deg=47, width=23, height=17)
    full = cam.directions()
    rng = np.random.default_rng(3)
    for px in (rng.permutation(23 * 17), rng.integers(0, 23 * 17, 50), np.arange(0)):
        got = cam.directions(px)
        assert got.shape == (len(px), 3)
        assert np.array_equal(got, full[px])
    for bad in (np.array([23 * 17]), np.array([-1]), np.zeros((2, 2), np.int64),
                np.array([2.9]), np.ones(23 * 17, bool)):
        with pytest.raises(ValueError, match="pixels must be"):
            cam.directions(bad)


def test_the_obvious_first_render_works(tmp_path):
    """tetrahedralize, frame the surface, render: the framing's eye falls outside the default
    domain (it used to fail with 'outside the tetrahedralized domain'); Camera.framing(...,
    inside=mesh) keeps it inside, widening the view, and tetrahedralize(..., include=[eye])
    grows the domain to hold it instead."""
    import deformtet as dt

    mesh = dt.tetrahedralize("elephant.off", backend="tetgen", cache_dir=tmp_path)
    pts = mesh.points[np.unique(mesh.surface_faces)]
    far = dt.Camera.framing(pts, width=32, height=32)
    with pytest.raises(ValueError, match="outside the tetrahedralized domain"):
        dt.render(mesh, far)
    near = dt.Camera.framing(pts, width=32, height=32, inside=mesh)
    lo, hi = mesh.bounds
    assert (near.eye > lo).all() and (near.eye < hi).all() and near.fov_deg > far.fov_deg
    r = dt.render(mesh, near)
    assert r.lost == 0 and 0.05 < (r.face >= 0).mean() < 0.95
    # every surface point is in view
    rc = near.project(pts)
    assert (rc >= 0).all() and (rc[:, 0] <= 32).all() and (rc[:, 1] <= 32).all()
    grown = dt.tetrahedralize("elephant.off", backend="tetgen", include=[far.eye],
                              cache_dir=tmp_path)
    r2 = dt.render(grown, far)
    assert r2.lost == 0 and (r2.face >= 0).any()
    with pytest.raises(dt.InputError, match="domain= or include="):
        dt.tetrahedralize("elephant.off", domain=mesh.bounds, include=[far.eye])
