"""The 1-D SMA constitutive models of Ch. 2 (modified Boyd-Lagoudas, original, Branco et al.).

- :class:`Material` -- a preset plus a variant; single material updates
- :func:`run_strain_path`, :func:`run_stress_path` -- uniaxial drivers
- :mod:`smasense.material.kernels` -- the compiled return mapping for other compiled loops
"""

from .constants import MODELS, MaterialConstants, derive_constants
from .drivers import MaterialPath, piecewise_path, run_strain_path, run_stress_path
from .model import Material

__all__ = [
    "MODELS",
    "Material",
    "MaterialConstants",
    "MaterialPath",
    "derive_constants",
    "piecewise_path",
    "run_strain_path",
    "run_stress_path",
]
