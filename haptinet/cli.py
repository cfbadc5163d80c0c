"""The one ``haptinet`` command: composes serve, agent, user, sim, bench, dataset, train, demo."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from devices.argtypes import non_negative_float, positive_float
from game.conditions import Condition
from game.deadband import DeadbandParams
from game.latency import LinkProfile, parse_profile
from game.params import RESISTANCE_LEVELS_N

EPILOG = """\
examples:
  haptinet sim --condition haptic --users 3 --resistance 10 --predictor cvmp --delay-ms 30 \\
               --seconds 20 --seed 1 --json
  haptinet bench consistency        # Fig. 1B: force rendering with 1, 2, 3 users
  haptinet bench latency            # Fig. 3D-F: NMP vs CVMP at 0/10/30/50 ms
  haptinet bench speed              # CPU per terminal tick, virtual-time speed-up
  haptinet demo                     # server + 3 simulated terminals, trials in a loop
  haptinet serve --data-dir DIR     # the game server on 127.0.0.1:8080
  haptinet user add NAME            # the first therapist account
  haptinet agent --token TOKEN      # one terminal (simulated by default)
  haptinet doctor                   # is this PC ready to drive a real robot terminal?
  haptinet replay TRIAL_ID --records DIR/haptinet.sqlite   # every predictor on a recorded trial
"""


def _condition(text: str) -> Condition:
    try:
        return Condition.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _link(text: str) -> LinkProfile:
    try:
        return parse_profile(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_trial_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("trial")
    g.add_argument(
        "--condition",
        type=_condition,
        default=Condition.HAPTIC,
        help="solo | visual | haptic (default: haptic)",
    )
    g.add_argument("--users", type=int, default=3, help="terminals in the room (default: 3)")
    g.add_argument(
        "--resistance",
        type=non_negative_float,
        default=10.0,
        metavar="N",
        help=f"task resistance R in N; the paper's levels are {RESISTANCE_LEVELS_N} (default: 10)",
    )
    g.add_argument("--predictor", default="cvmp", help="nmp | cvmp | ilmp (default: cvmp)")
    g.add_argument(
        "--model",
        type=Path,
        default=None,
        help="ILMP model file (default: the shipped predictors/models/ilmp_default.npz)",
    )
    g.add_argument(
        "--seconds", type=positive_float, default=20.0, help="trial length (default: 20)"
    )
    g.add_argument("--seed", type=int, default=1, help="root seed of everything (default: 1)")
    g.add_argument("--population-seed", type=int, default=None, help="draw the people with it")
    g.add_argument("--trajectory-seed", type=int, default=None, help="draw the target with it")
    g.add_argument(
        "--population", choices=("healthy", "patient"), default="healthy", help="who plays"
    )
    g.add_argument(
        "--trajectory",
        choices=("multisine", "strokes"),
        default="multisine",
        help="target: the game's multi-sine, or steady strokes (the force benchmark's)",
    )
    g.add_argument(
        "--channel",
        choices=("gain", "passivity"),
        default="gain",
        help="the remote couplings under long delay: gain = turned down by (50 ms/t_d)² beyond "
        "50 ms; passivity = the paper's gains held passive by the time-domain passivity layer "
        "(default: gain)",
    )
    g.add_argument(
        "--deadband",
        type=_deadband_k,
        nargs="?",
        const="room",
        default=None,
        metavar="K",
        help="a perceptual deadband on the state stream: send a state only when a partner could "
        "feel the change; a state at least every 50 ms. Alone: a room's thresholds for the "
        "predictor (ILMP: Weber fraction 0.25 and 1.5 N; CVMP, NMP: 0.1 and 0.3 N), as does "
        "K = room; a number K: Weber fraction K and 0.3 N",
    )
    n = p.add_argument_group("network (emulated, per directed link)")
    n.add_argument("--delay-ms", type=non_negative_float, default=None, help="constant delay")
    n.add_argument("--jitter-ms", type=non_negative_float, default=None, help="delay SD")
    n.add_argument("--loss", type=non_negative_float, default=None, help="loss probability")
    n.add_argument(
        "--link",
        type=_link,
        default=None,
        metavar="PROFILE",
        help="a named profile (0ms, 10ms, 30ms, 50ms, 100ms, intercity-ab|ac|bc) "
        "or delay=30,jitter=2,loss=0.01; --delay-ms/--jitter-ms/--loss override its fields",
    )


def _deadband_k(text: str) -> float | str:
    """``--deadband``'s value: a Weber fraction, or ``room`` (what it means given alone)."""
    if text == "room":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a Weber fraction or 'room', not {text!r}") from None


