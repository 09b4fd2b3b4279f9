"""smasense: shape-memory-alloy wire actuators, modelled and self-sensed.

The package follows the chapters of the reference study (Mohan, IIT Guwahati):

- :mod:`smasense.parameters`  named, citable parameter presets (units in the keys)
- :mod:`smasense.material`    the 1-D constitutive models of Ch. 2 and Appendices A-C
- :mod:`smasense.reproduce`   the study's tables and figures, regenerated
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("smasense")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
