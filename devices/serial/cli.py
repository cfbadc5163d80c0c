"""``haptinet device probe|calibrate|check|jog PORT``: commissioning a robot board.

``configure_parser`` adds the four commands to the ``haptinet device`` parser (or to its
sub-parsers); ``main(args)`` runs the one chosen. ``haptinet device emulate`` is not here: the
composition root hands it to :mod:`devices.serial.emulator` before argparse sees it.

PORT is the robot's serial device (``/dev/ttyACM0``, or the path ``haptinet device emulate``
printed), or ``virtual[:key=value,…]``: an emulated board inside this process, in virtual time
(no hardware, no pty; keys as in ``haptinet device emulate``: ``seed``, ``serial``, ``travel``,
``counts_scale``, ``sensor_offset``, ``sensor_gain``, ``x0``, ``violate`` — several joined by
``+``). On a virtual board ``--yes`` also plays the technician hanging the calibration load.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
from pathlib import Path
from typing import Any

from devices.serial.board import BoardConfig, EmulatedBoard, FaultKnobs
from devices.serial.calibration import (
    Calibration,
    CalibrationError,
    calibration_dir,
    load_calibration,
    save_calibration,
)
from devices.serial.commission import (
    BoardLink,
    CommissionError,
    ConsoleOperator,
    EmulatorOperator,
    NotConfirmed,
    Operator,
    SerialLink,
    Session,
    VirtualLink,
)
from devices.serial.commission_probe import probe
from devices.serial.firmware import BoardIdentity

EPILOG = """\
Order for a new robot: probe (does it answer?), check (does its firmware keep the safety
rules?), calibrate (travel, encoder, force sensor, friction; saved per serial number), then
`haptinet agent --device serial:PORT`, which refuses a board without a calibration.
Anything that moves the motor first asks you to confirm that the handle is clear (--yes skips
the question: for the emulator and tests only). Exit status: 0 done/passed, 1 failed or refused.
"""


def _speeds(text: str) -> tuple[float, ...]:
    try:
        out = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: give speeds in m/s, e.g. 0.05,0.15,0.3"
        ) from None
    if any(not 0.005 <= v <= 0.5 for v in out):
        raise argparse.ArgumentTypeError(f"{text!r}: each speed must be 0.005–0.5 m/s")
    if len(set(out)) < 2:
        # One speed cannot tell the Coulomb term from the viscous one.
        raise argparse.ArgumentTypeError(f"{text!r}: give at least two different speeds")
    return out


def _homing_speed(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a speed in m/s") from None
    if not 0.01 <= v <= 0.3:
        # Faster, the carriage would meet the stop hard enough to bounce off it.
        raise argparse.ArgumentTypeError(f"{text!r}: the homing speed must be 0.01–0.3 m/s")
    return v


def _common(sp: argparse.ArgumentParser, moves: bool) -> None:
    sp.add_argument(
        "port",
        metavar="PORT",
        help="the board's serial port (/dev/ttyACM0, an emulator's pty) or virtual[:...]",
    )
    sp.add_argument("--baud", type=int, default=921600, help="link speed (921600)")
    if moves:
        sp.add_argument(
            "--yes",
            action="store_true",
            help="do not ask whether the handle is clear (emulator and tests only)",
        )


def configure_parser(parent: argparse.ArgumentParser | Any) -> None:
    """Add probe, calibrate, check and jog to ``parent`` (a parser, or its sub-parsers)."""
    if isinstance(parent, argparse.ArgumentParser):
        parent.epilog = EPILOG
        sub = parent.add_subparsers(dest="device_command", metavar="DEVICE_COMMAND")
    else:
        sub = parent
    fmt = argparse.RawDescriptionHelpFormatter
    sp = sub.add_parser(
        "probe",
        help="handshake, capabilities, measured rate and round trip",
        description="Says what the board is and measures its state rate and the "
        "round trip from this PC. Moves nothing.",
        epilog=EPILOG,
        formatter_class=fmt,
    )
    _common(sp, moves=False)
    sp.add_argument("--json", action="store_true", help="print the report as JSON")
    sp.set_defaults(func=main, device_tool="probe")

    sp = sub.add_parser(
        "calibrate",
        help="travel, encoder scale, force sensor, friction; saved",
        description="Homes to both end stops, tares the force sensor (hand off), "
        "measures its gain against a known load, identifies the belt's friction "
        "with slow sweeps both ways, and saves it all as the board's calibration "
        "file. Takes about a minute; you will be asked to hang the load.",
        epilog=EPILOG,
        formatter_class=fmt,
    )
    _common(sp, moves=True)
    sp.add_argument(
        "--load-n",
        type=float,
        default=9.81,
        metavar="N",
        help="the known load you will apply for the gain (9.81 N: a 1 kg weight)",
    )
    sp.add_argument(
        "--travel-m",
        type=float,
        default=None,
        metavar="M",
        help="the measured distance between the end stops; then the encoder scale is "
        "measured (default: trust the encoder's nominal scale, measure the travel)",
    )
    sp.add_argument(
        "--homing-speed",
        type=_homing_speed,
        default=0.10,
        metavar="M_PER_S",
        help="carriage speed while homing (0.10 m/s)",
    )
    sp.add_argument(
        "--sweep-speeds",
        type=_speeds,
        default=(0.05, 0.15, 0.30),
        metavar="V,V,…",
        help="friction sweep speeds (0.05,0.15,0.3 m/s)",
    )
    sp.add_argument(
        "--dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="where calibration files go ($HAPTINET_CALIBRATION_DIR, else "
        "~/.config/haptinet/calibration/)",
    )
    sp.add_argument("--json", action="store_true", help="print the calibration as JSON")
    sp.set_defaults(func=main, device_tool="calibrate")

    sp = sub.add_parser(
        "check",
        help="conformance: rate, delay, watchdog, limits, STOP, faults",
        description="Runs the device protocol's safety rules against the board "
        "and prints PASS or FAIL with a sentence for each: state rate, actuation "
        "delay, zero force at power-up and while inactive, force and slew limits, "
        "watchdog trip time, STOP, fault latching, unplug. The carriage moves a "
        "few centimetres; start with it near the middle.",
        epilog=EPILOG,
        formatter_class=fmt,
    )
    _common(sp, moves=True)
    sp.add_argument(
        "--clear-faults",
        action="store_true",
        help="first clear faults latched from before (only once their cause is gone)",
    )
    sp.add_argument("--json", action="store_true", help="print the report as JSON")
    sp.set_defaults(func=main, device_tool="check")

    sp = sub.add_parser(
        "jog",
        help="move the handle from the keyboard, gently, for setup",
        description="A soft position controller (≤ 3 N) follows a target you move "
        "with ←/→ or -/+; [ and ] change the step, space holds, q quits and "
        "disables the motor.",
        epilog=EPILOG,
        formatter_class=fmt,
    )
    _common(sp, moves=True)
    sp.add_argument(
        "--dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="where to find the board's calibration (for its scale and limits)",
    )
    sp.add_argument(
        "--seconds", type=float, default=None, metavar="S", help="stop by itself after S seconds"
    )
    sp.set_defaults(func=main, device_tool="jog")


_VIRTUAL_KEYS = {
    "seed",
    "serial",
    "travel",
    "counts_scale",
    "sensor_offset",
    "sensor_gain",
    "x0",
    "violate",
}


def virtual_board(spec: str) -> EmulatedBoard:
    """``virtual[:key=value,…]`` → an emulated board (raises :class:`CommissionError`)."""
    opts: dict[str, str] = {}
    rest = spec.partition(":")[2]
    for part in filter(None, rest.split(",")):
        key, eq, value = part.partition("=")
        if not eq or key not in _VIRTUAL_KEYS:
            raise CommissionError(
                f"{part!r} in {spec!r}: use key=value with keys {', '.join(sorted(_VIRTUAL_KEYS))}."
            )
        opts[key] = value
    try:
        ident = BoardIdentity(serial_number=int(opts.get("serial", "1")))
        violations = frozenset(filter(None, opts.get("violate", "").split("+")))
        return EmulatedBoard(
            BoardConfig(
                seed=int(opts.get("seed", "1")),
                identity=ident,
                true_travel_m=float(opts.get("travel", "0.6")),
                true_counts_per_m=ident.encoder_counts_per_m * float(opts.get("counts_scale", "1")),
                sensor_offset_n=float(opts.get("sensor_offset", "1.5")),
                sensor_gain=float(opts.get("sensor_gain", "1.03")),
                x0_m=float(opts.get("x0", "0")),
                knobs=FaultKnobs(violations=violations),
            )
        )
    except ValueError as e:
        raise CommissionError(f"{spec!r}: {e}.") from None


def _open(args: argparse.Namespace) -> tuple[BoardLink, Operator]:
    yes = bool(getattr(args, "yes", False))
    load = float(getattr(args, "load_n", 9.81))
    if args.port == "virtual" or args.port.startswith("virtual:"):
        board = virtual_board(args.port)
        op: Operator = EmulatorOperator(board, load, yes=yes, out=print)
        if not yes:
            op = ConsoleOperator(False)
        return VirtualLink(board), op
    return SerialLink(args.port, args.baud), ConsoleOperator(yes)


def _dump(obj: Any) -> None:
    print(json.dumps(obj, indent=2, sort_keys=True))


def main(args: argparse.Namespace) -> int:
    tool = getattr(args, "device_tool", None)
    prog = f"haptinet device {tool}"
    if tool is None:
        print(
            "haptinet device: name a command: probe, calibrate, check, jog or emulate "
            "(haptinet device --help)",
            file=sys.stderr,
        )
        return 2
    try:
        link, op = _open(args)
    except CommissionError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 1
    quiet = bool(getattr(args, "json", False))
    if quiet and isinstance(op, ConsoleOperator | EmulatorOperator):
        op.out = lambda text: print(text, file=sys.stderr)
    session = Session(link, op)
    try:
        return _run(tool, args, session)
    except (CommissionError, CalibrationError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        session.safe_stop()
        print(f"{prog}: interrupted; the motor is disabled.", file=sys.stderr)
        return 1
    finally:
        link.close()


def _run(tool: str, args: argparse.Namespace, s: Session) -> int:
    if tool == "probe":
        report = probe(s, port=args.port)
        if args.json:
            _dump(report.as_dict())
        else:
            print("\n".join(report.lines()))
        return 0
    if tool == "check":
        from devices.serial.commission_check import run_check

        try:
            check = run_check(s, clear_faults=args.clear_faults)
        except NotConfirmed as e:
            print(f"haptinet device check: {e}", file=sys.stderr)
            return 1
        if args.json:
            _dump(check.as_dict())
        else:
            print("\n".join(check.lines()))
        return 0 if check.passed else 1
    if tool == "calibrate":
        from devices.serial.commission_calibrate import CalibrationPlan, calibrate

        plan = CalibrationPlan(
            load_n=args.load_n,
            travel_m=args.travel_m,
            homing_speed_m_s=args.homing_speed,
            sweep_speeds_m_s=args.sweep_speeds,
        )
        result = calibrate(s, plan, dt.date.today().isoformat())
        path = save_calibration(result.calibration, args.dir)
        if args.json:
            _dump({"path": str(path), **result.calibration.__dict__})
        else:
            c = result.calibration
            print(
                f"board {c.device_id} serial {c.serial_number}: travel {c.travel_m:.4f} m, "
                f"{c.counts_per_m:.1f} counts/m, sensor offset {c.force_offset_n:+.3f} N, gain "
                f"{c.force_gain:.4f}, friction {c.coulomb_n:.3f} N + {c.viscous_n_s_m:.3f} "
                f"N·s/m\nsaved to {path}"
            )
        return 0
    if tool == "jog":
        from devices.serial.commission_jog import jog, terminal_keys

        def find(info: Any) -> Calibration | None:
            try:
                return load_calibration(str(info.serial_number), args.dir, device_id=info.device_id)
            except CalibrationError as e:
                s.operator.progress(f"jog: {e} Jogging on the nominal scale.")
                return None

        with terminal_keys() as keys:
            jog(s, keys, find, max_seconds=args.seconds)
        return 0
    raise CommissionError(f"unknown device command {tool!r}")


__all__ = ["calibration_dir", "configure_parser", "main", "virtual_board"]
