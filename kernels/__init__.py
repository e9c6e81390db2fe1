"""Warp kernels of l2r-warp (fluid forces, joint locks, transitions) with thin launchers."""
