"""Ray-tracing accelerators behind one interface (``base.Accelerator``).

``tetwalk`` is the method (walking the tets of the constrained tetrahedralization), ``kdtree``
the seed paper's baseline (a SAH kd-tree rebuilt per frame), ``embree`` the industry anchor.
Their numba kernels are private, in ``_kernels``.
"""
