"""Perception: RGB-D frame -> the object's partial cloud, normals, principal axis, coarse regions."""
