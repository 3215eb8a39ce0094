"""The seed paper's Figure 10 experiment: a deforming Armadillo, 100 frames.

A vFTS06 twist about the vertical axis, modulated by cos(pi t / T) so the model twists to its
largest deformation at mid-animation and untwists back to its rest pose at the end (a large
global but small local deformation: each tet only shears slightly).

    python animations/armadillo_twist.py [--frames N] [--size W] [--out DIR]
"""
import fields

import deformtet as dt

CENTER = (0.0, 21.5, 0.0)   # the Armadillo's bounding-box centre (y up)


def scene() -> dt.Scene:
    twist = fields.Twist(axis=(0, 1, 0), center=CENTER, radius=300.0, inner_radius=200.0,
                         strength=1.0)
    return dt.Scene(
        name="armadillo_twist",
        surfaces=["armadillo.off"],
        field=twist.modulated(fields.TimeReversal(period=1.0)),
        camera=((0.0, 40.0, 230.0), CENTER),
        light=(150.0, 250.0, 300.0),
        frames=100, t0=0.0, t1=1.0,
        width=512, height=512, fov_deg=45.0,
        # TetGen's radius-edge bound 4.0 with no dihedral bound instead of the default 6.0 / 8
        # degrees: the twist strains each tet only slightly, so this coarser mesh (fewer tets,
        # fewer tets per ray) stays valid over the 100 frames, while the other shipped
        # deformations invert tets of a 4.0 / 0 mesh; the default box_cell (1/8), since coarser
        # box cells lowered the minimum volume ratio too far (docs/tuning.md, docs/perf-log.md)
        build={"backend": "auto", "minratio": 4.0, "mindihedral": 0.0},
        reversible_tolerance=1e-6,
        check_frames=3, check_size=40,
    )


if __name__ == "__main__":
    dt.run_script(scene)
