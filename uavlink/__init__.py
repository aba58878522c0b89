"""uavlink: a MAVLink/SITL-style flight stack bridge for multi-UAV formation reconfiguration.

The pure core (no I/O) lives in :mod:`uavlink.core.model`, :mod:`uavlink.core.inversion`,
:mod:`uavlink.core.frames`, :mod:`uavlink.core.law`, :mod:`uavlink.core.topology`,
:mod:`uavlink.core.delay` and :mod:`uavlink.scenario`; engines and edges build on it.
Importing the package has no side effects.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
