"""What the emulator's simulated person sees: the patient page's ``/ws/view`` stream.

A real patient on a real robot tracks the target *on the screen*, and sees there the box their
own terminal renders (``replicas[slot]``, docs/web.md). So an honest simulated person on an
emulated board watches the same stream: ~30 Hz ``frame`` messages carrying the server's
``game_t``, ``target_x`` and the replicas, which reach it after the terminal's state went to the
server and the server's frame came back, not the 1 kHz local replica the in-process simulation
hands its person.

Two layers:

* :class:`ScreenModel` (sans-IO): ``feed(t_s, message)`` with the board's true time of receipt;
  it publishes an immutable :class:`Seen` snapshot, which the board's person reads through
  :class:`ScreenTarget` (a :class:`devices.people.human.TargetLike`) and :meth:`Seen.box`.
  Between frames the screen's target and box are interpolated inside the frames received and
  extrapolated (linearly, at most :data:`EXTRAPOLATE_S`) past the newest, at the trial's game
  time mapped onto the board's clock. Between trials, before the first frame and when the page
  is gone, the person holds still (where the target last was; the box is the handle).
* :class:`ScreenWatcher`: a daemon thread with a blocking WebSocket client that feeds the model
  and reconnects with backoff. The board's 1 kHz loop never waits on it: the thread replaces the
  model's snapshot reference, which the loop only reads (one attribute load; no lock to wait on).
"""

from __future__ import annotations

import bisect
import json
import math
import sys
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final

#: Frames kept per trial (~1 s at 30 Hz): the person looks ``visual_delay_s`` (≤ 0.3 s) back.
HISTORY: Final = 32
#: Past the newest frame the screen's motion is extrapolated this long at most, then held: a
#: page whose stream stalls shows a frozen scene, not a target flying off.
EXTRAPOLATE_S: Final = 0.1
#: Reconnect backoff (s), as the reference agent's: 0.1 doubling to 2.
BACKOFF_S: Final = (0.1, 2.0)
PROTOCOL_VERSION: Final = 1


@dataclass(frozen=True, slots=True)
class Seen:
    """One snapshot of the screen. ``game_ts`` ascending; ``lag_s`` = board time − game time."""

    trial: int | None
    rest_m: float
    lag_s: float = 0.0
    game_ts: tuple[float, ...] = ()
    targets: tuple[float, ...] = ()
    boxes: tuple[float, ...] = ()

    def _at(self, values: tuple[float, ...], t_s: float) -> tuple[float, float]:
        """(position, velocity) of ``values`` at board time ``t_s``."""
        ts = self.game_ts
        n = len(ts)
        if n == 0:
            return self.rest_m, 0.0
        if n == 1:
            return values[0], 0.0
        g = t_s - self.lag_s
        i = bisect.bisect_right(ts, g)
        if i == 0:
            return values[0], 0.0  # before the first frame of the trial: as first shown
        if i >= n:
            v = (values[-1] - values[-2]) / (ts[-1] - ts[-2])
            ahead = g - ts[-1]
            if ahead > EXTRAPOLATE_S:
                return values[-1] + v * EXTRAPOLATE_S, 0.0  # a stalled stream: frozen
            return values[-1] + v * ahead, v
        a, b = ts[i - 1], ts[i]
        v = (values[i] - values[i - 1]) / (b - a)
        return values[i - 1] + v * (g - a), v

    def target(self, t_s: float) -> tuple[float, float]:
        """The target on screen at board time ``t_s`` (still at ``rest_m`` with no trial)."""
        if self.trial is None:
            return self.rest_m, 0.0
        return self._at(self.targets, t_s)

    def box(self, t_s: float) -> float | None:
        """The patient's own box on screen at board time ``t_s``; None with no trial (the person
        then sees the handle itself, as with no screen)."""
        if self.trial is None or not self.boxes:
            return None
        return self._at(self.boxes, t_s)[0]


def _number(x: object) -> float | None:
    if isinstance(x, bool) or not isinstance(x, int | float):
        return None
    f = float(x)
    return f if math.isfinite(f) else None


#: Frame latenesses kept for their quantiles: an hour of the page's 30-Hz frames.
MAX_LATES = 30 * 3600


