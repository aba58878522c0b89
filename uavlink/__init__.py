"""uavlink: a MAVLink/SITL-style flight stack bridge for multi-UAV formation reconfiguration.

The pure core (no I/O) lives in :mod:`uavlink.dynamics`, :mod:`uavlink.inversion`,
:mod:`uavlink.frames`, :mod:`uavlink.control`, :mod:`uavlink.topology`,
:mod:`uavlink.delay` and :mod:`uavlink.scenario`; engines and edges build on it.
Importing the package has no side effects.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
