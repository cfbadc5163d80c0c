"""``python -m haptinet``."""

from haptinet.cli import main

raise SystemExit(main())
