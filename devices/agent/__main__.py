"""``python -m devices.agent``: the device agent without the ``haptinet`` umbrella command."""

from __future__ import annotations

import argparse
import sys

from devices.agent.cli import configure_parser, main


def entry(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m devices.agent")
    configure_parser(parser)
    return main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(entry())
