"""The board emulator process: an emulated robot board behind a pseudo-terminal, in real time.

It opens a pty (``os.openpty``), prints the path of its slave side (the "serial port" a host
opens, like ``/dev/ttyACM0``) and runs :class:`devices.serial.board.EmulatedBoard` against it at
the board's 1 kHz, with a bandwidth limit like a USB-serial link's (``--baud``, 8N1: baud/10
bytes per second each way) and a transmit buffer that drops what does not fit, as a board's does.

The host closing the port (on a real CDC-ACM board, DTR dropping) is seen as a disconnect by the
firmware: zero force, unconfigured. A scheduled ``--unplug`` closes the pty altogether (the
host's reads fail, as when a cable is pulled) and opens a new one when it ends; with ``--link``
the symlink is moved to it, so a host that reopens the same path finds the board again.

Why one module of ~410 lines: it is one process's I/O shell (the pty, the link's bandwidth, the
real-time loop) and its command line, whose ~90 lines of options are the emulator's manual;
the board itself is :mod:`devices.serial.board`, what its person sees
:mod:`devices.serial.screen_watch`.

``--watch`` gives the ``--person`` the patient page to look at (:mod:`devices.serial.screen_watch`).

This is an I/O shell only: everything the board does is in the sans-IO
:mod:`devices.serial.board` and :mod:`devices.serial.firmware`.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import math
import os
import select
import signal
import sys
import time
import tty
from collections.abc import Sequence

from devices.people.population import sample_group
from devices.serial.board import BoardConfig, EmulatedBoard, FaultKnobs
from devices.serial.firmware import VIOLATIONS, BoardIdentity
from devices.serial.screen_watch import ScreenModel, ScreenTarget, ScreenWatcher

#: The board's transmit buffer (bytes): beyond it, new frames are dropped.
#: SCHED_FIFO priority of the emulated board: above the agent's loop (80).
EMULATOR_PRIORITY = 81
TX_BUFFER = 4096


class PtyPort:
    """The board's end of the link: a pty master, and optionally a stable symlink to the slave."""

    def __init__(self, link: str | None) -> None:
        self.link = link
        self.fd: int | None = None
        self.path = ""
        #: A host has the slave open (reads on the master do not fail with EIO).
        self.attached = False

    def open(self) -> str:
        master, slave = os.openpty()
        # Raw mode on the slave, so the line discipline neither echoes nor translates bytes for a
        # host that opens the port without setting it up (pyserial sets it raw too).
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)  # from now on the slave is open only while a host has it open
        os.set_blocking(master, False)
        self.fd = master
        self.attached = False
        if self.link:
            tmp = f"{self.link}.tmp{os.getpid()}"
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            os.symlink(self.path, tmp)
            os.replace(tmp, self.link)
        return self.path

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None
        self.attached = False
        if self.link:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.link)

    def read(self, limit: int) -> bytes:
        """Up to ``limit`` bytes from the host; updates :attr:`attached`."""
        if self.fd is None or limit <= 0:
            return b""
        try:
            data = os.read(self.fd, limit)
        except BlockingIOError:
            self.attached = True
            return b""
        except OSError as e:
            if e.errno != errno.EIO:
                raise
            self.attached = False  # no host has the port open
            return b""
        self.attached = True
        return data

    def write(self, data: bytes) -> int:
        if self.fd is None or not self.attached or not data:
            return 0
        try:
            return os.write(self.fd, data)
        except (BlockingIOError, OSError):
            return 0


