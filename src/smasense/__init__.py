"""smasense: shape-memory-alloy wire actuators, modelled and self-sensed.

The package follows the chapters of the reference study (Mohan, IIT Guwahati):

- :mod:`smasense.parameters`   named, citable parameter presets (units in the keys)
- :mod:`smasense.material`     the 1-D constitutive models of Ch. 2 and Appendices A-C
- :mod:`smasense.thermal`      convection and resistivity of a thin wire (Chs 3-4)
- :mod:`smasense.systems`      actuators (the V-wire, Chs 3-4; the manipulator, Ch. 5) on one
  compiled time step, and the registry of systems
- :mod:`smasense.sensors`      the rig's measurement chain that every system shares
- :mod:`smasense.experiments`  the virtual rig: protocols, scenarios, the forced-cooling
  matrix, run files and users' own data
- :mod:`smasense.estimators`   EKF, UKF, particle filters, the LSTM (Chs 3-4, 6), and the
  registry of estimators
- :mod:`smasense.reproduce`    the study's tables and figures, regenerated
- :mod:`smasense.schema`, :mod:`smasense.fileio`, :mod:`smasense.limits`  what every input
  and output passes (docs/decisions.md D19-D24)
- :mod:`smasense.cli`          the ``smasense`` command
"""

from importlib.metadata import PackageNotFoundError, version

from smasense import kernel_cache

# before any kernel is defined: numba's cache folder named by the kernels' sources (D51)
kernel_cache.configure()

try:
    __version__ = version("smasense")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
