"""Where NMEA sentences go: UDP datagrams, the clients of a listening TCP socket, or a serial port (pyserial).

Writes never block the bridge for long and never raise: a client that goes away is dropped, a serial
write that times out is counted.
"""

from __future__ import annotations

import logging
import socket
import threading
from typing import Protocol

from app.bridge.args import NmeaDest

log = logging.getLogger("vnps.bridge")
SERIAL_WRITE_TIMEOUT_S = 0.2


class NmeaOutFailed(Exception):
    """An NMEA destination could not be opened (exit status 1)."""


class NmeaOut(Protocol):
    def send(self, lines: list[str]) -> None: ...

    def close(self) -> None: ...


class UdpOut:
    """One datagram per sentence to HOST:PORT."""

    def __init__(self, host: str, port: int) -> None:
        try:
            self.address = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0][4]
            self.sock = socket.socket(socket.AF_INET6 if ":" in str(self.address[0]) else socket.AF_INET,
                                      socket.SOCK_DGRAM)
        except OSError as exc:
            raise NmeaOutFailed(f"cannot open NMEA UDP output {host}:{port}: {exc}") from exc
        self.errors = 0

    def send(self, lines: list[str]) -> None:
        for line in lines:
            try:
                self.sock.sendto(line.encode("ascii"), self.address)
            except OSError:
                self.errors += 1

    def close(self) -> None:
        self.sock.close()


class TcpOut:
    """A listening socket on HOST:PORT; every connected client gets every sentence."""

    def __init__(self, host: str, port: int) -> None:
        try:
            self.server = socket.create_server((host, port), reuse_port=False)
        except OSError as exc:
            raise NmeaOutFailed(f"cannot listen for NMEA clients on {host}:{port}: {exc}") from exc
        self.server.settimeout(0.5)
        self.port = self.server.getsockname()[1]
        self.clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept, daemon=True, name="nmea-tcp")
        self._thread.start()

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                client, address = self.server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            client.settimeout(SERIAL_WRITE_TIMEOUT_S)
            log.info("NMEA client %s:%s connected", *address[:2])
            with self._lock:
                self.clients.append(client)

    def send(self, lines: list[str]) -> None:
        data = "".join(lines).encode("ascii")
        with self._lock:
            for client in list(self.clients):
                try:
                    client.sendall(data)
                except OSError:
                    self.clients.remove(client)
                    client.close()

    def close(self) -> None:
        self._stop.set()
        self.server.close()
        self._thread.join(2.0)
        with self._lock:
            for client in self.clients:
                client.close()
            self.clients.clear()


class SerialOut:
    """A serial port at a baud rate (8N1)."""

    def __init__(self, device: str, baud: int) -> None:
        import serial

        try:
            self.port = serial.Serial(device, baud, write_timeout=SERIAL_WRITE_TIMEOUT_S)
        except (serial.SerialException, ValueError) as exc:
            raise NmeaOutFailed(f"cannot open NMEA serial output {device} at {baud} baud: {exc}") from exc
        self.errors = 0

    def send(self, lines: list[str]) -> None:
        import serial

        try:
            self.port.write("".join(lines).encode("ascii"))
        except (serial.SerialException, OSError):
            self.errors += 1

    def close(self) -> None:
        self.port.close()


def open_nmea(dest: NmeaDest) -> NmeaOut:
    """The transport of an --nmea-out destination."""
    if dest.kind == "udp":
        return UdpOut(dest.host, dest.port)
    if dest.kind == "tcp":
        return TcpOut(dest.host, dest.port)
    return SerialOut(dest.device, dest.baud)
