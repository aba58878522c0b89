"""``python -m uavlink``: the ``uavlink`` console script (:func:`uavlink.cli.main`)."""

from __future__ import annotations

import sys

from uavlink.cli import main

if __name__ == "__main__":
    sys.exit(main())