class ScreenModel:
    """The patient page's state as the person holding board ``serial`` sees it. Sans-IO."""

    def __init__(self, rest_m: float = 0.0) -> None:
        #: The latest snapshot; replaced whole, never mutated (the board loop reads it).
        self.seen = Seen(trial=None, rest_m=rest_m)
        #: This page's slot, from the server's ``welcome`` (a patient token names one).
        self.slot: int | None = None
        #: Frames received, and those of them that showed a trial (for the operator's summary).
        self.frames = 0
        self.trial_frames = 0
        #: Over a trial's frames, how much later than the fastest frame of that trial each one
        #: arrived (s): what the page's stream added to the person's visual delay.
        self.late_sum_s = 0.0
        self.late_max_s = 0.0
        #: Each trial frame's lateness (s), for its quantiles (bounded: an hour of 30-Hz frames).
        self._lates: list[float] = []

    def feed(self, t_s: float, msg: Mapping[str, Any]) -> None:
        """A message from ``/ws/view`` received at board time ``t_s``."""
        kind = msg.get("type")
        if kind == "welcome":
            slot = msg.get("slot")
            self.slot = slot if isinstance(slot, int) and slot >= 0 else None
            return
        if kind != "frame":
            return  # events, pongs: nothing the person watches for
        self.frames += 1
        old = self.seen
        trial = msg.get("trial")
        game_t = _number(msg.get("game_t"))
        target = _number(msg.get("target_x"))
        if (
            not isinstance(trial, int)
            or isinstance(trial, bool)
            or game_t is None
            or target is None
        ):
            self.lost()  # between trials: the game is off the screen
            return
        self.trial_frames += 1
        box: float | None = None
        replicas = msg.get("replicas")
        if self.slot is not None and isinstance(replicas, list) and self.slot < len(replicas):
            box = _number(replicas[self.slot])
        if old.trial != trial:
            old = Seen(trial=trial, rest_m=old.rest_m, lag_s=t_s - game_t)
        elif old.game_ts and game_t <= old.game_ts[-1]:
            return  # a repeat or out of order: the screen already showed newer
        # The smallest lag is the frame that travelled fastest: the best clock estimate.
        lag = min(old.lag_s, t_s - game_t)
        late = t_s - game_t - lag
        self.late_sum_s += late
        self.late_max_s = max(self.late_max_s, late)
        if len(self._lates) < MAX_LATES:
            self._lates.append(late)
        boxes = old.boxes
        if box is None and boxes:
            box = boxes[-1]  # a frame without this slot's replica: the box stays where it was
        if box is None:
            boxes = ()  # no replica for this slot on the screen yet: the person sees the handle
        else:
            # As long as the times (a box first seen mid-trial stood there before, too).
            boxes = ((box,) * (len(old.game_ts) - len(boxes)) + (*boxes, box))[-HISTORY:]
        self.seen = Seen(
            trial=trial,
            rest_m=target,
            lag_s=lag,
            game_ts=(*old.game_ts, game_t)[-HISTORY:],
            targets=(*old.targets, target)[-HISTORY:],
            boxes=boxes,
        )

    @property
    def late_mean_s(self) -> float:
        """How much later than the fastest frame a trial's frame arrived, on average (s)."""
        return self.late_sum_s / self.trial_frames if self.trial_frames else 0.0

    def late_quantile_s(self, q: float) -> float:
        """The ``q`` quantile (0..1) of the trial frames' lateness (s); 0 before any frame."""
        if not self._lates:
            return 0.0
        ordered = sorted(self._lates)
        return ordered[min(len(ordered) - 1, int(q * len(ordered)))]

    def lost(self) -> None:
        """No trial on screen (or no screen): the person holds still where the target was."""
        if self.seen.trial is not None:
            self.seen = Seen(trial=None, rest_m=self.seen.rest_m)


class ScreenTarget:
    """The target as the person sees it, for :class:`devices.people.human.SimulatedHuman`."""

    __slots__ = ("_model",)

    def __init__(self, model: ScreenModel) -> None:
        self._model = model

    def position(self, t_s: float) -> float:
        return self._model.seen.target(t_s)[0]

    def velocity(self, t_s: float) -> float:
        return self._model.seen.target(t_s)[1]


class ScreenWatcher:
    """A thread that watches ``url`` (``ws://…/ws/view``) with a patient ``token`` and feeds
    ``model`` with the board's clock ``clock()``. :meth:`start`, then :meth:`stop`."""

    def __init__(
        self,
        url: str,
        token: str,
        model: ScreenModel,
        clock: Callable[[], float],
        say: Callable[[str], None] | None = None,
    ) -> None:
        self.url, self.token, self.model, self.clock = url, token, model, clock
        self._say = say or (lambda s: print(s, file=sys.stderr, flush=True))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="screen-watch", daemon=True)
        self._said: set[str] = set()

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _once(self, text: str) -> None:
        if text not in self._said:
            self._said.add(text)
            self._say(text)

    def _run(self) -> None:
        from websockets.exceptions import WebSocketException
        from websockets.sync.client import connect

        backoff = BACKOFF_S[0]
        while not self._stop.is_set():
            try:
                with connect(self.url, open_timeout=5.0, close_timeout=1.0) as ws:
                    hello = {"type": "hello", "protocol": PROTOCOL_VERSION, "token": self.token,
                             "client": "haptinet-emulator"}  # fmt: skip
                    ws.send(json.dumps(hello))
                    while not self._stop.is_set():
                        try:
                            raw = ws.recv(timeout=0.5)
                        except TimeoutError:
                            continue
                        msg = json.loads(raw)
                        if not isinstance(msg, dict):
                            continue
                        if msg.get("type") == "error":
                            self._once(
                                f"--watch: the server refused the patient page: "
                                f"{msg.get('code')}: {msg.get('message')}"
                            )
                            break
                        if msg.get("type") == "welcome":
                            self._once(f"--watch: watching slot {msg.get('slot')} on {self.url}")
                            backoff = BACKOFF_S[0]
                        self.model.feed(self.clock(), msg)
            except (OSError, WebSocketException, ValueError) as exc:
                self._once(
                    f"--watch: cannot watch {self.url} ({exc}); the person holds still, retrying"
                )
            self.model.lost()
            if self._stop.wait(backoff):
                return
            backoff = min(BACKOFF_S[1], backoff * 2.0)
