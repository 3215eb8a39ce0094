"""The seed paper's "teapot in a stadium" (its Figure 8): a detailed model in a large, coarse
environment.

A detailed model (the 52k-triangle Armadillo, scaled to a 2-unit box) stands at the centre of a
stadium 100 units across: a floor slab and a ring of stands (a 24-sided annulus), merged into
one closed solid of 1,264 triangles so that TetGen meshes the scene exactly. The stands and the
outer floor are large triangles; the floor inside the stands is graded, in rings at halving
radii, from the stands' 50-unit triangles down to about 0.05 units under the model (see
:func:`stadium_solid` for why). Only the model deforms (a compact twist); the stadium stays fixed.
With a quality tetrahedralization, rays that pass far from the model should cost as few tets as
without it: traversal cost depends on local, not global, geometric complexity.

``model_scale`` (env DEFORMTET_MODEL_SCALE) sets the model's size for the two-size study.

The floor slab and the ring of :func:`stadium` overlap (the ring stands on the slab's top face),
which TetGen refuses as a self-intersection; :func:`stadium_solid` is the same floor and stands
merged into one closed surface, and :func:`surfaces` the input the local-complexity study
(``deformtet.pipeline.study.local``) tetrahedralizes with TetGen.

    python animations/teapot_in_stadium.py [--frames N] [--size W] [--out DIR]
"""
import os

import numpy as np
import trimesh

import deformtet as dt
import fields


#: Rings of floor vertices inside the stands, at halving radii (50 / 2 down to 50 / 1024: edges
#: of about 0.05 at the centre, three of the model's median edges at scale 1): see
#: :func:`stadium_solid`.
FLOOR_RINGS = 10


def stadium(radius=50.0, ring_width=12.0, ring_height=10.0, floor=1.0, sections=24):
    """Low-polygon stadium: a floor slab and an annular ring of stands (closed meshes)."""
    slab = trimesh.creation.box(extents=(2.6 * radius, floor, 2.6 * radius))
    slab.apply_translation((0.0, -floor / 2 - 1.0, 0.0))
    ring = trimesh.creation.annulus(r_min=radius, r_max=radius + ring_width, height=ring_height,
                                    sections=sections)
    ring.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)))
    ring.apply_translation((0.0, ring_height / 2 - 1.0, 0.0))
    return [slab, ring]


