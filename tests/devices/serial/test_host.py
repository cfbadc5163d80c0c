"""The sans-IO board session (:class:`devices.serial.host.BoardHost`) fed bytes in virtual time."""

from __future__ import annotations

from itertools import permutations

import pytest

from devices.serial import protocol as p
from devices.serial.firmware import Firmware
from devices.serial.host import BoardHost, Phase


def _answers_to_hello(violations: frozenset[str]) -> list[bytes]:
    """What a board with ``violations`` answers to this host's Hello, one frame per message."""
    fw = Firmware(violations=violations)
    return [m.encode() for m in fw.receive(p.Hello(p.PROTOCOL_VERSION), 0)]


@pytest.mark.parametrize("order", list(permutations(range(2))))
def test_a_board_of_another_version_is_refused_once_in_one_sentence_whatever_comes_first(
    order: tuple[int, ...],
) -> None:
    # The board answers Info (its version 2) and a NACK of our Hello (detail: 2). A loaded port
    # may lose or delay either; whichever the host reads first, the technician reads one
    # sentence, once, and the session never goes on to configure the board.
    frames = _answers_to_hello(frozenset({"wrong_protocol_version"}))
    assert len(frames) == 2
    host = BoardHost(port_name="/dev/ttyTEST")
    host.opened(0.0)
    assert p.Hello(p.PROTOCOL_VERSION).encode() in host.take_output()
    for k, i in enumerate(order):
        host.feed(0.001 * (k + 1), frames[i])
    events = host.take_events()
    assert events == [
        "the board on /dev/ttyTEST speaks device protocol version 2; this host speaks version "
        f"{p.PROTOCOL_VERSION}. Update the host or the board's firmware so that they agree; "
        "the motor was never enabled"
    ]
    assert host.phase is Phase.REFUSED and host.refusal == events[0]
    host.command(1.0)
    assert host.take_output() == b""  # refused: not a single force command goes out


def test_only_the_nack_of_another_version_refuses_too() -> None:
    # The Info lost on the way (a port opened mid-frame): the NACK alone is enough.
    _, nack = _answers_to_hello(frozenset({"wrong_protocol_version"}))
    host = BoardHost(port_name="/dev/ttyTEST")
    host.opened(0.0)
    host.feed(0.001, nack)
    assert host.phase is Phase.REFUSED
    assert host.take_events() == [host.refusal]
    assert "speaks device protocol version 2" in (host.refusal or "")
