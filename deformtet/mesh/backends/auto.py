"""The default ``"auto"`` build: a fast exact path for clean input, a robust one for the rest.

Decision, recorded in ``stats["backend"]``, ``stats["backend_reason"]`` and
``stats["attempts"]``:

1. TetGen (exact: the constrained faces are the input triangles) when it is installed and every
   surface is closed and consistently oriented. TetGen runs in a child process; a refusal (for
   example a self-intersection), a failure to preserve the surface, or a crash (a signal) moves
   on to step 2.
2. fTetWild (pytetwild) otherwise: it accepts self-intersections, open surfaces, non-manifold
   edges and overlapping objects, and keeps the surface within its envelope; the measured error
   is recorded in ``stats["surface_error"]``.

The surfaces arrive repaired (:mod:`deformtet.mesh.repair`, ``repair=True`` by default for
``"auto"``), which makes many dirty inputs clean enough for step 1.
"""
from __future__ import annotations

from ..surfaces import InputError
from ..tetmesh import TetMeshError
from .errors import BackendCrash, BackendError
from .ftetwild import build_ftetwild
from .tetgen import build_tetgen, has_tetgen

#: TetGen options left out of what the fallback passes on (fTetWild reads only its own).
_TETGEN_ONLY = ("quality", "minratio", "mindihedral", "switches")


def build_auto(surfaces, domain, options, isolate, progress):
    """Try the exact path, fall back to the robust one; return (mesh, stats extra)."""
    attempts = []
    open_names = [s.name for s in surfaces if not s.closed]
    if not has_tetgen():
        reason = "tetgen is not installed (pip install 'deformtet[tetgen]' for the exact path)"
    elif open_names:
        reason = f"surface(s) {open_names} are open or non-manifold; tetgen needs closed input"
    else:
        try:
            mesh, extra = build_tetgen(surfaces, domain, options, isolate, progress)
            extra.update({"backend": "tetgen", "backend_reason": "clean closed input: exact path",
                          "attempts": [{"backend": "tetgen", "ok": True}]})
            return mesh, extra
        except BackendCrash as exc:
            reason = f"tetgen crashed ({exc.signal_name})"
            attempts.append({"backend": "tetgen", "ok": False, "error": str(exc)})
        except (BackendError, TetMeshError, InputError) as exc:
            reason = f"tetgen failed: {str(exc)[:300]}"
            attempts.append({"backend": "tetgen", "ok": False, "error": str(exc)[:1000]})
    fopts = {k: v for k, v in options.items() if k not in _TETGEN_ONLY}
    mesh, extra = build_ftetwild(surfaces, domain, fopts, isolate, progress)
    attempts.append({"backend": "ftetwild", "ok": True})
    extra.update({"backend": "ftetwild", "backend_reason": reason + "; used ftetwild",
                  "attempts": attempts})
    return mesh, extra