def _deadband(value: float | str | None, predictor: str) -> DeadbandParams | None:
    if value is None:
        return None
    if value == "room":  # --deadband alone: what a room with this predictor runs
        return DeadbandParams.for_predictor(predictor)
    return DeadbandParams(k=float(value))


def trial_config_from_args(args: argparse.Namespace) -> Any:
    from dataclasses import replace

    from devices.headless import TrialConfig
    from predictors.model_file import ModelFileError
    from predictors.registry import check_predictor, load_bundle

    try:
        if check_predictor(args.predictor) == "ilmp":
            load_bundle(args.model)
    except (ValueError, ModelFileError) as exc:
        raise SystemExit(f"haptinet: {exc}") from None
    link: LinkProfile = args.link or LinkProfile()
    if args.delay_ms is not None:
        link = replace(link, delay_ms=args.delay_ms)
    if args.jitter_ms is not None:
        link = replace(link, jitter_ms=args.jitter_ms)
    if args.loss is not None:
        if args.loss > 1:
            raise SystemExit("haptinet: --loss is a probability in [0, 1]")
        link = replace(link, loss=args.loss)
    users = args.users
    condition = args.condition
    if condition is Condition.SOLO and users != 1:
        if users != 3:  # 3 is the default; anything else was asked for explicitly
            raise SystemExit("haptinet: the solo condition has exactly one user (--users 1)")
        users = 1
    try:
        return TrialConfig(
            condition=condition,
            users=users,
            resistance_n=args.resistance,
            predictor=args.predictor.lower(),
            link=link,
            seconds=args.seconds,
            seed=args.seed,
            population_seed=args.population_seed,
            trajectory_seed=args.trajectory_seed,
            population=args.population,
            trajectory=args.trajectory,
            model_path=str(args.model) if getattr(args, "model", None) else None,
            channel=getattr(args, "channel", "gain"),
            deadband=_deadband(getattr(args, "deadband", None), args.predictor.lower()),
        )  # fmt: skip
    except ValueError as exc:
        raise SystemExit(f"haptinet: {exc}") from None


def cmd_sim(args: argparse.Namespace) -> int:
    from devices.headless import run_trial
    from harness.progress import ProgressLine

    config = trial_config_from_args(args)
    progress = None if args.json else ProgressLine("sim")
    result = run_trial(config, progress=progress)
    if args.json:
        sys.stdout.write(json.dumps(result.metrics, sort_keys=True) + "\n")
    else:
        sys.stdout.write(format_summary(result.metrics))
    return 0


def format_summary(m: dict[str, Any]) -> str:
    c = m["config"]
    link = c["link"]
    lines = [
        f"{c['condition']} · {c['users']} user(s) · R = {c['resistance_n']:g} N · "
        f"{c['predictor']} · delay {link['delay_ms']:g} ms (jitter {link['jitter_ms']:g}, "
        f"loss {link['loss']:g}) · {c['seconds']:g} s · seed {c['seed']}",
        f"  score                {m['score']:8.1f}   ({m['caught']}/{m['dropped']} caught)",
        f"  tracking MAE         {m['tracking_mae_cm']:8.2f} cm",
        "  applied force |F_h|  " + "  ".join(f"{f:6.2f}" for f in m["applied_force_n"]) + " N",
        f"  resultant |ΣF_h|     {m['resultant_force_n']:8.2f} N"
        f"   (steady strokes: {_fmt(m['steady_resultant_force_n'], '.2f')} N, "
        f"error vs R {_fmt(m['force_error_vs_target_pct'], '.1f')} %)",
    ]
    if m["position_error_mm"] is not None:
        lines.append(
            f"  remote-copy error    {m['position_error_mm']:8.2f} mm"
            f"   (reversal overshoot {m['reversal_overshoot_mm']:.2f} mm)"
        )
    if m["normalised_effort"] is not None:
        lines.append(
            "  normalised effort    " + "  ".join(f"{e:6.2f}" for e in m["normalised_effort"])
        )
    lines.append(f"  max rendered force   {m['max_rendered_force_n']:8.2f} N")
    return "\n".join(lines) + "\n"


