"""Store: the records' whole API, the stores by job put together on one backend."""

from __future__ import annotations

from server.records.access import AccessRecords
from server.records.audit import AuditRecords
from server.records.devices import DeviceRecords
from server.records.erasure import ErasureRecords
from server.records.export import ExportRecords
from server.records.people import PeopleRecords
from server.records.physio import PhysioRecords
from server.records.progress import ProgressRecords
from server.records.questionnaires import QuestionnaireRecords
from server.records.rooms import RoomRecords
from server.records.trials import TrialRecords


class Store(
    PeopleRecords,
    RoomRecords,
    ProgressRecords,
    TrialRecords,
    DeviceRecords,
    ExportRecords,
    QuestionnaireRecords,
    AuditRecords,
    ErasureRecords,
    AccessRecords,
    PhysioRecords,
):
    """The records in one database, schema upgraded on open: ``Store(path)`` for a SQLite file
    (or ``":memory:"``); server.cluster.pg_records.PgStore for PostgreSQL.

    Errors: RecordsError carries a human message for anything the caller got wrong (a taken
    username, an unknown patient code, a malformed value). Faults of the database itself (disk
    full, I/O errors, a lost connection) propagate as the driver's own errors, so they are not
    mistaken for bad input.
    """
