"""The LeVeque / Enright reversible deformation flow on the Knot.

The flow stretches the knot into thin swirls up to t = T/2 and brings every point back at t = T:
the rendered shape returns to its start, and the pytest plugin checks it does.

    python animations/knot_leveque.py [--frames N] [--size W] [--out DIR]
"""
import fields

import deformtet as dt


def scene() -> dt.Scene:
    flow = fields.LeVeque(center=(0.0, 0.0, 0.0), radius=1.4, period=2.0, strength=0.25)
    return dt.Scene(
        name="knot_leveque",
        surfaces=["knot.off"],
        field=flow,
        camera=((0.2, 0.6, 3.2), (0.0, 0.0, 0.0)),
        frames=40, t0=0.0, t1=2.0,
        width=384, height=384, fov_deg=45.0,
        reversible_tolerance=1e-6,
        build={"backend": "ftetwild"},
        check_frames=5, check_size=40,
    )


if __name__ == "__main__":
    dt.run_script(scene)
