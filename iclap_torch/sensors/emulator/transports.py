"""Byte transports of the emulator: an in-process line (``wtsemu://NAME``), a pseudo terminal, TCP.

Each transport offers ``read(timeout) -> bytes | None`` (None: the line is
gone), ``write(data)`` and ``close()``. In-process lines live in a table
looked up by the pyserial URL handler (:mod:`.protocol_wtsemu`), which
:func:`register_url_handler` makes known to pyserial; the emulator calls it
when it starts such a line, so importing this package changes nothing.
"""

from __future__ import annotations

import itertools
import os
import select
import socket
import threading
import time

__all__ = [
    "lookup_link",
    "register_url_handler",
    "PipeTransport",
    "PtyTransport",
    "SocketTransport",
    "new_link",
    "drop_link",
]

URL_HANDLER_PACKAGE = __name__.rpartition(".")[0]  # iclap_torch.sensors.emulator (holds protocol_wtsemu)


def register_url_handler() -> None:
    """Make ``serial.serial_for_url('wtsemu://NAME')`` reach in-process emulators (idempotent)."""
    import serial

    if URL_HANDLER_PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(URL_HANDLER_PACKAGE)


class _Pipe:
    """A one-directional thread-safe byte pipe."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.cond = threading.Condition()
        self.closed = False

    def write(self, data: bytes) -> None:
        with self.cond:
            if self.closed:
                raise OSError("pipe closed")
            self.buf += data
            self.cond.notify_all()

    def read(self, size: int, timeout: float | None, *, at_least: int = 1) -> bytes:
        """Up to ``size`` bytes; waits for ``at_least`` bytes, closing or the timeout."""
        end = None if timeout is None else time.monotonic() + timeout
        with self.cond:
            while len(self.buf) < at_least and not self.closed:
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    break
                self.cond.wait(left)
            out = bytes(self.buf[:size])
            del self.buf[:size]
            return out

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify_all()


class _Link:
    """Both directions of an in-process line: ``to_host`` and ``to_device``."""

    def __init__(self) -> None:
        self.to_host = _Pipe()
        self.to_device = _Pipe()

    @property
    def closed(self) -> bool:
        return self.to_host.closed

    def close(self) -> None:
        self.to_host.close()
        self.to_device.close()


_LINKS: dict[str, _Link] = {}
_LINKS_LOCK = threading.Lock()
_NAMES = itertools.count()


def lookup_link(name: str) -> _Link:
    """The in-process line of a running emulator (used by the ``wtsemu://`` URL handler)."""
    with _LINKS_LOCK:
        link = _LINKS.get(name)
    if link is None:
        raise KeyError(name)
    return link


def new_link(name: str | None = None) -> tuple[str, _Link]:
    """Create and register an in-process line; returns (name, link). A taken name raises ValueError."""
    name = name or f"emu{next(_NAMES)}"
    link = _Link()
    with _LINKS_LOCK:
        if name in _LINKS:
            raise ValueError(f"name: an emulator line {name!r} already exists")
        _LINKS[name] = link
    return name, link


def drop_link(name: str) -> None:
    """Forget the in-process line ``name`` (no error if unknown)."""
    with _LINKS_LOCK:
        _LINKS.pop(name, None)


class PipeTransport:
    def __init__(self, link: _Link) -> None:
        self.link = link

    def read(self, timeout: float) -> bytes | None:
        if self.link.to_device.closed:
            return None
        return self.link.to_device.read(65536, timeout)

    def write(self, data: bytes) -> None:
        self.link.to_host.write(data)

    def close(self) -> None:
        self.link.close()


class PtyTransport:
    def __init__(self) -> None:
        import tty  # Unix only: imported when a pty is asked for, so the package imports anywhere

        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.closed = False
        self._lock = threading.Lock()

    def read(self, timeout: float) -> bytes | None:
        if self.closed:
            return None
        try:
            r, _, _ = select.select([self.master], [], [], max(0.0, timeout))
            if not r:
                return b""
            return os.read(self.master, 65536)
        except OSError:
            return None if self.closed else b""

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            if self.closed:
                raise OSError("pty closed")
            _, w, _ = select.select([], [self.master], [], 0.1)
            if not w:
                continue
            n = os.write(self.master, view)
            view = view[n:]

    def close(self) -> None:
        with self._lock:
            if self.closed:
                return
            self.closed = True
            for fd in (self.master, self.slave):
                try:
                    os.close(fd)
                except OSError:
                    pass


class SocketTransport:
    """A TCP server for pyserial's ``socket://HOST:PORT`` (one host at a time, reconnects allowed)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind((host, int(port)))
        self.srv.listen(1)
        self.address = self.srv.getsockname()
        self.conn: socket.socket | None = None
        self.closed = False

    def read(self, timeout: float) -> bytes | None:
        if self.closed:
            return None
        try:
            if self.conn is None:
                r, _, _ = select.select([self.srv], [], [], max(0.0, timeout))
                if r:
                    self.conn, _ = self.srv.accept()
                    self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return b""
            r, _, _ = select.select([self.conn], [], [], max(0.0, timeout))
            if not r:
                return b""
            data = self.conn.recv(65536)
            if not data:  # the host closed its end; wait for the next one
                self.conn.close()
                self.conn = None
            return data
        except OSError:
            return None if self.closed else b""

    def write(self, data: bytes) -> None:
        if self.closed:
            raise OSError("socket closed")
        if self.conn is not None:
            self.conn.sendall(data)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for sock in (self.conn, self.srv):
            if sock is not None:
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                sock.close()
