"""deploy/haptinet.service, the systemd unit docs/deploy.md installs: its command line is one
``haptinet serve`` takes, and it keeps the server where the guide says (loopback, behind the
proxy, writing only its data directory)."""

from __future__ import annotations

import shlex
from pathlib import Path

from haptinet.cli import build_parser

UNIT = Path(__file__).resolve().parents[2] / "deploy" / "haptinet.service"


def _unit() -> dict[str, dict[str, str]]:
    sections: dict[str, dict[str, str]] = {}
    current: dict[str, str] = {}
    for raw in UNIT.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        key, _, value = line.partition("=")
        assert key and _ == "=", f"not KEY=VALUE: {raw!r}"
        current[key] = value
    return sections


def test_the_unit_runs_a_serve_command_line_the_cli_accepts_on_loopback() -> None:
    unit = _unit()
    assert set(unit) == {"Unit", "Service", "Install"}
    argv = shlex.split(unit["Service"]["ExecStart"])
    assert argv[0].endswith("/bin/haptinet") and argv[1] == "serve"
    args = build_parser().parse_args(argv[1:])
    assert args.host == "127.0.0.1"
    assert args.trusted_proxy == ["127.0.0.1"]
    assert args.log_format == "json"
    # It writes its data directory and nothing else; the records are its user's alone.
    service = unit["Service"]
    assert service["ReadWritePaths"] == str(args.data_dir) == service["WorkingDirectory"]
    assert service["ProtectSystem"] == "strict" and service["UMask"] == "0077"
    assert service["User"] != "root"
    # SIGTERM is what serve() turns into STOP for every terminal and a clean exit.
    assert service["KillSignal"] == "SIGTERM" and int(service["TimeoutStopSec"]) >= 10
