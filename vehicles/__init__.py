"""Vehicle-side processes: the SITL vehicle (``uavlink vehicle``) and, later, the formation agent.

Processes here wire the pure core (:mod:`uavlink`) to I/O; they own no maths.
"""
