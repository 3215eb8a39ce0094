"""The walk's kernels index no array out of bounds: a trace and a render run in a subprocess
with numba's bounds checking on (``NUMBA_BOUNDSCHECK=1``, its own empty cache, so every kernel
is compiled with the checks).  The shipped kernels run without checks, so an out-of-bounds read
that an optimisation happens to remove (an early-exit test on an empty mask array, say) would
otherwise go unseen.  The render's camera rays take the packet walk, whose numba-level indexing
is checked too (the loads in its LLVM IR are not; see ``accel/_kernels/packets.py``).  float64
only: the float32 paths compile the same indexing (about 35 s more)."""
import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import numpy as np
    from deformtet import TetMesh, WalkOptions, intersect, render
    from deformtet.accel import tetwalk as trace
    from deformtet.renderer.camera import Camera
    from deformtet.pipeline.study.extremes import kuhn_lattice

    pts, tets = kuhn_lattice(6)
    cen = pts[tets].mean(axis=1)
    mesh = TetMesh.from_tets(pts, tets, ((cen > 2) & (cen < 4)).all(axis=1).astype(int))
    rng = np.random.default_rng(0)
    o = rng.uniform(0.5, 5.5, (500, 3))
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for early_exit in (True, False):  # with the masks, and with none (an empty array)
        r = intersect(mesh, o, d, options=WalkOptions(early_exit=early_exit))
        assert r.lost == 0 and (r.face >= 0).any()
    eye = np.array([3.0, 3.2, 5.7])
    for kdop in (True, False):  # one origin: the eye's frame; no k-DOP: with the masks
        r = intersect(mesh, eye, d, options=WalkOptions(kdop=kdop))
        assert r.lost == 0 and (r.face >= 0).any()
    cam = Camera([3.0, 3.2, 5.7], [3.0, 3.0, 3.0], fov_deg=50, width=24, height=24)
    packets = trace._pk._trace_packets
    calls = []
    trace._pk._trace_packets = lambda *a: calls.append(1) or packets(*a)
    for coverage in (True, False):  # the kept camera rays; all, with the k-DOP cull
        img = render(mesh, cam, options=WalkOptions(coverage=coverage))
        assert img.lost == 0 and (img.face >= 0).any() and img.counters["shadow_rays"] > 0
    assert calls  # the camera rays took the packet walk
    print("bounds ok")
""")


def test_kernels_within_bounds(tmp_path):
    env = {**os.environ, "NUMBA_BOUNDSCHECK": "1", "NUMBA_CACHE_DIR": str(tmp_path / "numba"),
           "PYTHONPATH": os.pathsep.join([os.path.dirname(os.path.dirname(__file__)),
                                          os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0 and "bounds ok" in out.stdout, out.stderr[-3000:]
