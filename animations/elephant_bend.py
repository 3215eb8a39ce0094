"""A vFTS06 bend tool on the Elephant: the trunk and head bend down and back up.

    python animations/elephant_bend.py [--frames N] [--size W] [--out DIR]
"""
import fields

import deformtet as dt


def scene() -> dt.Scene:
    bend = fields.Bend(axis=(1, 0, 0), direction=(0, 1, 0), center=(0.0, 0.0, 0.0),
                       radius=0.6, inner_radius=0.35, strength=0.8)
    return dt.Scene(
        name="elephant_bend",
        surfaces=["elephant.off"],
        field=bend.modulated(fields.Sine(period=1.0)),
        camera=dt.Orbit(target=(0.0, 0.0, 0.0), radius=1.4, height=0.3, start_deg=30.0,
                        degrees=60.0),
        frames=48, t0=0.0, t1=1.0,
        width=384, height=384, fov_deg=45.0,
        build={"backend": "ftetwild"},
        check_frames=3, check_size=40,
    )


if __name__ == "__main__":
    dt.run_script(scene)
