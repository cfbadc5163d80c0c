"""The 1 kHz terminal log of one trial, written as ``trial-<room>-<trial>-slot<k>.npz``.

One row per loop tick that stepped the terminal (game time ≥ 0), appended into one compact
``array.array`` of doubles (a 5-minute trial is 300 k rows; Python lists of floats would take
ten times the memory) and saved with ``np.savez`` — no pickled objects, so ``np.load`` needs no
``allow_pickle``. Files are written by a background thread to a temporary name and renamed, so a
reader polling the directory never sees half a file and the loop never waits for the disk.

Arrays (n rows):

================  =========  =====================================================================
name              dtype      meaning
================  =========  =====================================================================
t_game_s          float64    game time of the tick (server clock − t0)
t_server_s        float64    the tick on the server clock
lateness_s        float64    how late the tick ran against its deadline (catch-up ticks included)
command_n         float64    motor command after the safety layer and the wall-clock slew limit
handle_force_n    float64    measured handle force F_h
x_m, v_m_s        float64    measured handle position and velocity (the proxy P_ii)
box_x_m           float64    the local box replica O_i
link_ok           uint8      1 while the server link (and the network process) is up
stopped           uint8      1 after a STOP
flags             int32      safety flags (``devices.safety.Flag``)
copy_weight       float64    (n, users − 1): weight of each partner's remote terms (0 = faded)
copy_x_m          float64    (n, users − 1): each partner's compensated proxy copy as rendered
                             (the predictor's x̂ of P_ji; what ``haptinet replay`` checks against)
partner_slots     int32      (users − 1,): the partner slot of each copy_weight / copy_x_m column
rx                float64    (m, 4), one row per partner packet handed to the terminal: the game
                             time of the tick that took it, the partner's slot, the packet's seq
                             (the live arrivals, which ``haptinet replay`` rebuilds from records),
                             and the game time the ILMP's guard judged its age at (when the
                             network process read it, ``devices.agent.partner_plans``; the tick's
                             time when the loop observed it itself)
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
import struct
import threading
from array import array
from pathlib import Path
from typing import Any

import numpy as np


def log_name(room: str, trial: int, slot: int) -> str:
    safe_room = re.sub(r"[^A-Za-z0-9_.-]", "_", room) or "room"
    return f"trial-{safe_room}-{trial}-slot{slot}.npz"


#: Columns of a row, in the order :meth:`TrialRecorder.add` takes them (copy_weight, then copy_x_m
#: follow, one per partner each).
_COLUMNS = (
    "t_game_s",
    "t_server_s",
    "lateness_s",
    "command_n",
    "handle_force_n",
    "x_m",
    "v_m_s",
    "box_x_m",
    "link_ok",
    "stopped",
    "flags",
)
_FLOAT_COLUMNS = _COLUMNS[:8]
_WEIGHTS_AT = len(_COLUMNS)


class TrialRecorder:
    """The rows of one trial, appended once per tick into one interleaved float64 array.

    One row is one ``struct`` pack of its doubles and one copy into the array, instead of an
    append per column. The flags and the two booleans are small integers, exact as doubles;
    :meth:`arrays` hands every column out with the dtype of the table above.
    """

    def __init__(self, n_partners: int, meta: dict[str, Any]) -> None:
        self.n_partners = n_partners
        self.meta = dict(meta)
        self._width = _WEIGHTS_AT + 2 * n_partners
        self._rows = array("d")
        # A row's doubles packed in one C call, then copied in. ``array.fromlist`` would convert
        # each item through the generic argument parser (``PyArg_Parse(item, "d")``, ~200 CPU
        # instructions an item); ``struct`` reads the same doubles with ``PyFloat_AsDouble``.
        # Native ("@": byte order, size and alignment, which puts no padding between doubles):
        # the array's own layout, and the C conversion that is a plain copy.
        self._pack = struct.Struct(f"@{self._width}d").pack
        # (t_game_s, slot, seq, judged_s) per packet taken: ~100 Hz per partner
        self._rx = array("d")

    def __len__(self) -> int:
        return len(self._rows) // self._width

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
        copy_x_m: list[float],
    ) -> None:
        self._rows.frombytes(
            self._pack(
                t_game_s,
                t_server_s,
                lateness_s,
                command_n,
                handle_force_n,
                x_m,
                v_m_s,
                box_x_m,
                link_ok,
                stopped,
                flags,
                *copy_weight,
                *copy_x_m,
            )
        )

    def received(self, t_game_s: float, slot: int, seq: int, judged_s: float) -> None:
        """A partner's packet was handed to the terminal on the tick at ``t_game_s``; its age
        was judged at game time ``judged_s`` (the ILMP's guard; docs/design.md, "Where the
        ILMP's network runs")."""
        self._rx.extend((t_game_s, slot, seq, judged_s))

    def arrays(self) -> dict[str, np.ndarray]:
        n = len(self)
        rows = np.frombuffer(self._rows, dtype=np.float64, count=n * self._width).reshape(
            n, self._width
        )
        out: dict[str, np.ndarray] = {
            name: rows[:, i].copy() for i, name in enumerate(_FLOAT_COLUMNS)
        }
        out["link_ok"] = rows[:, 8].astype(np.uint8)
        out["stopped"] = rows[:, 9].astype(np.uint8)
        out["flags"] = rows[:, 10].astype(np.int32)
        k = self.n_partners
        out["copy_weight"] = rows[:, _WEIGHTS_AT : _WEIGHTS_AT + k].copy()
        out["copy_x_m"] = rows[:, _WEIGHTS_AT + k :].copy()
        out["rx"] = np.array(self._rx, dtype=np.float64).reshape(-1, 4)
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
