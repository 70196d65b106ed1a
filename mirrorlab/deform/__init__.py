"""Deform stage: seeded manufacturing deformations (print, sanding, coat, form error; classes in cad/deformations/) and assembly errors."""

from .assembly import AssemblyErrors, AssemblyTolerance, PoseError
from .manufacturing import (CoatSpec, Deformation, DeformationSpec, FormSpec, GridSpec, PrintSpec, SandingSpec,
                            load_deformation_spec, manufacturing_class_path, manufacturing_classes, smoothed_sawtooth)

__all__ = ["AssemblyErrors", "AssemblyTolerance", "PoseError", "CoatSpec", "Deformation", "DeformationSpec", "FormSpec",
           "GridSpec", "load_deformation_spec", "manufacturing_class_path", "manufacturing_classes", "PrintSpec", "SandingSpec", "smoothed_sawtooth", "write_deformation_products"]


def __getattr__(name: str):  # keep matplotlib/OpenEXR out of a plain `import mirrorlab.deform`
    if name == "write_deformation_products":
        from .products import write_deformation_products

        return write_deformation_products
    raise AttributeError(name)
