"""``haptinet serve`` and ``haptinet user …``: the server's command-line face."""

from __future__ import annotations

import argparse
import asyncio
import getpass
import logging
import sys
import time
from pathlib import Path

from server import auth
from server.app import DEFAULT_HOST, DEFAULT_PORT, open_store, serve
from server.records import RecordsError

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


def cmd_serve(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    store = open_store(args.data_dir)
    n_users = store.therapist_count()
    aborted = store.abort_unfinished(time.time())
    store.close()
    if aborted:
        print(f"haptinet: {len(aborted)} trial(s) left running by the last server marked aborted")
    print(f"HaptiNet server on http://{args.host}:{args.port}  (records in {args.data_dir})")
    if n_users == 0:
        print(f"  no therapist account yet: haptinet user add NAME --data-dir {args.data_dir}")
    print("  Ctrl-C stops it: every connected terminal gets STOP first.")
    try:
        asyncio.run(serve(args.data_dir, args.host, args.port))
    except OSError as exc:
        print(
            f"haptinet: cannot listen on {args.host}:{args.port}: {exc.strerror}", file=sys.stderr
        )
        return 1
    except KeyboardInterrupt:
        pass
    return 0


def configure_user(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="user_command", metavar="ACTION", required=True)
    for name, helptext in (
        ("add", "create a therapist account"),
        ("passwd", "set a therapist's password"),
    ):
        q = sub.add_parser(name, help=helptext, description=helptext)
        q.add_argument("username")
        q.add_argument(
            "--data-dir",
            type=Path,
            default=DEFAULT_DATA_DIR,
            help=f"the server's data directory (default ./{DEFAULT_DATA_DIR})",
        )
        q.add_argument(
            "--password-stdin",
            action="store_true",
            help="read the password from stdin (scripts) instead of prompting",
        )


def _read_password(from_stdin: bool) -> str:
    if from_stdin:
        return sys.stdin.readline().rstrip("\n")
    first = getpass.getpass("password: ")
    if getpass.getpass("again: ") != first:
        raise SystemExit("haptinet: the passwords differ; nothing changed")
    return first


def cmd_user(args: argparse.Namespace) -> int:
    password = _read_password(args.password_stdin)
    try:
        hashed = auth.hash_password(password)
    except ValueError as exc:
        print(f"haptinet: {exc}; nothing changed", file=sys.stderr)
        return 1
    store = open_store(args.data_dir)
    try:
        if args.user_command == "add":
            store.add_therapist(args.username, hashed, time.time())
            print(f"therapist {args.username!r} created in {args.data_dir}")
        else:
            store.set_password(args.username, hashed)
            print(f"password of {args.username!r} changed")
    except RecordsError as exc:
        print(f"haptinet: {exc}", file=sys.stderr)
        return 1
    finally:
        store.close()
    return 0
