"""The bottom layer: errors, cache, camera model, trajectories and geometry shared by every part."""
