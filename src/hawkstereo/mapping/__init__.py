"""The map: multi-frame fusion of point clouds and what is found in it (method.md section 7)."""
