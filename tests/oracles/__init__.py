"""Independent numpy versions of the core's maths, vectorised over vehicles: test oracles.

The production maths is scalar, one vehicle at a time (``uavlink/core/model.py``,
``inversion.py``, ``frames.py``, ``law.py``). These modules compute the same equations a
different way (arrays of ``(N, …)`` vehicles, numpy's own sums, norms and powers) so that
the tests can compare the two within a tolerance, and check the physics of the equations
themselves against independent computations (``tests/unit/test_dynamics.py``,
``tests/unit/test_inversion.py``, ``tests/unit/test_control.py``). Nothing in ``uavlink/`` imports
them.
"""
