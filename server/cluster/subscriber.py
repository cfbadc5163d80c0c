"""A node's subscription to the room directory's events: a background task that hands each event
to the node's dashboards and subscribes again whenever Redis drops it.

Pub/sub keeps nothing for a reader that was away, so the subscription says when it is live: while
it is not, events go by unheard, and whoever shows the room list must read it some other way
(the dashboards poll ``GET /api/rooms`` until the node tells them it is live again, then read the
list once). The subscription counts as lost, and is made again, on any error from Redis, on no
answer to a ping within :data:`SILENT_S` (a connection that died without a word, e.g. a network
cut, raises nothing by itself), and when the client library subscribed again behind our back
(it might have missed events in between).

Never raises out of its task: Redis being away is logged once per outage and retried with a
backoff (0.1 s doubling to 2 s), so the server goes on serving its own rooms.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable

from server.cluster.directory import RoomDirectory, honour_cancel
from server.dash_events import DashEvent, decode

log = logging.getLogger("haptinet.cluster")

#: While nothing arrives, the subscription pings this often...
PING_S = 1.0
#: ... and counts as lost after this long without a message or a pong.
SILENT_S = 3.0
RETRY_FIRST_S = 0.1
RETRY_MAX_S = 2.0


class SubscriptionLost(ConnectionError):
    """The subscription cannot be trusted any more (see the module docstring)."""


class EventSubscriber:
    """Hands every event on the directory's channel to ``deliver`` and every change of whether
    it is subscribed to ``on_live``; both are called on the event loop and must not block."""

    def __init__(
        self,
        directory: RoomDirectory,
        deliver: Callable[[DashEvent], None],
        on_live: Callable[[bool], None] = lambda live: None,
    ) -> None:
        self._directory = directory
        self._deliver = deliver
        self._on_live = on_live
        self._task: asyncio.Task[None] | None = None
        self.live = False
        #: How many times the subscription was made (1 at the first; tests read it).
        self.subscriptions = 0

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(
            self._run(), name="directory-events-subscriber"
        )

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        self._set_live(False)

    def _set_live(self, live: bool) -> None:
        if live != self.live:
            self.live = live
            self._on_live(live)

    async def _run(self) -> None:
        delay = RETRY_FIRST_S
        told = False  # an outage is logged once, not at every retry
        while True:
            honour_cancel()
            try:
                await self._listen()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # a Redis or socket error, or SubscriptionLost: retry
                if self.live:
                    delay, told = RETRY_FIRST_S, False  # it was up: a new outage
                if not told:
                    log.warning(
                        "cluster: the directory's event subscription is down (%s: %s); "
                        "subscribing again, the dashboards poll meanwhile",
                        type(exc).__name__,
                        exc,
                    )
                    told = True
            self._set_live(False)
            await asyncio.sleep(delay)
            delay = min(2 * delay, RETRY_MAX_S)

    async def _listen(self) -> None:
        pubsub = self._directory.pubsub()
        loop = asyncio.get_running_loop()
        try:
            await pubsub.subscribe(self._directory.events_channel)
            subscribed = False
            heard = pinged = loop.time()
            while True:
                honour_cancel()
                msg = await pubsub.get_message(timeout=PING_S)
                now = loop.time()
                if msg is None:
                    if now - heard > SILENT_S:
                        raise SubscriptionLost(f"no answer from Redis for {SILENT_S:g} s")
                    if now - heard >= PING_S and now - pinged >= PING_S:
                        await pubsub.ping()
                        pinged = now
                    continue
                heard = now
                kind = msg.get("type")
                if kind == "subscribe":
                    if subscribed:
                        raise SubscriptionLost("the client subscribed again after a lost link")
                    subscribed = True
                    self.subscriptions += 1
                    if self.subscriptions > 1:
                        log.warning("cluster: subscribed to the directory's events again")
                    self._set_live(True)
                elif kind == "message":
                    self._hand_on(msg.get("data"))
        finally:
            with contextlib.suppress(Exception):
                await pubsub.aclose()

    def _hand_on(self, raw: object) -> None:
        if not isinstance(raw, str | bytes):
            return
        try:
            event = decode(raw)
        except ValueError as exc:  # another writer on the channel: not for the browsers
            log.warning("cluster: ignored a malformed directory event (%s): %.200r", exc, raw)
            return
        try:
            self._deliver(event)
        except Exception:  # a bug downstream must not cost the subscription
            log.exception("cluster: handing on a directory event failed")


__all__ = ["EventSubscriber", "SubscriptionLost"]
