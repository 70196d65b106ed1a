"""CAD stage: the mirror body as an exact B-rep, STEP/STL export.

Importing this package does not import cadquery (about 2 to 4 s); the
adapter module :mod:`mirrorlab.cad.solid` does, when a body is first built.
"""

from .export import DEFAULT_DENSITY_G_CM3, CadExport, export_design

__all__ = ["DEFAULT_DENSITY_G_CM3", "CadExport", "export_design"]
