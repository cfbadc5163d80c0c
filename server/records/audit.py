"""The audit log (schema version 7): who did what, when, from where, and what was answered.

One row per state-changing request and per export (server.audit writes them), and per account
change made on the command line. Rows are only ever appended; nothing in the server edits or
deletes one (erasing a patient keeps its audit rows, which hold only the pseudonymous code).
"""

from __future__ import annotations

import csv
import io

from server.records import validation as v
from server.records.backend import marks
from server.records.core import StoreCore
from server.records.model import AuditEntry

_COLUMNS = "t_s, actor, action, target, address, status, detail"
#: The CSV's header: the stored columns, the row's number first.
AUDIT_CSV_COLUMNS: tuple[str, ...] = ("id", *(c.strip() for c in _COLUMNS.split(",")))


class AuditRecords(StoreCore):
    def add_audit(self, entry: AuditEntry) -> int:
        """Append ``entry``; its id."""
        t_s = v.as_real(entry.t_s, "t_s")
        fields = [
            v.as_text(x, name, v.MAX_TEXT_CHARS, empty_ok=True)
            for x, name in (
                (entry.actor, "actor"),
                (entry.action, "action"),
                (entry.target, "target"),
                (entry.address, "address"),
            )
        ]
        detail = v.as_text(entry.detail, "detail", v.MAX_TEXT_CHARS, empty_ok=True)
        with self._tx(write=True) as c:
            return c.insert_returning_id(
                f"INSERT INTO audit ({_COLUMNS}) VALUES ({marks(c, 7)})",
                (t_s, *fields, int(entry.status), detail),
            )

    def list_audit(
        self, since_s: float | None = None, until_s: float | None = None, limit: int = 1000
    ) -> list[AuditEntry]:
        """Entries from ``since_s`` to ``until_s`` (both optional), newest first, at most
        ``limit``."""
        where, params = [], []
        with self._tx() as c:
            p = c.placeholder
            if since_s is not None:
                where.append(f"t_s >= {p}")
                params.append(v.as_real(since_s, "since_s"))
            if until_s is not None:
                where.append(f"t_s <= {p}")
                params.append(v.as_real(until_s, "until_s"))
            clause = f" WHERE {' AND '.join(where)}" if where else ""
            rows = c.execute(
                f"SELECT id, {_COLUMNS} FROM audit{clause} ORDER BY t_s DESC, id DESC"
                f" LIMIT {max(0, int(limit))}",
                params,
            ).fetchall()
        return [
            AuditEntry(t, a, act, tg, ad, int(st), d, int(i))
            for i, t, a, act, tg, ad, st, d in rows
        ]

    def audit_csv(self, since_s: float | None = None, until_s: float | None = None) -> str:
        """The entries as CSV, oldest first (AUDIT_CSV_COLUMNS)."""
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\n")
        w.writerow(AUDIT_CSV_COLUMNS)
        for e in reversed(self.list_audit(since_s, until_s, limit=10**9)):
            w.writerow((e.id, repr(e.t_s), e.actor, e.action, e.target, e.address, e.status,
                        e.detail))  # fmt: skip
        return out.getvalue()