class Bucket:
    """A byte budget refilled at ``rate`` bytes/s, holding at most ``burst``."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate = rate
        self.burst = burst
        self.tokens = burst
        self.t = 0.0

    def available(self, t: float) -> int:
        self.tokens = min(self.burst, self.tokens + (t - self.t) * self.rate)
        self.t = t
        return int(self.tokens)

    def spend(self, n: int) -> None:
        self.tokens -= n


def _window(text: str) -> tuple[float, float]:
    try:
        a, _, d = text.partition(":")
        start, dur = float(a), float(d)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected START:DURATION in seconds, got {text!r}"
        ) from None
    if start < 0 or dur <= 0:
        raise argparse.ArgumentTypeError(f"need START ≥ 0 and DURATION > 0, got {text!r}")
    return start, dur


def _share(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not 0.0 <= x <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a share between 0 and 1, got {text!r}")
    return x


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n <= 0:
        raise argparse.ArgumentTypeError(f"expected a whole number > 0, got {text!r}")
    return n


def _violation(text: str) -> str:
    known = VIOLATIONS | {"bad_crc"}
    if text not in known:
        raise argparse.ArgumentTypeError(
            f"unknown rule {text!r}; one of: {', '.join(sorted(known))}"
        )
    return text


def build_parser(prog: str = "haptinet device emulate") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=prog,
        description=(
            "Emulate a HaptiNet robot board on a pseudo-terminal: prints the port's path, then "
            "speaks the device protocol (docs/device-protocol.md) on it in real time, with a "
            "simulated robot and optionally a simulated person on the handle. Point a host at "
            "the printed path (or at --link) as if it were /dev/ttyACM0. The path is the first "
            "line on stdout; later lines say when it is unplugged and plugged in again (with the "
            "new path); status goes to stderr. Times (START) count from the emulator's start."
        ),
        epilog=(
            "Fault knobs are for testing a host: e.g. --corrupt 0.01 --stall 5:0.05 "
            "--unplug 10:2 --violate watchdog_disabled. Deterministic for a given --seed "
            "(bytes and frames aside from the host's own timing)."
        ),
    )
    ap.add_argument("--seed", type=int, default=1, help="seed of the board's randomness (1)")
    ap.add_argument("--serial-number", type=_positive_int, default=1, metavar="N",
                    help="the board's serial number in Info (1)")  # fmt: skip
    ap.add_argument("--link", metavar="PATH",
                    help="also make PATH a symlink to the port, moved on replug")  # fmt: skip
    ap.add_argument(
        "--baud",
        type=_positive_int,
        default=921600,
        help="link speed, 8N1 (921600: ~92 kB/s each way; 1 kHz states need 39 kB/s)",
    )
    ap.add_argument(
        "--realtime",
        choices=("auto", "off"),
        default="auto",
        help=f"auto: run at SCHED_FIFO {EMULATOR_PRIORITY} (above the agent's loop at 80), as a "
        "real board is hardware a busy PC cannot stall (stalls come from --stall); off: normal "
        "priority (default auto; refused without the rights, said once)",
    )
    ap.add_argument("--seconds", type=float, default=0.0, metavar="S",
                    help="exit after S seconds (0: run until Ctrl-C)")  # fmt: skip
    ap.add_argument("--x0", type=float, default=0.0, metavar="M",
                    help="where the handle rests at power-up, from the middle (0 m)")  # fmt: skip
    ap.add_argument(
        "--person",
        choices=("none", "healthy", "patient"),
        default="none",
        help="a simulated person on the handle (none: hand off), seeded by --seed; it holds "
        "the handle still unless --watch gives it a screen to follow",
    )
    w = ap.add_argument_group(
        "the person's screen",
        "With --watch, the --person watches the patient page's stream as a patient does: it "
        "tracks the target shown there and sees its own terminal's box there (30 Hz frames, "
        "after the server's round trip). Between trials, before the first frame and while "
        "the page cannot connect, it holds the handle still.",
    )
    w.add_argument(
        "--watch", metavar="URL", help="the patient page's stream: ws://127.0.0.1:8080/ws/view"
    )
    w.add_argument(
        "--watch-token",
        metavar="TOKEN",
        help="a patient token of the room (its slot: the terminal this board is on)",
    )
    g = ap.add_argument_group("the truth calibration should find")
    g.add_argument("--travel", type=float, default=0.60, metavar="M",
                   help="true travel between the end stops (0.60 m; Info says 0.60)")  # fmt: skip
    g.add_argument("--counts-scale", type=float, default=1.0, metavar="X",
                   help="true encoder counts per metre / Info's nominal (1.0)")  # fmt: skip
    g.add_argument("--sensor-offset", type=float, default=1.5, metavar="N",
                   help="force sensor reading with the hand off (1.5 N)")  # fmt: skip
    g.add_argument("--sensor-gain", type=float, default=1.03, metavar="X",
                   help="force sensor reading / true force (1.03)")  # fmt: skip
    g.add_argument("--hang-load", type=float, default=0.0, metavar="N",
                   help="a technician's hand for calibrate's gain step: once the carriage has "
                   "rested on the +x stop with the motor off for 1 s, N newtons (e.g. 9.81) hang "
                   "on the handle for 3 s, then come off (0: never)")  # fmt: skip
    f = ap.add_argument_group("faults")
    f.add_argument("--drift-ppm", type=float, default=0.0, metavar="PPM",
                   help="the board's clock runs this fast (0; negative: slow)")  # fmt: skip
    f.add_argument("--corrupt", type=_share, default=0.0, metavar="P",
                   help="share of bytes each way with a bit flipped (0; e.g. 0.01)")  # fmt: skip
    f.add_argument("--loss", type=_share, default=0.0, metavar="P",
                   help="share of the board's frames lost whole (0)")  # fmt: skip
    f.add_argument("--stall", type=_window, action="append", default=[], metavar="START:DUR",
                   help="the firmware hangs for DUR s at START s (repeatable)")  # fmt: skip
    f.add_argument("--unplug", type=_window, action="append", default=[], metavar="START:DUR",
                   help="the USB cable is out for DUR s at START s (repeatable)")  # fmt: skip
    f.add_argument("--sensor-drift", type=float, default=0.0, metavar="N_PER_S",
                   help="the force sensor's offset drifts this fast (0 N/s)")  # fmt: skip
    f.add_argument("--violate", type=_violation, action="append", default=[], metavar="RULE",
                   help="break a firmware rule on purpose: " + ", ".join(sorted(VIOLATIONS))
                   + ", bad_crc (repeatable)")  # fmt: skip
    return ap


def config_from_args(args: argparse.Namespace, screen: ScreenModel | None = None) -> BoardConfig:
    """The board ``args`` describe; with ``screen``, the person tracks the target shown there."""
    ident = BoardIdentity(serial_number=args.serial_number)
    person = None
    if args.person != "none":
        person = sample_group(args.seed, size=1, kind=args.person)[0]
    knobs = FaultKnobs(
        clock_drift_ppm=args.drift_ppm,
        corrupt_rate=args.corrupt,
        frame_loss_rate=args.loss,
        stalls=tuple(args.stall),
        unplugs=tuple(args.unplug),
        sensor_drift_n_per_s=args.sensor_drift,
        violations=frozenset(args.violate),
    )
    return BoardConfig(
        seed=args.seed,
        identity=ident,
        true_travel_m=args.travel,
        true_counts_per_m=ident.encoder_counts_per_m * args.counts_scale,
        sensor_offset_n=args.sensor_offset,
        sensor_gain=args.sensor_gain,
        x0_m=args.x0,
        person=person,
        target=ScreenTarget(screen) if screen is not None else None,
        knobs=knobs,
        hang_load_n=args.hang_load,
    )


def run(
    board: EmulatedBoard,
    port: PtyPort,
    baud: int,
    seconds: float,
    screen: ScreenModel | None = None,
    t0: float | None = None,
) -> None:
    """Serve ``board`` on ``port`` in real time until ``seconds`` (0: forever); the board's true
    time counts from ``t0`` (``time.monotonic()``; default now). With ``screen``, the person sees
    its box there (``board.seen_box_m``) while a trial is on it."""
    rate = baud / 10.0
    rx, tx = Bucket(rate, 64.0), Bucket(rate, 64.0)
    txq = bytearray()
    if t0 is None:
        t0 = time.monotonic()
    was_attached = False
    dropped = 0
    while True:
        t = time.monotonic() - t0
        if seconds and t >= seconds:
            if dropped:
                print(f"{dropped} bytes dropped: the link was full", file=sys.stderr, flush=True)
            return
        plugged = board.plugged(t)
        if plugged and port.fd is None:
            print(f"plugged in again: {port.open()}", flush=True)
        elif not plugged and port.fd is not None:
            port.close()
            txq.clear()
            print("unplugged", flush=True)
        if port.fd is not None and not board.stalled(t):
            data = port.read(rx.available(t))
            rx.spend(len(data))
            if was_attached and not port.attached:
                board.link_lost()
                txq.clear()
                print(
                    "host closed the port: the board sees a disconnect", file=sys.stderr, flush=True
                )
            was_attached = port.attached
            if data:
                board.receive(t, data)
        if screen is not None:
            # One snapshot read: the watcher thread replaces it, never holds the loop up.
            board.seen_box_m = screen.seen.box(t)
        board.advance(t)
        out = board.take_output()
        if port.attached:
            if len(txq) + len(out) <= TX_BUFFER:
                txq += out
            else:
                dropped += len(out)  # the board's transmit buffer is full: whole frames go
        n = port.write(bytes(txq[: tx.available(t)]))
        tx.spend(n)
        del txq[:n]
        # Wake at the next millisecond, or as soon as the host writes.
        now = time.monotonic() - t0
        timeout = (math.floor(now * 1000.0) + 1) / 1000.0 - now
        if port.fd is not None and port.attached:
            select.select([port.fd], [], [], timeout)
        else:
            time.sleep(timeout)


def request_fifo(priority: int = EMULATOR_PRIORITY) -> str | None:
    """SCHED_FIFO for this process; ``None`` when granted, else why not (for the operator)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return (
            f"SCHED_FIFO {priority} refused ({exc}): the emulated board runs at normal priority, "
            "so a busy PC can stall it (its states arrive late, its watchdog may trip); run as "
            "root or grant rtprio, or pass --realtime off to accept that"
        )
    return None


