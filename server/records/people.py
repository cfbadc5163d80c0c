"""Therapists, their login sessions, and the pseudonymous patients."""

from __future__ import annotations

from server.records import validation as v
from server.records.backend import marks
from server.records.core import PATIENT_COLUMNS, StoreCore
from server.records.model import ROLES, Patient, RecordsError, Therapist

_THERAPIST_COLUMNS = "id, username, password_hash, created_s, role"


class PeopleRecords(StoreCore):
    # --- therapists and login sessions ----------------------------------------------------------

    def add_therapist(
        self, username: str, password_hash: str, now_s: float, role: str = "therapist"
    ) -> Therapist:
        v.username(username)
        v.as_text(password_hash, "password_hash", v.MAX_TEXT_CHARS)
        created_s = v.as_real(now_s, "now_s")
        _role(role)
        with self._tx(write=True) as c:
            p = c.placeholder
            if c.execute(f"SELECT 1 FROM therapists WHERE username = {p}", (username,)).fetchone():
                raise RecordsError(f"therapist username {username!r} already exists")
            therapist_id = c.insert_returning_id(
                "INSERT INTO therapists (username, password_hash, created_s, role)"
                f" VALUES ({marks(c, 4)})",
                (username, password_hash, created_s, role),
            )
        return Therapist(therapist_id, username, password_hash, created_s, role)

    def set_role(self, username: str, role: str) -> None:
        """Make an account an administrator ("admin") or a therapist ("therapist")."""
        _role(role)
        with self._tx(write=True) as c:
            p = c.placeholder
            cur = c.execute(
                f"UPDATE therapists SET role = {p} WHERE username = {p}", (role, username)
            )
            if cur.rowcount == 0:
                raise RecordsError(f"unknown therapist {username!r}")

    def therapist(self, username: str) -> Therapist | None:
        with self._tx() as c:
            row = c.execute(
                f"SELECT {_THERAPIST_COLUMNS} FROM therapists WHERE username = {c.placeholder}",
                (username,),
            ).fetchone()
        return None if row is None else Therapist(*row)

    def list_therapists(self) -> list[Therapist]:
        """Every account, by username."""
        with self._tx() as c:
            rows = c.execute(
                f"SELECT {_THERAPIST_COLUMNS} FROM therapists ORDER BY username"
            ).fetchall()
        return [Therapist(*row) for row in rows]

    def therapist_count(self) -> int:
        with self._tx() as c:
            row = c.execute("SELECT COUNT(*) FROM therapists").fetchone()
        return int(row[0])

    def set_password(self, username: str, password_hash: str) -> None:
        """Replace a therapist's password hash. Existing sessions stay; see delete_sessions."""
        v.as_text(password_hash, "password_hash", v.MAX_TEXT_CHARS)
        with self._tx(write=True) as c:
            p = c.placeholder
            cur = c.execute(
                f"UPDATE therapists SET password_hash = {p} WHERE username = {p}",
                (password_hash, username),
            )
            if cur.rowcount == 0:
                raise RecordsError(f"unknown therapist {username!r}")

    def add_session(self, token_hash: str, therapist_id: int, expires_s: float) -> None:
        v.token_hash(token_hash)
        expires = v.as_real(expires_s, "expires_s")
        with self._tx(write=True) as c:
            p = c.placeholder
            known = c.execute(f"SELECT 1 FROM therapists WHERE id = {p}", (therapist_id,))
            if not known.fetchone():
                raise RecordsError(f"unknown therapist id {therapist_id}")
            taken = c.execute(f"SELECT 1 FROM sessions WHERE token_hash = {p}", (token_hash,))
            if taken.fetchone():
                raise RecordsError("a session with this token already exists")
            c.execute(
                "INSERT INTO sessions (token_hash, therapist_id, expires_s)"
                f" VALUES ({marks(c, 3)})",
                (token_hash, therapist_id, expires),
            )

    def session(self, token_hash: str, now_s: float) -> Therapist | None:
        """The therapist logged in with this session, or None if unknown or expired."""
        with self._tx() as c:
            p = c.placeholder
            row = c.execute(
                "SELECT t.id, t.username, t.password_hash, t.created_s, t.role"
                " FROM sessions s JOIN therapists t ON t.id = s.therapist_id"
                f" WHERE s.token_hash = {p} AND s.expires_s > {p}",
                (token_hash, now_s),
            ).fetchone()
        return None if row is None else Therapist(*row)

    def delete_session(self, token_hash: str) -> None:
        with self._tx(write=True) as c:
            c.execute(f"DELETE FROM sessions WHERE token_hash = {c.placeholder}", (token_hash,))

    def delete_sessions(self, therapist_id: int) -> int:
        """Log a therapist out everywhere (e.g. after a password change); returns how many."""
        with self._tx(write=True) as c:
            return c.execute(
                f"DELETE FROM sessions WHERE therapist_id = {c.placeholder}", (therapist_id,)
            ).rowcount

    def purge_expired(self, now_s: float) -> int:
        """Delete expired sessions and join tokens; returns how many rows went."""
        with self._tx(write=True) as c:
            p = c.placeholder
            n = c.execute(f"DELETE FROM sessions WHERE expires_s <= {p}", (now_s,)).rowcount
            n += c.execute(f"DELETE FROM tokens WHERE expires_s <= {p}", (now_s,)).rowcount
        return n

    # --- patients -------------------------------------------------------------------------------

    def add_patient(self, code: str, therapist_id: int | None, notes: str, now_s: float) -> Patient:
        v.patient_code(code)
        v.as_text(notes, "notes", v.MAX_TEXT_CHARS, empty_ok=True)
        created_s = v.as_real(now_s, "now_s")
        with self._tx(write=True) as c:
            p = c.placeholder
            if c.execute(f"SELECT 1 FROM patients WHERE code = {p}", (code,)).fetchone():
                raise RecordsError(f"patient code {code!r} already exists")
            self._check_therapist(c, therapist_id)
            patient_id = c.insert_returning_id(
                "INSERT INTO patients (code, therapist_id, notes, created_s)"
                f" VALUES ({marks(c, 4)})",
                (code, therapist_id, notes, created_s),
            )
        return Patient(patient_id, code, therapist_id, notes, created_s)

    def update_patient(self, code: str, notes: str) -> Patient:
        v.as_text(notes, "notes", v.MAX_TEXT_CHARS, empty_ok=True)
        with self._tx(write=True) as c:
            p = c.placeholder
            cur = c.execute(f"UPDATE patients SET notes = {p} WHERE code = {p}", (notes, code))
            if cur.rowcount:
                patient = self._patient(c, code)
                if patient is not None:
                    return patient
        raise RecordsError(f"unknown patient code {code!r}")

    def patient(self, code: str) -> Patient | None:
        with self._tx() as c:
            return self._patient(c, code)

    def list_patients(self) -> list[Patient]:
        """All patients, by code."""
        with self._tx() as c:
            rows = c.execute(f"SELECT {PATIENT_COLUMNS} FROM patients ORDER BY code").fetchall()
        return [Patient(*row) for row in rows]


def _role(role: object) -> None:
    if role not in ROLES:
        raise RecordsError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
