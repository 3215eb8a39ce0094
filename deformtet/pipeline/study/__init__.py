"""The speed-accuracy trade-off study behind ``deformtet bench tradeoff``.

Each part is a module with ``run(level, out, progress=True) -> StudyResult``:

- :mod:`deformtet.pipeline.study.tetra`: tetrahedralization settings, walk precision, the weight heuristic;
- :mod:`deformtet.pipeline.study.local`: local versus global complexity (the seed paper's teapot in a
  stadium, its Figure 8, and replicated scenes);
- :mod:`deformtet.pipeline.study.integration`: time integration (RK4 step size, splitting; its plots
  and notes are drawn by :mod:`deformtet.pipeline.study.integration_report`);
- :mod:`deformtet.pipeline.study.extremes`: numerical stability at the extremes.

``level`` is ``"tiny"`` (seconds, for the test suite), ``"quick"`` (the whole study in under
10 minutes on 2 cores) or ``"full"`` (the committed tables in ``docs/tradeoff/``).
"""
from .common import LEVELS, StudyResult

__all__ = ["LEVELS", "StudyResult"]
