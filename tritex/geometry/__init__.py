"""Meshes: the in-memory type, files in and out (read safely), clean-up, and the mesh stages."""
