"""pyserial URL handler ``wtsemu://NAME``: an in-process line to a running WTSEmulator.

pyserial finds it because ``WTSEmulator.start_url`` (through
:func:`~.transports.register_url_handler`) appends :mod:`iclap_torch.sensors.emulator`
to ``serial.protocol_handler_packages`` (handler modules are named
``protocol_<scheme>``). The emulator must be started with
``WTSEmulator.start_url(NAME)`` in the same process first.
"""

from __future__ import annotations

import urllib.parse

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from .transports import lookup_link


class Serial(SerialBase):
    """Serial port on an in-process emulator line (all line settings are ignored)."""

    is_open: bool  # set by SerialBase.__init__

    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        parts = urllib.parse.urlsplit(self.port)
        if parts.scheme != "wtsemu" or not parts.netloc:
            raise SerialException(f"expected a URL 'wtsemu://NAME', got {self.port!r}")
        try:
            self._link = lookup_link(parts.netloc)
        except KeyError:
            raise SerialException(f"no running WTSEmulator line named {parts.netloc!r}") from None
        if self._link.closed:
            raise SerialException(f"the emulator line {parts.netloc!r} is closed (disconnected)")
        self.is_open = True

    def close(self) -> None:
        self.is_open = False
        super().close()

    def _reconfigure_port(self) -> None:
        pass

    def _check(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()

    @property
    def in_waiting(self) -> int:
        self._check()
        if self._link.closed and not self._link.to_host.buf:
            raise SerialException("device disconnected (emulator line closed)")
        return len(self._link.to_host.buf)

    def read(self, size: int = 1) -> bytes:
        self._check()
        pipe = self._link.to_host
        if pipe.closed and not pipe.buf:
            raise SerialException("device disconnected (emulator line closed)")
        timeout = self._timeout
        if timeout == 0:
            return pipe.read(size, 0.0, at_least=0)
        return pipe.read(size, timeout, at_least=size)

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self._check()
        try:
            self._link.to_device.write(bytes(data))
        except OSError as exc:
            raise SerialException(f"device disconnected ({exc})") from exc
        return len(data)

    def flush(self) -> None:
        self._check()

    def reset_input_buffer(self) -> None:
        self._check()
        with self._link.to_host.cond:
            self._link.to_host.buf.clear()

    def reset_output_buffer(self) -> None:
        self._check()

    def _update_break_state(self) -> None:
        pass

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True
