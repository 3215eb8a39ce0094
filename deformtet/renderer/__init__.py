"""Images of a frame: the camera, the one render driver for every accelerator, shading and
colour maps."""
