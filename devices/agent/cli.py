"""``haptinet agent``: run one device agent (a robot terminal) against a HaptiNet server."""

from __future__ import annotations

import argparse
import os
import ssl
import sys
from pathlib import Path

from devices.agent.config import DEFAULT_SERVER, GIVE_UP_AFTER_S, AgentConfig
from devices.agent.device_spec import SIM_KEYS, DeviceSpec, parse_device_spec
from devices.agent.realtime import REALTIME_MODES
from devices.argtypes import cpu_core, positive_int, spin_us

DESCRIPTION = """\
Run one device agent: the robot terminal's 1 kHz haptic loop (in a process of its own) and its
WebSocket link to the game server. It connects, waits in the room's lobby, plays every trial the
server starts, and reconnects on its own (backoff 0.1 s doubling to 2 s) until Ctrl-C, or until
there has been no server for --give-up-after seconds.
"""

EPILOG = f"""\
device:
  sim[:key=value,...]   a simulated person on a simulated robot
                        keys: {", ".join(SIM_KEYS)} — seed: population group seed (1);
                        member: the person in the group (default: the assigned slot);
                        group: group size (3); population: healthy | patient (healthy)
  serial:PATH[,baud=N][,uncalibrated][,clear_faults][,home]
                        a robot board on a serial port (docs/device-protocol.md), e.g.
                        serial:/dev/ttyACM0 or the path `haptinet device emulate` prints;
                        baud: for a USB-serial bridge (921600; CDC-ACM ignores it).
                        The board must speak protocol version 1, have a calibration file
                        (run `haptinet device calibrate PATH` first) and be homed since power-up,
                        or its motor is never enabled. uncalibrated: read a board without a
                        calibration, its motor kept off (nothing moves). clear_faults: the board's
                        latched faults (over-force, end stop, ...) are cleared once at start: a
                        person's decision, after checking the robot. home: after a power-up, rest
                        the carriage on its -x end stop and start with home; the encoder is homed
                        there, then move the handle off the stop and the motor comes on.

examples:
  haptinet agent --token T1 --device sim:seed=4 --log-dir logs/
  haptinet agent --token T1 --device serial:/dev/ttyACM0 --spin-us 500
  HAPTINET_TOKEN=T1 haptinet agent --server ws://clinic-server:8080 --exit-after-trials 3
  haptinet agent --token T1 --server ws://node-a:8080,ws://node-b:8080   # a cluster's nodes

real-time:
  With --realtime auto (the default) the 1 kHz loop asks for SCHED_FIFO priority 80 (nice -10
  if that is refused), locks its memory (mlockall) and, for a real robot on a PC with 2 or more
  cores, takes the highest-numbered core for itself (--cpu N picks one for any device). What was
  granted is printed once; each refusal is printed once with how to grant it. A simulated robot
  only warns; a real robot refused SCHED_FIFO or locked memory is not driven (exit 3) unless
  --allow-no-realtime is given. Check a PC first with: haptinet doctor

exit codes: 0 stopped (Ctrl-C, SIGTERM, --exit-after-trials); 1 the loop process died;
            2 bad arguments or the server refused the agent (auth, version, replaced);
            3 a real robot without SCHED_FIFO or locked memory (see --allow-no-realtime);
            4 no server for --give-up-after seconds
"""


