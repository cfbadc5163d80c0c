"""``haptinet physio …``: emulated amplifiers, and the analyses of recorded trials.

- ``emulate`` — SYNTHETIC EEG and sEMG LSL streams on this machine (``physio.emulate``), for
  demos and tests; optional alignment events at known times.
- ``engagement FILE…`` — the EEG engagement index of recorded trials (the XDF files the agents
  upload; the server keeps them under ``<data dir>/physio/``), normalised over the files given.
- ``coherence FILE…`` — inter-participant sEMG coherence between the terminals of one trial.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from physio.channels import TASK_SPAN_S
from physio.engagement import FORMULAS


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "physio",
        help="physiological channels: emulated amplifiers (synthetic), EEG engagement, "
        "inter-participant sEMG coherence",
        description="Physiological recordings (docs/design.md §10). Agents record LSL streams "
        "with 'haptinet agent --physio NAME,...' and upload one XDF file per trial; these "
        "commands analyse such files, or emulate amplifiers.",
    )
    psub = p.add_subparsers(dest="physio_command", metavar="PHYSIO_COMMAND", required=True)

    e = psub.add_parser(
        "emulate",
        help="publish SYNTHETIC EEG and sEMG LSL streams on this machine",
        description="Each --amplifier NAME publishes NAME-eeg (F3, F4, Fz, C3, C4, Pz at "
        "500 Hz) and NAME-emg (8 muscles at 1 kHz). The signals are SYNTHETIC (a model of band "
        "power and activation, physio.signals), driven here by a seeded slow force; an agent's "
        "--physio-emulate drives them by its terminal's force instead. Discovery stays on this "
        "machine (liblsl ResolveScope=machine).",
    )
    e.add_argument("--amplifier", action="append", required=True, metavar="NAME", help="repeatable")
    e.add_argument("--seed", type=int, default=1)
    e.add_argument("--seconds", type=float, default=0.0, help="stop after S s (0: Ctrl-C)")
    e.add_argument(
        "--event-every",
        type=float,
        default=0.0,
        metavar="S",
        help="a pulse on every channel of every amplifier at the same instant every S s "
        "(clock-alignment checks)",
    )
    e.add_argument(
        "--events-file",
        type=Path,
        default=None,
        help="append each event to this file as a JSON line: the stream and the LSL time "
        "(this machine's clock, s) of the pulse's first sample in that stream",
    )
    e.set_defaults(func=cmd_emulate)

    g = psub.add_parser(
        "engagement",
        help="EEG engagement index of recorded trials (XDF)",
        description="The engagement index per channel over sliding 2-s windows, normalised by "
        "the mean over all FILEs given (one participant's trials: the paper normalises per "
        "participant), and its mean over 3-13 s of each trial.",
    )
    g.add_argument("files", nargs="+", type=Path, metavar="FILE")
    g.add_argument("--formula", choices=FORMULAS, default=FORMULAS[0])
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=cmd_engagement)

    c = psub.add_parser(
        "coherence",
        help="inter-participant sEMG coherence of one trial's terminals (XDF)",
        description="Magnitude-squared coherence of homologous muscles' envelopes between "
        "every pair of FILEs (one trial's terminals), 1-3 Hz means, with the 95 % significance "
        "limit for the number of segments used.",
    )
    c.add_argument("files", nargs="+", type=Path, metavar="FILE")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_coherence)


def _trial_window(info: dict[str, str], path: Path) -> tuple[float, float]:
    try:
        return float(info["t0"]), float(info["seconds"])
    except (KeyError, ValueError):
        raise SystemExit(
            f"haptinet physio: {path}: no trial window (t0, seconds) in its header; "
            "was it written by a HaptiNet agent?"
        ) from None


def _load(path: Path) -> tuple[dict[str, str], list[Any]]:
    from physio.xdf import read_xdf

    try:
        return read_xdf(path)
    except (OSError, ValueError) as exc:
        raise SystemExit(f"haptinet physio: {path}: {exc}") from None


def cmd_engagement(args: argparse.Namespace) -> int:
    from physio.engagement import normalise, span_mean
    from physio.report import raw_engagement

    raw, names, synthetic = [], [], False
    for path in args.files:
        info, streams = _load(path)
        t0, seconds = _trial_window(info, path)
        eeg = next((s for s in streams if s.type == "EEG"), None)
        if eeg is None:
            raise SystemExit(f"haptinet physio: {path}: no EEG stream in it")
        synthetic = synthetic or eeg.synthetic
        try:
            series = raw_engagement(eeg, t0, seconds, args.formula)
        except ValueError as exc:
            raise SystemExit(f"haptinet physio: {path}: {exc}") from None
        raw.append(series)
        names.append(str(path))
    normed = normalise(raw)
    rows: list[dict[str, Any]] = [
        {"file": n, "mean_3_13": dict(span_mean(s)), "series": s.to_json()}
        for n, s in zip(names, normed, strict=True)
    ]
    if args.json:
        out = {"formula": args.formula, "synthetic": synthetic, "trials": rows}
        print(json.dumps(out, allow_nan=False))
        return 0
    lo, hi = TASK_SPAN_S
    note = " — SYNTHETIC signals" if synthetic else ""
    print(f"engagement index {args.formula}, normalised over {len(rows)} file(s){note}")
    print(f"{'file':<50} {'F3':>7} {'F4':>7} {'F3+F4':>7}   ({lo:g}-{hi:g} s means)")
    for r in rows:
        m: dict[str, float] = r["mean_3_13"]
        print(
            f"{str(r['file'])[-50:]:<50} "
            + " ".join(f"{m[k]:>7.3f}" if k in m else f"{'—':>7}" for k in ("F3", "F4", "F3+F4"))
        )
    return 0


def cmd_coherence(args: argparse.Namespace) -> int:
    from physio.report import trial_report

    if len(args.files) < 2:
        raise SystemExit("haptinet physio coherence: give at least two terminals' files")
    recordings = {}
    window = None
    for k, path in enumerate(args.files):
        info, streams = _load(path)
        window = window or _trial_window(info, path)
        recordings[k] = streams
    assert window is not None
    report = trial_report(recordings, start_s=window[0], seconds=window[1])
    if args.json:
        print(json.dumps(report["coherence"] | {"missing": report["missing"]}, allow_nan=False))
        return 0
    note = " — SYNTHETIC signals" if report["synthetic"] else ""
    for pair, res in report["coherence"].items():
        a, b = (args.files[int(i)] for i in pair.split("-"))
        print(
            f"{a.name} × {b.name}: 1-3 Hz coherence, L = {res['segments']} segments, "
            f"95 % limit {res['limit']:.3f}{note}"
        )
        for muscle in res["muscles"]:
            v = res["band_1_3"][muscle]
            print(f"  {muscle:<4} {v:.3f}{'  *' if v > res['limit'] else ''}")
    for line in report["missing"]:
        print(f"not computed: {line}", file=sys.stderr)
    return 0 if report["coherence"] else 1


def cmd_emulate(args: argparse.Namespace) -> int:
    from physio.emulate import BLOCK_S, EmulatedAmplifier, loopback_config

    loopback_config(Path(tempfile.mkdtemp(prefix="haptinet-lsl-")))
    amps = [EmulatedAmplifier(name, args.seed * 1000 + i) for i, name in enumerate(args.amplifier)]
    for amp in amps:
        amp.start()
        print(
            f"emulating {amp.name!r} (SYNTHETIC signals): " + ", ".join(amp.stream_names),
            flush=True,
        )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    written = {amp.name: 0 for amp in amps}
    started = time.monotonic()
    next_event = started + max(args.event_every, 2 * BLOCK_S + 0.5)
    try:
        while not stop.is_set():
            now = time.monotonic()
            if args.seconds and now - started >= args.seconds:
                break
            if args.event_every > 0 and now >= next_event - 2 * BLOCK_S:
                for amp in amps:
                    amp.event_at(next_event)
                next_event += args.event_every
            for amp in amps:
                while written[amp.name] < len(amp.events_done):
                    stream, stamp = amp.events_done[written[amp.name]]
                    written[amp.name] += 1
                    if args.events_file is not None:
                        with args.events_file.open("a") as f:
                            f.write(json.dumps({"stream": stream, "lsl_time": stamp}) + "\n")
            stop.wait(0.05)
    except KeyboardInterrupt:
        pass
    finally:
        for amp in amps:
            amp.close()
    return 0