def main(argv: Sequence[str] | None = None, prog: str = "haptinet device emulate") -> int:
    ap = build_parser(prog)
    args = ap.parse_args(argv)
    if (args.watch is None) != (args.watch_token is None):
        ap.error("--watch and --watch-token go together: the page's URL and a patient token")
    if args.watch is not None and args.person == "none":
        ap.error("--watch needs a --person to watch the screen (healthy or patient)")
    if args.watch is not None and not args.watch.startswith(("ws://", "wss://")):
        ap.error(f"--watch takes a WebSocket URL (ws://HOST:PORT/ws/view), got {args.watch!r}")
    if args.realtime == "auto":
        refused = request_fifo()
        if refused is not None:
            print(refused, file=sys.stderr, flush=True)
    # SIGTERM (a service manager, a test, `kill`) stops it as Ctrl-C does, with its summary:
    # a process started in the background by a shell has SIGINT ignored, so Ctrl-C's signal
    # alone would not reach it.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    screen = ScreenModel(rest_m=args.x0) if args.watch is not None else None
    board = EmulatedBoard(config_from_args(args, screen))
    t0 = time.monotonic()
    watcher = None
    if screen is not None:
        watcher = ScreenWatcher(args.watch, args.watch_token, screen, lambda: time.monotonic() - t0)
        watcher.start()
    port = PtyPort(args.link)
    path = port.open()
    print(path, flush=True)
    print(
        f"emulating {board.config.identity.device_id} serial {args.serial_number} on {path}"
        + (f" (link {args.link})" if args.link else "")
        + "; Ctrl-C (or SIGTERM) stops",
        file=sys.stderr,
        flush=True,
    )
    try:
        run(board, port, args.baud, args.seconds, screen, t0)
    except KeyboardInterrupt:
        pass
    finally:
        port.close()
        if watcher is not None and screen is not None:
            watcher.stop()
            print(
                f"--watch: {screen.frames} frames seen, {screen.trial_frames} of them in a trial"
                f" (arriving {1e3 * screen.late_mean_s:.1f} ms mean,"
                f" {1e3 * screen.late_quantile_s(0.9):.1f} ms p90,"
                f" {1e3 * screen.late_max_s:.1f} ms max after the fastest)",
                file=sys.stderr,
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(prog="python -m devices.serial.emulator"))