def stadium_solid(radius=50.0, ring_width=12.0, ring_height=10.0, floor=1.0, sections=24,
                  floor_rings=FLOOR_RINGS):
    """The floor slab and ring of stands of :func:`stadium` as ONE closed surface (their union).

    The ring's footprint is cut out of the slab's top face, so no two faces overlap and TetGen
    accepts the surface. The vertices are those of :func:`stadium` (ring vertices at multiples of
    ``360 / sections`` degrees) plus ``floor_rings`` rings on the floor inside the stands, at
    ``radius / 2, radius / 4, ...``, and one at the floor's centre; the slab's bottom is the
    mirror image of its top (the rings, the stands' two circles and a centre: the tets inside the
    thin slab then join nearby vertices, not a top ring to a bottom corner 90 units away), so
    ``floor_rings=0`` keeps the old top floor but not the old two-triangle bottom. ``sections``
    must be a multiple of 8 so that the slab's corners lie on the diagonals through ring vertices.

    Why the floor is graded (``FLOOR_RINGS``): the model stands just above the floor's centre,
    and TetGen (``-Y``) puts no Steiner point on a constrained face, so one floor triangle 50
    units long stays one tet face however small the model's triangles above it are. Tets then
    fan out from the model's feet across the whole floor (the flattest had a scaled Jacobian of
    3e-9), and rays crossing the stadium far from the model paid for them: several times the
    tets of the stadium alone, where the graded floor keeps them close to it (the trade-off
    study's ``local`` part, ``deformtet.pipeline.study.local``; ``docs/results.md``).

    Returns
    -------
    trimesh.Trimesh
        Closed, consistently oriented (outward normals).
    """
    if sections % 8 or sections < 8:
        raise ValueError(f"sections must be a positive multiple of 8, got {sections}")
    if int(floor_rings) != floor_rings or floor_rings < 0:
        raise ValueError(f"floor_rings must be a whole number >= 0, got {floor_rings}")
    floor_rings = int(floor_rings)
    half = 1.3 * radius
    r_out = radius + ring_width
    if r_out >= half:
        raise ValueError(f"the ring (outer radius {r_out}) must fit in the slab (half width "
                         f"{half})")
    y_top, y_bot, y_ring = -1.0, -1.0 - floor, ring_height - 1.0
    ang = 2.0 * np.pi * np.arange(sections) / sections
    circ = np.stack([np.cos(ang), np.zeros(sections), np.sin(ang)], axis=1)

    def ring(r, y):
        return circ * r + np.array([0.0, y, 0.0])

    corners = np.array([[half, 0, half], [-half, 0, half], [-half, 0, -half], [half, 0, -half]])
    blocks = [ring(radius, y_top), ring(radius, y_ring), ring(r_out, y_top), ring(r_out, y_ring),
              corners + [0, y_top, 0], corners + [0, y_bot, 0], np.array([[0.0, y_top, 0.0]])]
    radii = [radius * 0.5 ** (r + 1) for r in range(floor_rings)]
    blocks += [ring(r, y) for y in (y_top, y_bot) for r in radii]
    blocks += [ring(radius, y_bot), ring(r_out, y_bot), np.array([[0.0, y_bot, 0.0]])]
    first = np.cumsum([0] + [len(b) for b in blocks])

    def index(block):
        return lambda k: int(first[block] + k)

    I0, I1, O0, O1, ST, SB, C = (index(b) for b in range(7))
    nr = floor_rings
    top = [I0] + [index(7 + r) for r in range(nr)]  # the floor's rings, outermost first
    bottom = [index(7 + 2 * nr)] + [index(7 + nr + r) for r in range(nr)]  # their mirror images
    I0b, O0b, Cb = index(7 + 2 * nr), index(8 + 2 * nr), index(9 + 2 * nr)
    n = sections
    faces = []

    def quad(a, b, c, d):
        faces.extend([(a, b, c), (a, c, d)])

    for k in range(n):
        j = (k + 1) % n
        for rings, centre, up in ((top, C, True), (bottom, Cb, False)):  # floor inside the
            tris = [(inner(k), outer(j), outer(k)) for outer, inner in zip(rings[:-1], rings[1:])]
            tris += [(inner(k), inner(j), outer(j)) for outer, inner in zip(rings[:-1], rings[1:])]
            tris.append((centre(0), rings[-1](j), rings[-1](k)))  # ring: annuli, a centre fan
            faces.extend(tris if up else [(a, c, b) for a, b, c in tris])  # bottom faces down
        quad(I0b(k), O0b(k), O0b(j), I0b(j))              # the slab's bottom under the stands
        quad(I0(k), I0(j), I1(j), I1(k))                  # inner wall
        quad(I1(k), I1(j), O1(j), O1(k))                  # top of the stands
        quad(O0(j), O0(k), O1(k), O1(j))                  # outer wall
    q = n // 4                                            # ring vertices per slab side
    for c in range(4):                                    # floor between the ring and the edge
        a = n // 8 + c * q                                # ring vertex on corner c's diagonal
        c1 = (c + 1) % 4
        for S, O, up in ((ST, O0, True), (SB, O0b, False)):  # top, and its mirror below
            tris = [(S(c), O((a + i) % n), O((a + i + 1) % n)) for i in range(q // 2)]
            tris += [(S(c1), O((a + i) % n), O((a + i + 1) % n)) for i in range(q // 2, q)]
            tris.append((S(c), O((a + q // 2) % n), S(c1)))
            faces.extend(tris if up else [(x, z, y) for x, y, z in tris])
        quad(ST(c), ST(c1), SB(c1), SB(c))                # slab side
    mesh = trimesh.Trimesh(np.concatenate(blocks), np.asarray(faces), process=False)
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise RuntimeError("stadium_solid built an invalid surface")
    return mesh


def model(scale=1.0):
    return _place(trimesh.load(dt.data_path("armadillo.off"), process=False), scale)


def camera(scale=1.0):
    """(eye, target) of the scene: the model and much of the stadium behind it in view."""
    return (0.0, 4.0 * scale, 9.0 * scale), (0.0, scale, 0.0)


def surfaces(model_scale=1.0, with_model=True, model_mesh=None):
    """The study's input: the model (optional) and :func:`stadium_solid`.

    Parameters
    ----------
    model_scale : float
        Model size (its largest extent is ``2 * model_scale``), standing on the floor.
    with_model : bool
        False gives the stadium alone (the same triangles as with the model, minus the model).
    model_mesh : trimesh.Trimesh, optional
        Another model instead of the Armadillo, placed likewise.

    Returns
    -------
    list of trimesh.Trimesh
    """
    out = [stadium_solid()]
    if with_model:
        m = model(model_scale) if model_mesh is None else _place(model_mesh.copy(), model_scale)
        out.insert(0, m)
    return out


def _place(m, scale):
    """Centre m, scale its largest extent to 2 * scale, stand it 1e-3 above the floor."""
    m.apply_translation(-m.bounds.mean(axis=0))
    m.apply_scale(2.0 * scale / m.extents.max())
    m.apply_translation((0.0, m.extents[1] / 2 - 1.0 + 1e-3, 0.0))
    return m


def scene(model_scale=None, with_model=True) -> dt.Scene:
    scale = float(model_scale or os.environ.get("DEFORMTET_MODEL_SCALE", 1.0))
    # the stadium as one closed solid: TetGen refuses the slab-plus-ring version (the stands'
    # base overlaps the slab's top face), and fTetWild's envelope, relative to the whole
    # scene's diagonal, would smooth the model away
    surfs = surfaces(scale, with_model)
    # the blend from full twist to none spans 0.6 to 1.6 model units: with 1.1 to 1.6 the shell
    # was thinner than the stadium's coarse tets around the model and one of them inverted at
    # frame 2 of 24; with 0.6 the minimum volume ratio stays 0.53 over the 24 frames (0.44
    # before the floor was graded)
    twist = fields.Twist(axis=(0, 1, 0), center=(0.0, scale, 0.0), radius=1.6 * scale,
                         inner_radius=0.6 * scale, strength=1.0)
    return dt.Scene(
        name="teapot_in_stadium" if with_model else "stadium_only",
        surfaces=surfs,
        field=twist.modulated(fields.TimeReversal(period=1.0)),
        camera=camera(scale),
        light=(20.0, 40.0, 30.0),
        frames=24, t0=0.0, t1=1.0,
        width=384, height=384, fov_deg=50.0,
        padding=0.02,
        check_frames=2, check_size=32,
    )


if __name__ == "__main__":
    dt.run_script(scene)