def _device(text: str) -> DeviceSpec:
    try:
        return parse_device_spec(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def configure_parser(p: argparse.ArgumentParser) -> None:
    p.description = DESCRIPTION
    p.epilog = EPILOG
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument(
        "--server",
        action="append",
        default=None,
        metavar="URL",
        help="game server; /ws/terminal is added if no path is given. A cluster's nodes: repeat "
        "it or give a comma list (--server ws://a:8080,ws://b:8080); they are tried in turn when "
        "one cannot be reached, and any node leads the agent to the node hosting its room "
        "(after a node dies, to the one that adopted it) "
        f"(default: {DEFAULT_SERVER})",
    )
    p.add_argument(
        "--token", default=None, help="the terminal's room token (required; or set HAPTINET_TOKEN)"
    )
    p.add_argument(
        "--device",
        type=_device,
        default=DeviceSpec(),
        metavar="SPEC",
        help="the terminal's hardware: sim[:key=value,...] or serial:PATH[,baud=N] "
        "(e.g. serial:/dev/ttyACM0; see 'device' below) (default: sim)",
    )
    p.add_argument(
        "--spin-us",
        type=spin_us,
        default=0.0,
        metavar="US",
        help="busy-spin this long before each 1-ms deadline (default 0: sleep only, "
        "for simulated agents sharing cores; a real robot on its own PC: ~500)",
    )
    p.add_argument(
        "--log-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="write each trial's 1 kHz log to DIR/trial-<room>-<trial>-slot<k>.npz",
    )
    p.add_argument(
        "--exit-after-trials",
        type=positive_int,
        default=None,
        metavar="N",
        help="exit 0 after N trials have ended (tests, demos)",
    )
    p.add_argument(
        "--realtime",
        choices=REALTIME_MODES,
        default="auto",
        help="auto: the loop asks for SCHED_FIFO, locked memory and (real robot) a core; "
        "off: it asks for nothing, e.g. on a machine shared with other work (default: auto)",
    )
    p.add_argument(
        "--cpu",
        type=cpu_core,
        default=None,
        metavar="N",
        help="pin the 1 kHz loop to core N (default: a real robot on a PC with ≥ 2 cores takes "
        "the highest-numbered core; simulated agents are not pinned)",
    )
    p.add_argument(
        "--allow-no-realtime",
        action="store_true",
        help="drive a real robot even if SCHED_FIFO or mlockall is refused (not advised: a "
        "stalled tick holds a stale force on the patient)",
    )
    p.add_argument(
        "--give-up-after",
        type=float,
        default=GIVE_UP_AFTER_S,
        metavar="S",
        help="exit 4 after S seconds without a server, lost or never reached; 0: never give up "
        f"(default {GIVE_UP_AFTER_S:g}: a restart or a cluster failover takes seconds)",
    )
    p.add_argument(
        "--ca-file",
        type=Path,
        default=None,
        metavar="PEM",
        help="for wss://: also trust this CA certificate (the clinic's own authority, or a "
        "proxy's self-signed certificate); the server's certificate is always verified",
    )
    p.add_argument(
        "--physio",
        action="append",
        default=None,
        metavar="NAME[,NAME]",
        help="record these LSL streams (EEG, sEMG amplifiers; by stream name) with each trial, "
        "on the server clock, and upload them to the server after the trial (repeatable); a "
        "stream not found is reported to the lobby and with the trial",
    )
    p.add_argument(
        "--physio-emulate",
        default=None,
        metavar="NAME",
        help="also publish SYNTHETIC EEG and sEMG streams NAME-eeg and NAME-emg driven by this "
        "terminal's hand force (demos, tests); record them with --physio NAME-eeg,NAME-emg",
    )
    p.add_argument(
        "--physio-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="also keep each trial's recording as DIR/trial-<n>.xdf (a recording the server "
        "did not take is always kept, here or in the working directory)",
    )
    p.add_argument(
        "--quiet",
        action="store_true",
        help="no status lines (errors and the final lateness line still print)",
    )


def main(args: argparse.Namespace) -> int:
    token = args.token or os.environ.get("HAPTINET_TOKEN", "")
    if not token:
        print(
            "haptinet agent: error: a token is required: --token TOKEN or HAPTINET_TOKEN",
            file=sys.stderr,
        )
        return 2
    # Repeated and comma-separated alike: a URL never holds a comma.
    servers = [u.strip() for arg in args.server or [DEFAULT_SERVER] for u in arg.split(",")]
    servers = [u for u in servers if u]
    if not servers:
        print("haptinet agent: error: --server is empty", file=sys.stderr)
        return 2
    if args.ca_file is not None:
        try:  # a wrong --ca-file is said now, not after the loop process started
            ssl.create_default_context(cafile=str(args.ca_file))
        except (OSError, ssl.SSLError) as exc:
            print(f"haptinet agent: error: --ca-file {args.ca_file}: {exc}", file=sys.stderr)
            return 2
    try:
        config = AgentConfig(
            token=token,
            server=servers[0],
            more_servers=tuple(servers[1:]),
            device=args.device,
            spin_us=args.spin_us,
            log_dir=args.log_dir,
            exit_after_trials=args.exit_after_trials,
            quiet=args.quiet,
            realtime=args.realtime,
            cpu=args.cpu,
            allow_no_realtime=args.allow_no_realtime,
            give_up_after_s=args.give_up_after if args.give_up_after > 0 else None,
            ca_file=args.ca_file,
            physio=tuple(
                n.strip() for arg in args.physio or [] for n in arg.split(",") if n.strip()
            ),
            physio_emulate=args.physio_emulate,
            physio_dir=args.physio_dir,
        )
    except ValueError as exc:
        print(f"haptinet agent: error: {exc}", file=sys.stderr)
        return 2
    from devices.agent.runner import run_agent

    return run_agent(config)
