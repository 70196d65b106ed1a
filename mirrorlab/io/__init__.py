"""File formats: EXR height fields and layers, view images (PNG, EXR), PLY meshes."""
