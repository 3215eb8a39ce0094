"""The mesher backends: TetGen (exact), fTetWild (robust) and ``auto`` (the one, else the other).

Each ``build_*`` takes the repaired surfaces, the domain box and the build options and returns
``(TetMesh, stats extra)``; ``isolate`` runs the native mesher in a child process, where a crash
becomes a :class:`BackendCrash`.
"""
from .errors import BackendCrash, BackendError
from .tetgen import has_tetgen

__all__ = ["BackendCrash", "BackendError", "has_tetgen"]
