"""The pure core: the paper's maths over plain numbers, with no I/O, threads or clocks.

Airframes, the atmosphere and point-mass model (Eqs. 1–6), the inversion (Eqs. 8–10),
frames, the formation control law (Eqs. 11–23), topologies, delay profiles and the
flat-earth conversion. Every process and both engines call these functions; nothing here
imports a socket, a clock, Zenoh, MCAP or pymavlink (tests/unit/test_import_graph.py).
"""
