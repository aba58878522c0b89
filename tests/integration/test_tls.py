"""The router configs docs/security.md gives, run as written: mutual TLS (certificates made
here with the `cryptography` package) and routers of other hosts joining with credentials.

Each test flies a short `paper-fig3` swarm whose router takes the example as its
`--zenoh-config` (`SwarmOptions.zenoh_config`), and connects outside sessions from the
run's tick hook; the run must still be clean and log what a plain run logs.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from tests.log_helpers import state_control_payloads
from uavlink.bus.session import ZenohOptions, zenoh_config
from uavlink.bus.trust import Credentials
from uavlink.engines.swarm import SwarmHandles, SwarmOptions, SwarmResult, run_swarm
from uavlink.process.ports import free_tcp_port
from uavlink.scenario import load_scenario

pytestmark = pytest.mark.slow

SECURITY_MD = Path(__file__).resolve().parents[2] / "docs" / "security.md"
DURATION_S = 2.0


def example(name: str) -> str:
    """The JSON5 between ``<!-- example: NAME -->`` and ``<!-- end example -->``."""
    found = re.search(
        rf"<!-- example: {re.escape(name)} -->\n```json5\n(.*?)```\n<!-- end example -->",
        SECURITY_MD.read_text(),
        re.S,
    )
    assert found, f"docs/security.md has no example {name}"
    return found[1]


# -- certificates -----------------------------------------------------------------------


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )


def make_certs(folder: Path, ca_name: str, leaves: tuple[str, ...]) -> None:
    """``ca.pem`` and, per leaf, ``LEAF.pem`` and ``LEAF-key.pem``, for 127.0.0.1."""
    folder.mkdir(parents=True)
    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())

    def build(subject: str, public: Any, ca: bool) -> x509.CertificateBuilder:
        return (
            x509.CertificateBuilder()
            .subject_name(_name(subject))
            .issuer_name(_name(ca_name))
            .public_key(public)
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
        )

    ca = build(ca_name, ca_key.public_key(), ca=True).sign(ca_key, hashes.SHA256())
    (folder / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    for leaf in leaves:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            build(leaf, key.public_key(), ca=False)
            .add_extension(
                x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                critical=False,
            )
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .sign(ca_key, hashes.SHA256())
        )
        (folder / f"{leaf}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_key(folder / f"{leaf}-key.pem", key)


def _fly(path: Path, options: SwarmOptions, hook: Any = None) -> SwarmResult:
    sc = load_scenario("paper-fig3").replace(duration_s=DURATION_S)
    result = run_swarm(sc, path, options, hook=hook)
    assert result.clean, (result.lost, result.failure, result.failed, result.tails)
    return result


class Watcher:
    """An outside session that counts the swarm's states it receives. ``retry_s``: keep
    trying to connect that long (a router that is still starting)."""

    def __init__(self, options: ZenohOptions, retry_s: float = 0.0) -> None:
        self.states = 0
        self.error: str | None = None
        self.session: Any = None
        self.swarm = options.swarm
        deadline = time.monotonic() + retry_s
        while self.session is None:
            try:
                self.session = zenoh.open(zenoh_config(options))
            except zenoh.ZError as exc:
                self.error = str(exc)
                if time.monotonic() > deadline:
                    return
                time.sleep(0.2)
        self.error = None
        self.session.declare_subscriber(f"uavlink/{options.swarm}/vehicle/*/state", self._on_state)

    def sees_recorder(self) -> bool:
        """Does the swarm's recorder token reach this session (its router has joined)?"""
        replies = self.session.liveliness().get(
            f"uavlink/{self.swarm}/alive/recorder/0", timeout=1.0
        )
        return any(reply.ok is not None for reply in replies)

    def _on_state(self, sample: Any) -> None:
        self.states += 1

    def close(self) -> None:
        if self.session is not None:
            self.session.close()


