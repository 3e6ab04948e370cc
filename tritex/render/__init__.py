"""Cameras and images: ray-cast G-buffers, unlit albedo and shaded previews."""
