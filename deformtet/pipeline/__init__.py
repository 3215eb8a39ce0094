"""The animation pipeline: scene scripts, the frame loop, the inversion policy, the scene checks
(command line and pytest plugin) and the pyvista viewer."""
