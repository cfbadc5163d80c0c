"""The server − local clock offset as the agent's loop applies it: jumped or slewed in.

The network process sends a better estimate after every good ping. A running trial's game time
(server time − ``t0``) must not jump with each one: while a trial is rendering, small
corrections are slewed in at ``slew_per_tick_s`` per tick (the loop's default: ≤ 10 µs per 1-ms
tick). The first estimate, any correction while no trial renders (the lobby, the countdown) and
a large one (more than ``jump_s``: a new server) are jumps.
"""

from __future__ import annotations


class LoopClock:
    __slots__ = ("applied_s", "jump_s", "known", "slew_per_tick_s", "target_s")

    def __init__(self, slew_per_tick_s: float, jump_s: float) -> None:
        self.slew_per_tick_s = slew_per_tick_s
        self.jump_s = jump_s
        #: The offset in use (server time = local + ``applied_s``).
        self.applied_s = 0.0
        #: The latest estimate, which ``applied_s`` moves toward.
        self.target_s = 0.0
        self.known = False

    def estimate(self, offset_s: float, rendering: bool) -> None:
        """A new estimate; ``rendering``: a trial is past game time 0 and not over."""
        if not self.known or not rendering or abs(offset_s - self.applied_s) > self.jump_s:
            self.applied_s = offset_s
        self.target_s = offset_s
        self.known = True

    def slew(self) -> None:
        """One tick's step of the applied offset toward the estimate (the loop calls it on
        ticks where the two differ)."""
        d = self.target_s - self.applied_s
        step = self.slew_per_tick_s
        self.applied_s += step if d > step else (-step if d < -step else d)
