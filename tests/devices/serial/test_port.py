"""The serial port's writes when the link is busy: a frame goes out whole, or is dropped and
ended, and a full buffer is never taken for a lost port."""

from __future__ import annotations

import pytest

from devices.serial import port as port_mod
from devices.serial.port import DELIMITER, SerialPort


class _Fd:
    """A port's descriptor that takes ``room`` bytes, then is full until ``free()``."""

    def __init__(self, room: int) -> None:
        self.room = room
        self.sent = bytearray()

    def write(self, fd: int, data: bytes) -> int:
        if self.room <= 0:
            raise BlockingIOError(11, "Resource temporarily unavailable")
        n = min(self.room, len(data))
        self.room -= n
        self.sent += data[:n]
        return n


def _port(monkeypatch: pytest.MonkeyPatch, fd: _Fd) -> SerialPort:
    monkeypatch.setattr(port_mod, "_os_write", fd.write)
    monkeypatch.setattr(port_mod, "_select", lambda *a: ([], [], []))
    port = object.__new__(SerialPort)  # no device behind it: only the write path is tested
    port.path, port.fd, port._resync = "/dev/ttyTEST", 99, False
    return port


def test_a_frame_that_went_out_in_part_is_dropped_and_ended_not_a_lost_port(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    fd = _Fd(room=5)
    port = _port(monkeypatch, fd)
    first, second = b"\x05abcd\x02\x01xyz\x00", b"\x03pq\x00"
    # 5 bytes fit, the rest never does within the patience: dropped, no PortGone.
    assert port.write(first) is False
    assert bytes(fd.sent) == first[:5]
    # The buffer frees up: the next frame goes out behind a lone delimiter that ends the half
    # frame (the board's decoder drops it on its CRC), then whole.
    fd.room = 100
    assert port.write(second) is True
    assert bytes(fd.sent) == first[:5] + DELIMITER + second
    # Once a frame went out whole, no more delimiters are added.
    assert port.write(second) is True
    assert bytes(fd.sent).endswith(DELIMITER + second + second)


def test_a_full_buffer_sends_nothing_and_says_so(monkeypatch: pytest.MonkeyPatch) -> None:
    fd = _Fd(room=0)
    port = _port(monkeypatch, fd)
    assert port.write(b"\x03pq\x00") is False
    assert fd.sent == b"" and not port._resync  # nothing half-sent: nothing to end
