"""``haptinet serve`` and ``haptinet user …``: the server's command-line face."""

from __future__ import annotations

import argparse
import asyncio
import getpass
import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path

import orjson

from server import auth, physio_files, request_log
from server import backup as backup_mod
from server.app import DEFAULT_HOST, DEFAULT_PORT, open_records, open_store, serve
from server.metrics import read_token
from server.patient_export import patient_export
from server.records import AuditEntry, RecordsError, Store
from server.records.model import ROLES

DEFAULT_DATA_DIR = Path("haptinet-data")


def configure_serve(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--host",
        default=DEFAULT_HOST,
        help=f"address to bind (default {DEFAULT_HOST}: this machine only; give 0.0.0.0 only "
        "behind a firewall and TLS proxy)",
    )
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"default {DEFAULT_PORT}")
    p.add_argument(
        "--data-dir",
        type=Path,
        default=DEFAULT_DATA_DIR,
        help=f"where the SQLite records live (default ./{DEFAULT_DATA_DIR})",
    )
    p.add_argument("--verbose", "-v", action="store_true", help="log every connection")
    p.add_argument(
        "--log-format",
        choices=("text", "json"),
        default="text",
        help="text: a line for a person (default); json: one JSON object per line, each with "
        "the id of the HTTP request it belongs to (X-Request-Id), for a log collector",
    )
    p.add_argument(
        "--event-loop",
        choices=("auto", "uvloop", "asyncio"),
        default="auto",
        help="auto (default): uvloop when it is installed, else asyncio's own; uvloop carries "
        "about a sixth more terminals per process (bench/README.md, loadtest)",
    )
    p.add_argument(
        "--trusted-proxy",
        action="append",
        default=[],
        metavar="ADDR",
        help="a TLS reverse proxy's address (repeatable): from it, X-Forwarded-For/-Proto/-Host "
        "are believed, so the login throttle and the audit see the client's address, the session "
        "cookie is Secure over https and agents' links are wss:// (docs/deploy.md)",
    )
    p.add_argument(
        "--metrics-token-file",
        type=Path,
        default=None,
        metavar="PATH",
        help="serve GET /metrics (Prometheus) to scrapers that send this file's token as "
        "'Authorization: Bearer …' (at least 16 characters; or set HAPTINET_METRICS_TOKEN). "
        "Default: /metrics is off",
    )
    c = p.add_argument_group(
        "cluster (optional; the default is one process with SQLite and no Redis)"
    )
    c.add_argument(
        "--redis-url", default=None, help="join a cluster: room directory in Redis (redis://…)"
    )
    c.add_argument("--node-id", default=None, help="this node's name in the cluster")
    c.add_argument(
        "--public-url",
        default=None,
        help="how browsers and agents reach this node (default http://HOST:PORT)",
    )
    c.add_argument(
        "--records",
        default=None,
        metavar="DSN",
        help="records in PostgreSQL (postgresql://…), shared by the nodes; default SQLite",
    )


def event_loop_factory(choice: str) -> Callable[[], asyncio.AbstractEventLoop] | None:
    """The server's event loop (None: asyncio's default). uvloop's C loop and transports cut the
    server's CPU per relayed packet (every packet is a socket read and two writes); ``auto``
    falls back to asyncio where uvloop is not installed (it is a dependency on Linux)."""
    if choice == "asyncio":
        return None
    try:
        import uvloop
    except ImportError:
        if choice == "uvloop":
            raise SystemExit(
                "haptinet: --event-loop uvloop, but uvloop is not installed (pip install uvloop)"
            ) from None
        return None
    return uvloop.new_event_loop


