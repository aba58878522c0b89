"""`uavlink run`'s addresses for other hosts, on loopback (docs/multihost.md, "Every
address can be given"): the GCS bridge listens where `--gcs-listen` says, and what a GCS
receives comes from there."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from uavlink.process.ports import free_udp_base


@pytest.mark.slow
def test_the_runs_gcs_bridge_listens_where_it_is_told(tmp_path: Path) -> None:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(60.0)
    listen_port = free_udp_base([0])
    argv = [sys.executable, "-m", "uavlink", "run", "paper-fig3", "--duration", "2", "--quiet",
            "--log", str(tmp_path / "run.mcap"), "--gcs", f"udp:127.0.0.1:{gcs.getsockname()[1]}",
            "--gcs-listen", f"udp:127.0.0.1:{listen_port}"]  # fmt: skip
    run = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        _, source = gcs.recvfrom(4096)  # the first MAVLink frame the bridge passes on
        assert source == ("127.0.0.1", listen_port)
        output, _ = run.communicate(timeout=120)
        assert run.returncode == 0, output.decode(errors="replace")
    finally:
        if run.poll() is None:
            run.kill()
            run.wait(10)
        gcs.close()
