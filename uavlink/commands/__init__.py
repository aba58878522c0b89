"""Sub-commands of the ``uavlink`` CLI that are not processes of their own (run, report, ...)."""
