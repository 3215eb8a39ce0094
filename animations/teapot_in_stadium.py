"""The seed paper's "teapot in a stadium" (its Figure 8): a detailed model in a large, coarse
environment.

A detailed model (the 52k-triangle Armadillo, scaled to a 2-unit box) stands at the centre of a
stadium 100 units across built from a few hundred large triangles: a floor slab and a ring of
stands (a 24-sided annulus). Only the model deforms (a compact twist); the stadium stays fixed.
With a quality tetrahedralization, rays that pass far from the model should cost as few tets as
without it: traversal cost depends on local, not global, geometric complexity.

``model_scale`` (env DEFORMTET_MODEL_SCALE) sets the model's size for the two-size study.

    python animations/teapot_in_stadium.py [--frames N] [--size W] [--out DIR]
"""
import os

import numpy as np
import trimesh

import deformtet as dt
import fields


def stadium(radius=50.0, ring_width=12.0, ring_height=10.0, floor=1.0, sections=24):
    """Low-polygon stadium: a floor slab and an annular ring of stands (closed meshes)."""
    slab = trimesh.creation.box(extents=(2.6 * radius, floor, 2.6 * radius))
    slab.apply_translation((0.0, -floor / 2 - 1.0, 0.0))
    ring = trimesh.creation.annulus(r_min=radius, r_max=radius + ring_width, height=ring_height,
                                    sections=sections)
    ring.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)))
    ring.apply_translation((0.0, ring_height / 2 - 1.0, 0.0))
    return [slab, ring]


def model(scale=1.0):
    m = trimesh.load(dt.data_path("armadillo.off"), process=False)
    m.apply_translation(-m.bounds.mean(axis=0))
    m.apply_scale(2.0 * scale / m.extents.max())
    m.apply_translation((0.0, m.extents[1] / 2 - 1.0 + 1e-3, 0.0))
    return m


def scene(model_scale=None, with_model=True) -> dt.Scene:
    scale = float(model_scale or os.environ.get("DEFORMTET_MODEL_SCALE", 1.0))
    surfaces = ([model(scale)] if with_model else []) + stadium()
    twist = fields.Twist(axis=(0, 1, 0), center=(0.0, scale, 0.0), radius=1.6 * scale,
                         inner_radius=1.1 * scale, strength=1.0)
    return dt.Scene(
        name="teapot_in_stadium" if with_model else "stadium_only",
        surfaces=surfaces,
        field=twist.modulated(fields.TimeReversal(period=1.0)),
        camera=((0.0, 4.0 * scale, 9.0 * scale), (0.0, scale, 0.0)),
        light=(20.0, 40.0, 30.0),
        frames=24, t0=0.0, t1=1.0,
        width=384, height=384, fov_deg=50.0,
        padding=0.02,
        check_frames=2, check_size=32,
    )


if __name__ == "__main__":
    dt.run_script(scene)
