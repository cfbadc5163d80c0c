"""A baseline revision of this repository, checked out beside the working tree for one benchmark
run, so that "before" and "after" are measured on the same machine in the same hour (the VM's
speed varies up to ~5x from day to day: figures from different days are not comparable)."""

from __future__ import annotations

import contextlib
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Final

REPO: Final = Path(__file__).resolve().parent.parent


def git(*args: str, cwd: Path = REPO) -> str:
    """``git args…`` in the repository; its stdout, stripped. RuntimeError with git's message."""
    r = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=120)
    if r.returncode != 0:
        raise RuntimeError(f"git {' '.join(args)} failed: {r.stderr.strip() or r.stdout.strip()}")
    return r.stdout.strip()


@contextlib.contextmanager
def worktree(rev: str, command: str) -> Iterator[tuple[Path, str]]:
    """A detached git worktree of ``rev`` in a temporary directory and its full commit hash,
    removed afterwards. ``command`` names the benchmark in the error for a revision that is not
    one of this repository's commits."""
    try:
        commit = git("rev-parse", "--verify", f"{rev}^{{commit}}")
    except RuntimeError:
        raise SystemExit(
            f"{command}: --baseline {rev!r} is not a commit of this repository "
            "(give a hash, tag or branch; `git log --oneline` lists them)"
        ) from None
    with tempfile.TemporaryDirectory(prefix="haptinet-bench-base-") as tmp:
        path = Path(tmp) / "tree"
        git("worktree", "add", "--detach", str(path), commit)
        try:
            yield path, commit
        finally:
            with contextlib.suppress(RuntimeError):
                git("worktree", "remove", "--force", str(path))
            with contextlib.suppress(RuntimeError):
                git("worktree", "prune")


def head_commit() -> tuple[str, bool]:
    """The working tree's commit and whether tracked files differ from it."""
    commit = git("rev-parse", "HEAD")
    dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    return commit, dirty
