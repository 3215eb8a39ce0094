"""numba kernels of the accelerators (private: flat arrays in, flat arrays out)."""