def _fmt(value: Any, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="haptinet",
        description="HaptiNet: networked haptic robots for cooperative rehabilitation.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version="haptinet 0.1.0")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p_sim = sub.add_parser(
        "sim",
        help="run one headless trial in virtual time and print its metrics",
        description="Run one trial of simulated people on simulated robots in virtual time. "
        "Deterministic: the same arguments give byte-identical --json output.",
    )
    add_trial_arguments(p_sim)
    p_sim.add_argument("--json", action="store_true", help="print one JSON object of metrics")
    p_sim.set_defaults(func=cmd_sim)

    from bench.cli import add_bench_parser, add_loadtest_parser
    from haptinet.training import add_parsers as add_training_parsers

    add_bench_parser(sub)
    add_loadtest_parser(sub)
    from bench.soak import add_parser as add_soak_parser

    add_soak_parser(sub)
    add_training_parsers(sub)
    sub.choices["dataset"].add_argument(
        "--from-records",
        type=Path,
        metavar="PATH",
        help="instead: recorded networked trials of the records file PATH (with --trials IDS, "
        "a comma list of trial ids; default every complete trial) and --out",
    )

    from haptinet.replay import add_parser as add_replay_parser

    add_replay_parser(sub)
    from haptinet.physio_cli import add_parser as add_physio_parser

    add_physio_parser(sub)

    from server.cli import (
        cmd_backup,
        cmd_records,
        cmd_restore,
        cmd_serve,
        cmd_user,
        configure_backup,
        configure_records,
        configure_restore,
        configure_serve,
        configure_user,
    )

    p_serve = sub.add_parser(
        "serve",
        help="run the game server (rooms, relay, referee, records, API)",
        description="The HaptiNet game server: hosts rooms, relays terminal states with the "
        "room's emulated latency, referees the game, writes the records (SQLite) and serves the "
        "JSON API and the WebSocket endpoints. Binds 127.0.0.1 unless --host says otherwise.",
    )
    configure_serve(p_serve)
    p_serve.set_defaults(func=cmd_serve)
    p_user = sub.add_parser(
        "user",
        help="manage therapist accounts (haptinet user add NAME)",
        description="Therapist accounts: passwords are stored only as scrypt hashes.",
    )
    configure_user(p_user)
    p_user.set_defaults(func=cmd_user)
    p_backup = sub.add_parser(
        "backup",
        help="copy the records while the server runs (SQLite's online backup)",
        description="Copies the server's SQLite records to one self-contained file while the "
        "server runs and writes: every trial ended by then, whole, and a trial in progress as far "
        "as it was saved. The copy is checked before it is kept. PostgreSQL records: pg_dump "
        "(docs/deploy.md).",
    )
    configure_backup(p_backup)
    p_backup.set_defaults(func=cmd_backup)
    p_restore = sub.add_parser(
        "restore",
        help="put a backup in place of the records (the server stopped)",
        description="Checks a backup and puts it in place of the data directory's records, "
        "keeping the records it replaces beside them. Refuses while the server (or anything) "
        "has the records open. A trial that was running when the backup was taken is reopened "
        "by the next server start, as after a crash.",
    )
    configure_restore(p_restore)
    p_restore.set_defaults(func=cmd_restore)
    p_records = sub.add_parser(
        "records",
        help="patient data: erase a patient, purge old 100 Hz logs (retention)",
        description="Data protection on the server's records: erase-patient, purge-logs.",
    )
    configure_records(p_records)
    p_records.set_defaults(func=cmd_records)

    from devices.agent.cli import configure_parser as configure_agent
    from devices.agent.cli import main as agent_main

    p_agent = sub.add_parser(
        "agent",
        help="run the device agent of one robot terminal (real or simulated)",
        description="The device agent: connects one robot terminal to a server room with its "
        "join token and runs the 1 kHz haptic loop in its own process.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    configure_agent(p_agent)
    p_agent.set_defaults(func=agent_main)

    from devices.doctor import configure_parser as configure_doctor
    from devices.doctor import main as doctor_main

    p_doctor = sub.add_parser(
        "doctor",
        help="readiness check of a terminal PC: timer latency, loop cost, real-time rights",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    configure_doctor(p_doctor)
    p_doctor.set_defaults(func=doctor_main)

    p_device = sub.add_parser(
        "device",
        help="robot boards over USB serial: probe, calibrate, check, jog, emulate",
        description="Commissioning of a robot terminal's board (docs/device-protocol.md), in "
        "the order a technician runs them: probe (what is it, moves nothing), calibrate "
        "(travel, force sensor, friction; saved per serial number), check (the conformance "
        "report), jog (move the handle gently). 'emulate' opens a pseudo-terminal and behaves "
        "like a real board on it (its path is the first line printed; 'haptinet device "
        "emulate --help' lists the fault knobs).",
    )
    device_sub = p_device.add_subparsers(dest="device_command", metavar="DEVICE_COMMAND")
    # Listed for --help; main() hands 'device emulate ...' to the emulator before parsing.
    device_sub.add_parser("emulate", help="a board emulator on a pseudo-terminal")
    from devices.serial.cli import configure_parser as configure_device

    configure_device(device_sub)

    p_demo = sub.add_parser(
        "demo",
        help="the main job: a server and simulated terminals in a haptic co-op room",
        description="Starts the server on 127.0.0.1, a therapist login, and three simulated "
        "device agents (separate processes) in a haptic co-op room with the ILMP over the "
        "paper's emulated intercity links; trials run in a loop until Ctrl-C. It first measures "
        "what one terminal's 1 kHz tick costs on this PC and runs two agents if three would not "
        "fit; while trials run it says on screen when a terminal's loop or link falls behind "
        "(and steps down to two if most of a trial was behind). --headless runs the old "
        "virtual-time session instead (no network).",
    )
    p_demo.add_argument("--seconds", type=positive_float, default=20.0, help="per trial")
    p_demo.add_argument("--seed", type=int, default=1)
    p_demo.add_argument("--port", type=int, default=8080, help="server port (default 8080)")
    p_demo.add_argument(
        "--data-dir", type=Path, default=Path("data/demo"), help="records (default data/demo)"
    )
    p_demo.add_argument("--trials", type=int, default=0, help="stop after N trials (0: loop)")
    p_demo.add_argument(
        "--agents",
        type=int,
        choices=(2, 3),
        default=None,
        help="run exactly this many simulated terminals (default: 3 if this PC can carry them, "
        "measured at start and while trials run; else fewer, said on screen)",
    )
    p_demo.add_argument(
        "--headless", action="store_true", help="virtual-time session without network"
    )
    p_demo.set_defaults(func=cmd_demo)
    return parser


def cmd_demo(args: argparse.Namespace) -> int:
    if args.headless:
        from haptinet.demo import run_demo

        return run_demo(seconds=args.seconds, seed=args.seed)
    from haptinet.netdemo import run_network_demo

    return run_network_demo(
        seconds=args.seconds,
        seed=args.seed,
        port=args.port,
        data_dir=args.data_dir,
        trials=args.trials,
        agents=args.agents,
    )


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    if args_list[:2] == ["device", "emulate"]:
        # The emulator owns its whole command line (--help included): argparse would take
        # options meant for it as the top level's.
        from devices.serial.emulator import main as emulate

        return emulate(args_list[2:], prog="haptinet device emulate")
    if args_list[:1] == ["dataset"] and any(
        a == "--from-records" or a.startswith("--from-records=") for a in args_list[1:]
    ):
        # From records, --trials names trial ids (simulated recording counts them): its own parser.
        from haptinet.recording import records_dataset_main

        return records_dataset_main(args_list[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    result: int = args.func(args)
    return result


if __name__ == "__main__":
    raise SystemExit(main())