def cmd_serve(args: argparse.Namespace) -> int:
    loop_factory = event_loop_factory(args.event_loop)
    request_log.configure(logging.INFO if args.verbose else logging.WARNING, args.log_format)
    cluster = None
    if args.redis_url:
        from server.cluster.node import ClusterConfig

        cluster = ClusterConfig(
            args.redis_url,
            args.node_id or f"{args.host}-{args.port}",
            args.public_url or f"http://{args.host}:{args.port}",
        )
    try:
        metrics_token = read_token(args.metrics_token_file)
    except (OSError, ValueError) as exc:
        print(f"haptinet serve: --metrics-token-file: {exc}", file=sys.stderr)
        return 2
    store = open_records(args.data_dir, args.records)
    n_users = store.therapist_count()
    # On shared records another node's trials may be running: only a lone server may assume
    # that every unfinished trial was its own, left by a crash.
    aborted = store.abort_unfinished(time.time()) if cluster is None else []
    store.close()
    if aborted:
        print(f"haptinet: {len(aborted)} trial(s) left running by the last server marked aborted")
    print(f"HaptiNet server on http://{args.host}:{args.port}  (records in {args.data_dir})")
    if n_users == 0:
        print(f"  no therapist account yet: haptinet user add NAME --data-dir {args.data_dir}")
    print("  Ctrl-C stops it: every connected terminal gets STOP first.")
    try:
        with asyncio.Runner(loop_factory=loop_factory) as runner:
            runner.run(
                serve(
                    args.data_dir,
                    args.host,
                    args.port,
                    cluster=cluster,
                    records=args.records,
                    metrics_token=metrics_token,
                    trusted_proxies=args.trusted_proxy,
                )
            )
    except OSError as exc:
        print(
            f"haptinet: cannot listen on {args.host}:{args.port}: {exc.strerror}", file=sys.stderr
        )
        return 1
    except KeyboardInterrupt:
        pass
    return 0


def _data_dir_argument(
    p: argparse.ArgumentParser, what: str = "the server's data directory"
) -> None:
    p.add_argument(
        "--data-dir",
        type=Path,
        default=DEFAULT_DATA_DIR,
        help=f"{what} (default ./{DEFAULT_DATA_DIR})",
    )


def configure_user(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="user_command", metavar="ACTION", required=True)
    for name, helptext in (
        ("add", "create an account (a therapist's, or with --admin an administrator's)"),
        ("passwd", "set an account's password"),
        ("role", "make an account an administrator or a therapist"),
    ):
        q = sub.add_parser(name, help=helptext, description=helptext + "; written to the audit log")
        q.add_argument("username")
        _data_dir_argument(q)
        if name == "role":
            q.add_argument("role", choices=ROLES, help="admin: manages accounts, reads the audit")
            continue
        q.add_argument(
            "--password-stdin",
            action="store_true",
            help="read the password from stdin (scripts) instead of prompting",
        )
        if name == "add":
            q.add_argument(
                "--admin", action="store_true", help="an administrator (accounts, the audit log)"
            )


def _read_password(from_stdin: bool) -> str:
    if from_stdin:
        return sys.stdin.readline().rstrip("\n")
    first = getpass.getpass("password: ")
    if getpass.getpass("again: ") != first:
        raise SystemExit("haptinet: the passwords differ; nothing changed")
    return first


def _audit(store: Store, action: str, target: str, detail: str = "") -> None:
    """The audit entry of a change made on this console: the actor is the operating system's
    user who ran the command, the address ``local``."""
    entry = AuditEntry(
        time.time(), f"cli:{getpass.getuser()}", action, target, "local", 200, detail
    )
    store.add_audit(entry)


def cmd_user(args: argparse.Namespace) -> int:
    hashed = ""
    if args.user_command != "role":
        password = _read_password(args.password_stdin)
        try:
            hashed = auth.hash_password(password)
        except ValueError as exc:
            print(f"haptinet: {exc}; nothing changed", file=sys.stderr)
            return 1
    store = open_store(args.data_dir)
    try:
        if args.user_command == "add":
            role = "admin" if args.admin else "therapist"
            store.add_therapist(args.username, hashed, time.time(), role)
            action, said = "account.create", f"{role} {args.username!r} created in {args.data_dir}"
        elif args.user_command == "passwd":
            store.set_password(args.username, hashed)
            action, said = "account.password", f"password of {args.username!r} changed"
        else:
            store.set_role(args.username, args.role)
            action, said = f"account.role.{args.role}", f"{args.username!r} is now {args.role}"
        _audit(store, action, f"username={args.username}")
        print(said)
    except RecordsError as exc:
        print(f"haptinet: {exc}", file=sys.stderr)
        return 1
    finally:
        store.close()
    return 0


def configure_backup(p: argparse.ArgumentParser) -> None:
    _data_dir_argument(p)
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="the backup file to write (default <data dir>/backups/haptinet-<time>.sqlite; "
        "never overwritten). Copy it off this machine: a backup on the same disk is no backup",
    )


def configure_restore(p: argparse.ArgumentParser) -> None:
    p.add_argument("backup", type=Path, help="a file `haptinet backup` wrote")
    _data_dir_argument(p, "the server's data directory to restore into")


