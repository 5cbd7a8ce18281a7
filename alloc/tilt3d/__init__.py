"""The 3-D vehicles: rotor geometries, the paper's FL3 in 3-D (loop ``fl3d``), its compiled
run with an adaptive integrator (design section 10).

Importing this package registers the loop; :mod:`tiltalloc.alloc.loops` imports it.
"""

from .geometry import GRAVITY, Geometry, Rotor, geometry_from_section
from .loop import FL3D_SPEC

__all__ = ["FL3D_SPEC", "Geometry", "Rotor", "GRAVITY", "geometry_from_section"]
