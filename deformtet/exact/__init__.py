"""Exact geometric predicates and the per-frame validity proof.

``predicates`` decides the orientation of four points exactly (a floating-point filter, then
expansion arithmetic); ``validate`` checks every tet of a frame with them.
"""