def _said(s: backup_mod.Summary) -> str:
    return (
        f"{s.trials} trials ({s.finished_trials} ended), {s.patients} patients, "
        f"schema v{s.schema_version}, {s.bytes / 1e6:.1f} MB"
    )


def cmd_backup(args: argparse.Namespace) -> int:
    out = args.out or backup_mod.default_backup_path(args.data_dir)
    try:
        summary = backup_mod.backup(args.data_dir / backup_mod.DB_NAME, out)
    except backup_mod.BackupError as exc:
        print(f"haptinet backup: {exc}", file=sys.stderr)
        return 1
    print(f"backed up to {summary.path}: {_said(summary)}")
    return 0


def cmd_restore(args: argparse.Namespace) -> int:
    try:
        summary, kept = backup_mod.restore(args.backup, args.data_dir)
    except backup_mod.BackupError as exc:
        print(f"haptinet restore: {exc}; nothing changed", file=sys.stderr)
        return 1
    print(f"restored {args.backup} into {args.data_dir}: {_said(summary)}")
    if kept is not None:
        print(f"the records it replaced are kept as {kept}")
    return 0


def configure_records(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="records_command", metavar="ACTION", required=True)
    e = sub.add_parser(
        "erase-patient",
        help="erase every record of one patient (cannot be undone; audited)",
        description="Erases one patient's trials (a trial they shared: their slot's part only), "
        "100 Hz logs, questionnaire answers, their code in room configs, and the patient. The "
        "audit log keeps an entry with the code. Take a backup first if the clinic's protocol "
        "asks for one; the backups still hold the patient until they are rotated out.",
    )
    e.add_argument("code", help="the patient's pseudonymous code")
    e.add_argument("--yes", action="store_true", help="do not ask to type the code again")
    pl = sub.add_parser(
        "purge-logs",
        help="retention: remove the 100 Hz logs of old trials, keep their metrics",
        description="Removes the 100 Hz logs and referee frames of trials that ended more than "
        "--older-than days ago; their per-trial metrics, questionnaires and settings stay.",
    )
    pl.add_argument("--older-than", type=float, required=True, metavar="DAYS")
    x = sub.add_parser(
        "export-patient",
        help="everything recorded about one patient, as JSON (an access request; audited)",
        description="Writes the patient, every trial they sat in (settings, metrics, their "
        "slot's hardware and 100 Hz log) and their questionnaire answers as one JSON file.",
    )
    x.add_argument("code", help="the patient's pseudonymous code")
    x.add_argument("--out", type=Path, required=True, help="the JSON file to write")
    for q in (e, pl, x):
        _data_dir_argument(q)


def cmd_records(args: argparse.Namespace) -> int:
    if args.records_command == "erase-patient" and not args.yes:
        typed = input(f"erase every record of {args.code}? type the code again to confirm: ")
        if typed.strip() != args.code:
            print("haptinet: not confirmed; nothing erased", file=sys.stderr)
            return 1
    if args.records_command == "purge-logs" and not args.older_than >= 0:
        print("haptinet: --older-than takes a number of days ≥ 0", file=sys.stderr)
        return 2
    store = open_store(args.data_dir)
    try:
        if args.records_command == "export-patient":
            doc = patient_export(store, args.code)
            args.out.write_bytes(orjson.dumps(doc, option=orjson.OPT_INDENT_2))
            _audit(store, "export.patient_json", f"code={args.code}", str(args.out))
            print(f"{args.code}: {len(doc['trials'])} trials written to {args.out}")
            return 0
        if args.records_command == "erase-patient":
            files = store.patient_physio_paths(args.code)
            erased = store.erase_patient(args.code)
            detail = erased.said()
            removed = physio_files.remove(args.data_dir, files)
            if removed:
                detail += f", {removed} physiological recordings"
            action, target = "patient.erase", f"code={args.code}"
        else:
            trials, rows = store.purge_logs(time.time() - args.older_than * 86400.0)
            detail = f"{trials} trials' logs purged ({rows} rows)"
            action, target = "records.purge_logs", f"older_than_days={args.older_than:g}"
        _audit(store, action, target, detail)
        print(f"{args.code}: {detail}" if action == "patient.erase" else detail)
    except RecordsError as exc:
        print(f"haptinet: {exc}; nothing changed", file=sys.stderr)
        return 1
    finally:
        store.close()
    return 0
