"""The 1 kHz terminal log of one trial, written as ``trial-<room>-<trial>-slot<k>.npz``.

One row per loop tick that stepped the terminal (game time ≥ 0), appended into compact
``array.array`` columns (a 5-minute trial is 300 k rows; Python lists of floats would take ten
times the memory) and saved with ``np.savez`` — no pickled objects, so ``np.load`` needs no
``allow_pickle``. Files are written by a background thread to a temporary name and renamed, so a
reader polling the directory never sees half a file and the loop never waits for the disk.

Arrays (n rows):

================  =========  =====================================================================
name              dtype      meaning
================  =========  =====================================================================
t_game_s          float64    game time of the tick (server clock − t0)
t_server_s        float64    the tick on the server clock
lateness_s        float64    how late the tick ran against its deadline (catch-up ticks included)
command_n         float64    motor command after the safety layer
handle_force_n    float64    measured handle force F_h
x_m, v_m_s        float64    measured handle position and velocity (the proxy P_ii)
box_x_m           float64    the local box replica O_i
link_ok           uint8      1 while the server link (and the network process) is up
stopped           uint8      1 after a STOP
flags             int32      safety flags (``devices.safety.Flag``)
copy_weight       float64    (n, users − 1): weight of each partner's remote terms (0 = faded)
partner_slots     int32      (users − 1,): the partner slot of each copy_weight column
================  =========  =====================================================================

Scalars: room, trial, slot, users, condition, predictor, trajectory, device (str); t0_s,
seconds, resistance_n, x0_m (float); trajectory_seed (int); end_reason (str): the server's
``end`` reason (complete, stopped, paused, aborted), or why it ended here — ``complete`` (game
time reached ``seconds``), ``link_lost`` (reconnected, but the server did not resume it),
``superseded`` (another trial started), ``exit`` (told to stop), ``parent_gone`` (the network
process died), ``error``.

A trial re-joined after it had ended here gets ``-part2`` (``-part3``, …) before ``.npz``.
"""

from __future__ import annotations

import os
import re
import threading
from array import array
from pathlib import Path
from typing import Any

import numpy as np


def log_name(room: str, trial: int, slot: int) -> str:
    safe_room = re.sub(r"[^A-Za-z0-9_.-]", "_", room) or "room"
    return f"trial-{safe_room}-{trial}-slot{slot}.npz"


class TrialRecorder:
    def __init__(self, n_partners: int, meta: dict[str, Any]) -> None:
        self.n_partners = n_partners
        self.meta = dict(meta)
        self.t_game_s = array("d")
        self.t_server_s = array("d")
        self.lateness_s = array("d")
        self.command_n = array("d")
        self.handle_force_n = array("d")
        self.x_m = array("d")
        self.v_m_s = array("d")
        self.box_x_m = array("d")
        self.link_ok = array("B")
        self.stopped = array("B")
        self.flags = array("i")
        self.copy_weight = array("d")

    def __len__(self) -> int:
        return len(self.t_game_s)

    def add(
        self,
        t_game_s: float,
        t_server_s: float,
        lateness_s: float,
        command_n: float,
        handle_force_n: float,
        x_m: float,
        v_m_s: float,
        box_x_m: float,
        link_ok: bool,
        stopped: bool,
        flags: int,
        copy_weight: list[float],
    ) -> None:
        self.t_game_s.append(t_game_s)
        self.t_server_s.append(t_server_s)
        self.lateness_s.append(lateness_s)
        self.command_n.append(command_n)
        self.handle_force_n.append(handle_force_n)
        self.x_m.append(x_m)
        self.v_m_s.append(v_m_s)
        self.box_x_m.append(box_x_m)
        self.link_ok.append(1 if link_ok else 0)
        self.stopped.append(1 if stopped else 0)
        self.flags.append(flags)
        self.copy_weight.extend(copy_weight)

    def arrays(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {
            "t_game_s": np.frombuffer(self.t_game_s, dtype=np.float64).copy(),
            "t_server_s": np.frombuffer(self.t_server_s, dtype=np.float64).copy(),
            "lateness_s": np.frombuffer(self.lateness_s, dtype=np.float64).copy(),
            "command_n": np.frombuffer(self.command_n, dtype=np.float64).copy(),
            "handle_force_n": np.frombuffer(self.handle_force_n, dtype=np.float64).copy(),
            "x_m": np.frombuffer(self.x_m, dtype=np.float64).copy(),
            "v_m_s": np.frombuffer(self.v_m_s, dtype=np.float64).copy(),
            "box_x_m": np.frombuffer(self.box_x_m, dtype=np.float64).copy(),
            "link_ok": np.frombuffer(self.link_ok, dtype=np.uint8).copy(),
            "stopped": np.frombuffer(self.stopped, dtype=np.uint8).copy(),
            "flags": np.asarray(self.flags, dtype=np.int32),
            "copy_weight": np.frombuffer(self.copy_weight, dtype=np.float64)
            .copy()
            .reshape(len(self), self.n_partners),
        }
        for key, value in self.meta.items():
            out[key] = np.asarray(value)
        return out


class LogWriter:
    """Saves recorders in background threads; :meth:`join` waits for all of them (at exit)."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self._threads: list[threading.Thread] = []
        self.errors: list[str] = []
        self.written: list[Path] = []

    def path_for(self, room: str, trial: int, slot: int) -> Path:
        path = self.directory / log_name(room, trial, slot)
        if path.exists() or any(p == path for p in self.written):
            # A trial re-joined after it had ended locally: keep both parts.
            stem = path.name[: -len(".npz")]
            n = 2
            while (self.directory / f"{stem}-part{n}.npz").exists():
                n += 1
            path = self.directory / f"{stem}-part{n}.npz"
        return path

    def save(self, recorder: TrialRecorder, path: Path, *, wait: bool = False) -> None:
        self.written.append(path)
        arrays = recorder.arrays()  # copied now: the thread never touches live columns
        t = threading.Thread(target=self._write, args=(arrays, path), daemon=False)
        t.start()
        self._threads = [x for x in self._threads if x.is_alive()]
        self._threads.append(t)
        if wait:
            t.join()

    def join(self) -> None:
        for t in self._threads:
            t.join()
        self._threads.clear()

    def _write(self, arrays: dict[str, np.ndarray], path: Path) -> None:
        tmp = path.with_name(path.name + ".tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)  # type: ignore[arg-type]
            os.replace(tmp, path)
        except OSError as exc:
            self.errors.append(f"could not write {path}: {exc}")