@pytest.fixture(scope="module")
def plain(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("plain") / "plain.mcap"
    _fly(path, SwarmOptions(scenario_ref="paper-fig3"))
    return path


def test_mutual_tls_admits_only_certificates_of_the_ca(tmp_path: Path, plain: Path) -> None:
    make_certs(tmp_path / "certs", "uavlink test CA", ("router", "client"))
    make_certs(tmp_path / "other", "another CA", ("client",))
    router = tmp_path / "router-tls.json5"
    router.write_text(example("router-tls.json5").replace('"certs/', f'"{tmp_path}/certs/'))
    client = tmp_path / "client-tls.json5"
    client.write_text(example("client-tls.json5").replace('"certs/', f'"{tmp_path}/certs/'))
    no_cert = tmp_path / "no-cert.json5"
    no_cert.write_text(
        json.dumps(
            {"transport": {"link": {"tls": {"root_ca_certificate": f"{tmp_path}/certs/ca.pem"}}}}
        )
    )
    foreign = tmp_path / "foreign.json5"
    foreign.write_text(
        example("client-tls.json5")
        .replace('"certs/client', f'"{tmp_path}/other/client')
        .replace('"certs/', f'"{tmp_path}/certs/')
    )
    tls = f"tls/127.0.0.1:{free_tcp_port()}"
    watchers: dict[str, Watcher] = {}

    def hook(tick: int, h: SwarmHandles) -> None:
        if tick != 0:
            return
        guest = h.access.credentials["guest"]
        for name, config in (
            ("ca", client),
            ("no client certificate", no_cert),
            ("another CA", foreign),
        ):
            options = ZenohOptions(
                swarm=h.swarm, connect=(tls,), config_file=str(config), credentials=guest
            )
            watchers[name] = Watcher(options)

    options = SwarmOptions(scenario_ref="paper-fig3", zenoh_listen=(tls,), zenoh_config=str(router))
    try:
        _fly(tmp_path / "tls.mcap", options, hook)
    finally:
        for watcher in watchers.values():
            watcher.close()
    assert watchers["ca"].error is None and watchers["ca"].states > 30
    for name in ("no client certificate", "another CA"):
        assert watchers[name].error is not None, name
    assert state_control_payloads(tmp_path / "tls.mcap") == state_control_payloads(plain)


def _router(config: Path, listen: str, connect: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "uavlink", "router", "--zenoh-config", str(config),
         "--zenoh-listen", listen, "--zenoh-connect", connect],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True,
    )  # fmt: skip


def test_other_hosts_routers_join_with_their_credentials_only(tmp_path: Path, plain: Path) -> None:
    """The run's router takes the auth example (host A); host B's router joins it as
    ``host-b`` and relays the swarm to its own client; a router that joins as ``host-b``
    with a wrong password relays nothing."""
    (tmp_path / "hosts-a.txt").write_text("host-b:CHANGE-ME-host-b\n")
    host_a = tmp_path / "router-auth.json5"
    host_a.write_text(
        example("router-auth.json5").replace('"hosts-a.txt"', f'"{tmp_path}/hosts-a.txt"')
    )
    viewer = Credentials("viewer", "viewer-password")
    (tmp_path / "hosts-b.txt").write_text(
        f"host-a:CHANGE-ME-host-a\n{viewer.user}:{viewer.password}\n"
    )
    configs: dict[str, Path] = {}
    for name, password in (("b", "CHANGE-ME-host-b"), ("impostor", "not-the-password")):
        configs[name] = tmp_path / f"router-{name}.json5"
        configs[name].write_text(
            json.dumps({"transport": {"auth": {"usrpwd": {
                "user": "host-b", "password": password, "dictionary_file": str(tmp_path / "hosts-b.txt"),
            }}}})
        )  # fmt: skip
    listens = {name: f"tcp/127.0.0.1:{free_tcp_port()}" for name in configs}
    watchers: dict[str, Watcher] = {}
    joined: dict[str, bool] = {}
    started: list[subprocess.Popen[bytes]] = []

    def hook(tick: int, h: SwarmHandles) -> None:
        if tick == -1:
            for name, config in configs.items():
                started.append(_router(config, listens[name], h.zenoh_endpoint))
        if tick == 0:  # the clock waits while its hook runs: however long joining takes
            for name, listen in listens.items():
                options = ZenohOptions(swarm=h.swarm, connect=(listen,), credentials=viewer)
                watchers[name] = Watcher(options, retry_s=60.0)
            deadline = time.monotonic() + 60.0
            while not watchers["b"].sees_recorder() and time.monotonic() < deadline:
                time.sleep(0.2)
            joined["b"] = watchers["b"].sees_recorder()
            joined["impostor"] = watchers["impostor"].sees_recorder()

    try:
        _fly(
            tmp_path / "hosts.mcap",
            SwarmOptions(scenario_ref="paper-fig3", zenoh_config=str(host_a)),
            hook,
        )
    finally:
        for watcher in watchers.values():
            watcher.close()
        for proc in started:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=20)
    assert joined == {"b": True, "impostor": False}
    assert watchers["b"].error is None and watchers["b"].states > 30
    assert watchers["impostor"].error is None  # its own router took the viewer …
    assert watchers["impostor"].states == 0  # … but could not join the swarm's
    assert state_control_payloads(tmp_path / "hosts.mcap") == state_control_payloads(plain)
