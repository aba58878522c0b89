"""``uavlink.process.datagrams``: the UDP receive loop of the GCS bridge (and of agents)."""

from __future__ import annotations

import socket
import threading

from uavlink.process.datagrams import start_receiver


def _socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    return sock


def test_every_datagram_reaches_the_handler_until_stop() -> None:
    sock, sender = _socket(), _socket()
    got: list[tuple[bytes, tuple[str, int]]] = []
    arrived = threading.Event()

    def on_datagram(data: bytes, address: tuple[str, int]) -> None:
        got.append((data, address))
        if len(got) == 2:
            arrived.set()

    stop = threading.Event()
    thread = start_receiver(sock, on_datagram, stop, "test-receiver")
    try:
        for payload in (b"one", b"two"):
            sender.sendto(payload, sock.getsockname())
        assert arrived.wait(10.0)
        assert [data for data, _ in got] == [b"one", b"two"]
        assert got[0][1] == sender.getsockname()
        stop.set()
        thread.join(5.0)
        assert not thread.is_alive()  # within a timeout of the stop
    finally:
        stop.set()
        sock.close()
        sender.close()


def test_closing_the_socket_ends_the_loop() -> None:
    sock = _socket()
    thread = start_receiver(sock, lambda data, address: None, threading.Event(), "test-closed")
    sock.close()
    thread.join(5.0)
    assert not thread.is_alive()
