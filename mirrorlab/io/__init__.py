"""File formats: EXR height fields (and, later, images and datasets)."""
