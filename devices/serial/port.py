"""The driver's serial port: opened and set up by pyserial, read and written without waiting.

pyserial opens the port (``O_NONBLOCK``), sets it raw at the baud rate and takes it exclusively;
the 1 kHz loop then reads and writes its file descriptor itself. pyserial's own ``read`` and
``write`` run a ``select`` round each call, made for blocking use; a non-blocking ``os.read``
returns what has arrived or nothing at once, which is all a deadline loop wants (the costs, and
why there is no reader thread: ``devices/serial/driver.py``).

A port that is gone (cable out: reads fail with EIO or read end-of-file) raises :class:`PortGone`.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import termios
import time
from typing import Final, Protocol

#: One read takes at most this much; a drain reads until nothing is left (or MAX_READS).
READ_CHUNK: Final = 4096
MAX_READS: Final = 16
#: How long a frame that went out in part may wait for the rest to fit (s).
PARTIAL_WRITE_PATIENCE_S: Final = 0.002
#: The frame delimiter of the device protocol (COBS: no frame holds a 0x00 byte).
DELIMITER: Final = b"\x00"
#: The system calls a write makes (module names, so a test can stand in for a busy link).
_os_write = os.write
_select = select.select


class PortGone(OSError):
    """The port is gone (unplugged) or cannot be opened."""


class Port(Protocol):
    def read(self) -> bytes:
        """Whatever has arrived (``b""``: nothing yet). Never waits; raises :class:`PortGone`."""

    def write(self, data: bytes) -> bool:
        """Send all of ``data`` or none of it (False: the port's buffer is full)."""

    def wait(self, timeout_s: float) -> None:
        """Block until bytes arrive or ``timeout_s`` passes (handshakes only, never in a tick)."""

    def close(self) -> None: ...


class SerialPort:
    """A real serial port (``/dev/ttyACM0``, a USB-serial bridge, an emulator's pty)."""

    def __init__(self, path: str, baud: int) -> None:
        # pyserial ships no type information.
        import serial  # type: ignore[import-untyped]

        try:
            self._ser = serial.Serial(path, baudrate=baud, timeout=0, write_timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise PortGone(f"cannot open {path}: {exc}") from None
        self.path = path
        self.fd: int = self._ser.fileno()
        #: The last write went out in part: end that frame before the next one.
        self._resync = False
        # pyserial leaves VMIN at 0 for timeout=0, where a read with nothing waiting returns
        # b"" as a hang-up does; with VMIN 1 and O_NONBLOCK "nothing yet" is EAGAIN, and b""
        # (or EIO) means the device is gone.
        attrs = termios.tcgetattr(self.fd)
        attrs[6][termios.VMIN] = 1
        attrs[6][termios.VTIME] = 0
        termios.tcsetattr(self.fd, termios.TCSANOW, attrs)

    def read(self) -> bytes:
        chunks: list[bytes] = []
        for _ in range(MAX_READS):
            try:
                data = os.read(self.fd, READ_CHUNK)
            except BlockingIOError:
                break
            except OSError as exc:
                raise PortGone(f"{self.path}: {os.strerror(exc.errno or errno.EIO)}") from None
            if not data:
                # Readable with nothing in it: the other end hung up (a pty's master closed).
                raise PortGone(f"{self.path}: the device hung up")
            chunks.append(data)
            if len(data) < READ_CHUNK:
                break
        return b"".join(chunks)

    def write(self, data: bytes) -> bool:
        if self._resync:
            # The last frame went out half: a lone delimiter ends it first, so the board's
            # decoder drops it (its CRC fails) and reads this one whole.
            data = DELIMITER + data
        try:
            n = _os_write(self.fd, data)
        except BlockingIOError:
            return False
        except OSError as exc:
            raise PortGone(f"{self.path}: {os.strerror(exc.errno or errno.EIO)}") from None
        rest = data[n:]
        # A partial frame would corrupt the next one too; what is left would go out late. It
        # cannot be taken back, so the rest goes out if the buffer frees up within a couple of
        # ms (a few bytes at most); a buffer still full after that is a busy link, not a lost
        # port: the frame is given up as dropped (and ended before the next, above).
        deadline = time.monotonic() + PARTIAL_WRITE_PATIENCE_S
        while rest:
            _select([], [self.fd], [], 0.001)
            try:
                rest = rest[_os_write(self.fd, rest) :]
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    self._resync = True
                    return False
            except OSError as exc:
                raise PortGone(f"{self.path}: {os.strerror(exc.errno or errno.EIO)}") from None
        self._resync = False
        return True

    def wait(self, timeout_s: float) -> None:
        select.select([self.fd], [], [], max(0.0, timeout_s))

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._ser.close()
