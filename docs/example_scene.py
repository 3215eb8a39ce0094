import fields

import deformtet as dt


def scene():
    return dt.Scene(
        name="example_twist",
        surfaces=["elephant.off"],                       # shipped mesh, path or trimesh.Trimesh
        field=fields.Twist(axis=(0, 1, 0), radius=0.8, strength=0.5).modulated(
            fields.TimeReversal(period=1.0)),            # twists, then untwists back at t = 1
        camera=((0.4, 0.3, 1.2), (0.0, 0.0, 0.0)),       # eye, target (or dt.Orbit(...))
        frames=24, width=256, height=256,
        build={"backend": "auto"},                       # options for dt.tetrahedralize
        reversible_tolerance=1e-4,                       # the surface must come back at t1
        check_frames=3, check_size=32,                   # the size the checks run at
    )


if __name__ == "__main__":
    dt.run_script(scene)
