"""The scene's one constrained tetrahedralization: surfaces in, a TetMesh out.

``surfaces`` loads and checks the input triangles, ``repair`` fixes what can be fixed,
``build`` runs a mesher (``backends``) on the surfaces plus the domain box and caches the
result, ``tetmesh`` holds the static topology over moving points, ``smoothing``,
``winding``, ``manifold`` and ``metrics`` support the build and report its quality.
"""
