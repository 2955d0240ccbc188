"""Camera poses and 3D/4D reconstruction from predicted point maps (tracks, optimisation, exports)."""
