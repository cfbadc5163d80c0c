"""Which hardware rendered each slot's forces in a trial (schema v3): a real robot's model,
serial number, firmware and calibration date, or the simulated terminal's own description.

The agent says so when its device is armed, which for a trial's first start is during the
countdown, after the trial was recorded as running; so it is its own record, set (or replaced)
while the trial runs, not a field of :meth:`~server.records.trials.TrialRecords.start_trial`.
"""

from __future__ import annotations

from server.records import validation as v
from server.records.backend import upsert
from server.records.core import StoreCore
from server.records.model import RecordsError, TrialDevice

#: The CSV columns that name the hardware (trial log: per row's slot; patient CSV: per trial).
DEVICE_CSV_COLUMNS: tuple[str, ...] = (
    "device_id",
    "device_serial",
    "device_firmware",
    "device_calibrated",
)


class DeviceRecords(StoreCore):
    def set_trial_device(self, trial_id: int, device: TrialDevice) -> None:
        """Record (or replace) the hardware of ``device.slot`` in ``trial_id``."""
        slot = v.as_int(device.slot, "slot")
        texts = [
            v.as_text(value, what, v.MAX_ID_CHARS, empty_ok=True)
            for value, what in (
                (device.device_id, "device_id"),
                (device.serial_number, "serial_number"),
                (device.firmware, "firmware"),
                (device.calibrated, "calibrated"),
            )
        ]
        if not texts[0]:
            raise RecordsError("a device needs its device_id (the model, or 'sim')")
        with self._tx(write=True) as c:
            users = self._trial_users(c, trial_id)
            if not 0 <= slot < users:
                raise RecordsError(f"trial {trial_id} has slots 0–{users - 1}, not {slot}")
            upsert(
                c,
                "trial_devices",
                "trial_id, slot",
                {
                    "trial_id": trial_id,
                    "slot": slot,
                    "device_id": texts[0],
                    "serial_number": texts[1],
                    "firmware": texts[2],
                    "calibrated": texts[3],
                },
            )

    def trial_devices(self, trial_id: int) -> dict[int, TrialDevice]:
        """The hardware of each slot of ``trial_id`` that said which it was, by slot."""
        with self._tx() as c:
            self._trial_users(c, trial_id)
            rows = c.execute(
                "SELECT slot, device_id, serial_number, firmware, calibrated FROM trial_devices"
                f" WHERE trial_id = {c.placeholder} ORDER BY slot",
                (trial_id,),
            ).fetchall()
        return {int(r[0]): TrialDevice(int(r[0]), *map(str, r[1:])) for r in rows}


def device_cells(device: TrialDevice | None) -> list[str]:
    """The DEVICE_CSV_COLUMNS cells of one slot ("" each when it never said)."""
    if device is None:
        return [""] * len(DEVICE_CSV_COLUMNS)
    return [device.device_id, device.serial_number, device.firmware, device.calibrated]
