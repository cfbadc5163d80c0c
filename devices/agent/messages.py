"""The vocabulary between the agent's two processes: small tuples over a multiprocessing Pipe.

A tuple's first item is its tag; the rest are positional, in the order below. Tuples of str,
int, float and bool pickle in ~1 µs and a send + receive costs ~5 µs, so even 200 partner
packets a second are noise next to the 1 kHz loop. Times are seconds; ``local`` means this
machine's ``time.monotonic()`` (one clock for both processes), ``server`` the server clock.

Network process → loop process:

=========  =========================================================================================
tag        fields
=========  =========================================================================================
hb         (none) — heartbeat, at least every 50 ms; any message counts as one
welcome    room str, slot int, users int
offset     offset_s float — server clock − local clock (coarse from the welcome, then ping/pong)
link       ok bool — the server connection went down (False) or a new one was welcomed (True)
start      the fields of ``game.protocol.Start`` in order: trial, t0, seconds, condition, users,
           slot, resistance_n, predictor, trajectory, trajectory_seed, x0
partner    slot, seq, t (server), x, v, bx, bv, f, flags — a ``game.protocol.Partner`` without ts
end        trial int, reason str
stop       reason str — motors off now
quit       (none) — motors off, save the logs, send ``summary``, exit 0
=========  =========================================================================================

Loop process → network process:

=========  =========================================================================================
ready      pid int — the loop is ticking
state      seq, t (server), x, v, bx, bv, f, flags — the network process renumbers seq per link
stopped    t float — server time the motors went off
report     loop_p50_ms, loop_p99_ms, loop_max_ms, late_ticks, link_delay_ms, flags, enabled — the
           network process adds rtt_ms
ended      trial int, reason str — a trial ended locally (its log is being written)
summary    p50_ms, p99_ms, max_ms, ticks, late_ticks, overruns, skipped_ticks, realtime str — the
           whole run; realtime: the grant, e.g. "real-time: SCHED_FIFO 80, memory locked, cpu 1"
status     text str, warning bool — a line for the operator (the loop never writes to stderr
           itself: a stalled terminal would block the 1 kHz loop on a print)
=========  =========================================================================================
"""

from __future__ import annotations

from typing import Any, Final

#: A message on the pipe (see the tables above).
Msg = tuple[Any, ...]

HB: Final = "hb"
WELCOME: Final = "welcome"
OFFSET: Final = "offset"
LINK: Final = "link"
START: Final = "start"
PARTNER: Final = "partner"
END: Final = "end"
STOP: Final = "stop"
QUIT: Final = "quit"

READY: Final = "ready"
STATE: Final = "state"
STOPPED: Final = "stopped"
REPORT: Final = "report"
ENDED: Final = "ended"
SUMMARY: Final = "summary"
STATUS: Final = "status"
