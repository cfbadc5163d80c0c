"""What one device agent is told to do: :class:`AgentConfig`, and the server URL it dials."""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Final
from urllib.parse import urlsplit, urlunsplit

from devices.agent.device_spec import DeviceSpec
from devices.agent.realtime import REALTIME_MODES

DEFAULT_SERVER: Final = "ws://127.0.0.1:8080"
#: How long an agent keeps trying to reach a server it has lost (or never reached) before it
#: gives up (exit 4): long enough for a server restart or a cluster's failover (seconds) and an
#: upgrade (minutes), bounded so a terminal whose server is gone for good says so.
GIVE_UP_AFTER_S: Final = 600.0
TERMINAL_PATH: Final = "/ws/terminal"


def agent_version() -> str:
    try:
        return metadata.version("haptinet")
    except metadata.PackageNotFoundError:  # pragma: no cover - running from a bare checkout
        return "0"


def terminal_url(server: str) -> str:
    """The terminal endpoint of ``server``: ``ws://host:port`` gets ``/ws/terminal``.

    >>> terminal_url("ws://127.0.0.1:8080")
    'ws://127.0.0.1:8080/ws/terminal'
    >>> terminal_url("127.0.0.1:9000"), terminal_url("https://clinic.example/ws/terminal")
    ('ws://127.0.0.1:9000/ws/terminal', 'wss://clinic.example/ws/terminal')
    """
    text = server.strip()
    if "://" not in text:
        text = "ws://" + text
    parts = urlsplit(text)
    scheme = {"http": "ws", "https": "wss"}.get(parts.scheme.lower(), parts.scheme.lower())
    if scheme not in ("ws", "wss"):
        raise ValueError(f"server URL must be ws:// or wss://, got {server!r}")
    if not parts.hostname:
        raise ValueError(f"server URL has no host: {server!r}")
    try:
        parts.port  # noqa: B018 - a bad port raises here, not at the first connect
    except ValueError:
        raise ValueError(f"server URL has a bad port: {server!r}") from None
    path = parts.path if parts.path not in ("", "/") else TERMINAL_PATH
    return urlunsplit((scheme, parts.netloc, path, parts.query, ""))


@dataclass(frozen=True)
class AgentConfig:
    token: str
    server: str = DEFAULT_SERVER
    device: DeviceSpec = field(default_factory=DeviceSpec)
    #: Busy-spin before each 1-ms deadline, µs. 0 for simulated agents (they share cores);
    #: ~500 for a real robot on a PC of its own.
    spin_us: float = 0.0
    #: Where the 1 kHz trial logs go (``None``: not written).
    log_dir: Path | None = None
    #: Exit 0 once this many trials have ended (tests, demos); ``None``: run until told to stop.
    exit_after_trials: int | None = None
    quiet: bool = False
    #: ``auto``: the loop asks for SCHED_FIFO and locked memory; ``off``: it asks for nothing
    #: (shared machines, tests). A real robot is refused without them unless allowed below.
    realtime: str = "auto"
    #: Pin the loop process to this core; ``None``: only a real robot on a ≥ 2-core PC is pinned.
    cpu: int | None = None
    #: Drive a real robot even when SCHED_FIFO or locked memory is refused.
    allow_no_realtime: bool = False
    #: Give up (exit 4) after this long without a server; ``None``: keep trying.
    give_up_after_s: float | None = GIVE_UP_AFTER_S
    #: More servers to try in turn when ``server`` cannot be reached: the other nodes of a
    #: cluster, any of which leads the agent to its room's node (after a node dies, to the
    #: node that adopted the room).
    more_servers: tuple[str, ...] = ()
    #: A CA certificate (PEM) trusted for wss:// besides the system's (a clinic's own authority,
    #: a proxy's self-signed certificate). The server's certificate is always verified.
    ca_file: Path | None = None
    #: LSL streams to record with each trial and upload (``--physio``, docs/design.md §11.1).
    physio: tuple[str, ...] = ()
    #: Run an emulated amplifier of this name fed by this terminal's hand force (synthetic).
    physio_emulate: str | None = None
    #: Where each trial's recording is also kept (``None``: only uploaded; kept here if not).
    physio_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.realtime not in REALTIME_MODES:
            raise ValueError(
                f"realtime must be one of {', '.join(REALTIME_MODES)}, got {self.realtime!r}"
            )
        if self.cpu is not None and self.cpu < 0:
            raise ValueError(f"cpu must be ≥ 0, got {self.cpu}")
        if not self.token:
            raise ValueError("a token is required (the server decides room and slot from it)")
        if not 0.0 <= self.spin_us < 1000.0:
            raise ValueError(f"spin_us must be in [0, 1000) µs, got {self.spin_us}")
        if self.exit_after_trials is not None and self.exit_after_trials < 1:
            raise ValueError(f"exit_after_trials must be ≥ 1, got {self.exit_after_trials}")
        if self.give_up_after_s is not None and not self.give_up_after_s > 0:
            raise ValueError(f"give_up_after_s must be > 0 s, got {self.give_up_after_s}")
        for server in (self.server, *self.more_servers):
            terminal_url(server)

    @property
    def url(self) -> str:
        return terminal_url(self.server)

    @property
    def urls(self) -> tuple[str, ...]:
        """Every server's terminal endpoint, ``server``'s first, each once."""
        return tuple(dict.fromkeys(terminal_url(s) for s in (self.server, *self.more_servers)))
