"""The records' schema scripts as released: versions 1–2 before server/records/ became a package
(git 0ea3fba), version 3 with the unique answer index, version 5 with the trial log's blocks,
version 6 with the live rooms' progress (version 4 changed data only, no table: a no-op stands
for it, so that a database made of the first n scripts is at version n).

Recorded verbatim, never regenerated: databases created by these scripts exist on disk (SQLite
files in --data-dir, a cluster's PostgreSQL), so the one schema of server.records.schema must
create exactly the same tables, and upgrade a version-1 database exactly as these did.
"""

from __future__ import annotations

SQLITE_V1 = """
CREATE TABLE therapists (
    id            INTEGER PRIMARY KEY,
    username      TEXT NOT NULL UNIQUE,
    password_hash TEXT NOT NULL,
    created_s     REAL NOT NULL
);

-- Login sessions; only the SHA-256 of the session token is stored.
CREATE TABLE sessions (
    token_hash   TEXT PRIMARY KEY,
    therapist_id INTEGER NOT NULL REFERENCES therapists(id) ON DELETE CASCADE,
    expires_s    REAL NOT NULL
);
CREATE INDEX sessions_therapist ON sessions(therapist_id);

-- Pseudonymous codes only: never a name.
CREATE TABLE patients (
    id           INTEGER PRIMARY KEY,
    code         TEXT NOT NULL UNIQUE,
    therapist_id INTEGER REFERENCES therapists(id) ON DELETE SET NULL,
    notes        TEXT NOT NULL DEFAULT '',
    created_s    REAL NOT NULL
);

CREATE TABLE rooms (
    id           TEXT PRIMARY KEY,
    name         TEXT NOT NULL,
    config       TEXT NOT NULL,  -- JSON object
    therapist_id INTEGER REFERENCES therapists(id) ON DELETE SET NULL,
    created_s    REAL NOT NULL,
    closed_s     REAL
);

-- Per-room join tokens (terminals, patient pages, viewers); only the SHA-256 is stored.
CREATE TABLE tokens (
    token_hash TEXT PRIMARY KEY,
    room_id    TEXT NOT NULL REFERENCES rooms(id) ON DELETE CASCADE,
    role       TEXT NOT NULL,
    slot       INTEGER NOT NULL,
    expires_s  REAL NOT NULL
);
CREATE INDEX tokens_room ON tokens(room_id);

CREATE TABLE trials (
    id              INTEGER PRIMARY KEY,
    room_id         TEXT NOT NULL REFERENCES rooms(id),
    number          INTEGER NOT NULL,
    condition       TEXT NOT NULL,
    resistance_n    REAL NOT NULL,
    predictor       TEXT NOT NULL,
    latency_profile TEXT NOT NULL,
    users           INTEGER NOT NULL,
    seconds         REAL NOT NULL,
    trajectory      TEXT NOT NULL,
    trajectory_seed INTEGER NOT NULL,
    started_s       REAL NOT NULL,
    ended_s         REAL,
    status          TEXT NOT NULL  -- checked in Python, so a new status needs no table rebuild
);
CREATE INDEX trials_room ON trials(room_id);

-- Who sat in which slot; slots without a patient have no row.
CREATE TABLE trial_patients (
    trial_id   INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    slot       INTEGER NOT NULL,
    patient_id INTEGER NOT NULL REFERENCES patients(id),
    PRIMARY KEY (trial_id, slot),
    UNIQUE (trial_id, patient_id)
);
CREATE INDEX trial_patients_patient ON trial_patients(patient_id);

-- One row per metric, so a new metric name needs no migration. slot = -1 is the room.
-- The primary key's index starts with trial_id, so it serves lookups by trial.
CREATE TABLE metrics (
    trial_id INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    slot     INTEGER NOT NULL,
    name     TEXT NOT NULL,
    value    REAL,
    PRIMARY KEY (trial_id, slot, name)
);

-- The 100 Hz terminal state packets as received. An explicit INTEGER PRIMARY KEY keeps the
-- insertion order stable (VACUUM may renumber an implicit rowid).
CREATE TABLE trial_log (
    id        INTEGER PRIMARY KEY,
    trial_id  INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    slot      INTEGER NOT NULL,
    seq       INTEGER NOT NULL,
    t_s       REAL NOT NULL,
    game_t_s  REAL NOT NULL,
    rx_s      REAL NOT NULL,
    x_m       REAL NOT NULL,
    v_m_s     REAL NOT NULL,
    box_x_m   REAL NOT NULL,
    box_v_m_s REAL NOT NULL,
    force_n   REAL NOT NULL,
    flags     INTEGER NOT NULL
);
CREATE INDEX trial_log_trial ON trial_log(trial_id);

-- The referee's 100 Hz ticks.
CREATE TABLE trial_frames (
    id         INTEGER PRIMARY KEY,
    trial_id   INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    game_t_s   REAL NOT NULL,
    target_x_m REAL NOT NULL,
    box_x_m    REAL NOT NULL,
    caught     INTEGER NOT NULL,
    dropped    INTEGER NOT NULL
);
CREATE INDEX trial_frames_trial ON trial_frames(trial_id);
"""

SQLITE_V2 = """
ALTER TABLE trials ADD COLUMN phase TEXT NOT NULL DEFAULT 'training';
CREATE TABLE questionnaires (
    id INTEGER PRIMARY KEY,
    room_id TEXT NOT NULL REFERENCES rooms(id),
    trial_id INTEGER REFERENCES trials(id),
    phase TEXT NOT NULL,
    slot INTEGER NOT NULL,
    patient_id INTEGER REFERENCES patients(id),
    engagement INTEGER NOT NULL CHECK (engagement BETWEEN 1 AND 5),
    haptic_realism INTEGER NOT NULL CHECK (haptic_realism BETWEEN 1 AND 5),
    cooperation_difficulty INTEGER CHECK (cooperation_difficulty BETWEEN 1 AND 5),
    cooperation_realism INTEGER CHECK (cooperation_realism BETWEEN 1 AND 5),
    created_s REAL NOT NULL
);
CREATE INDEX questionnaires_trial ON questionnaires(trial_id);
CREATE INDEX questionnaires_room ON questionnaires(room_id);
"""

PG_V1 = """
CREATE TABLE therapists (
    id            BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY,
    username      TEXT COLLATE "C" NOT NULL UNIQUE,
    password_hash TEXT COLLATE "C" NOT NULL,
    created_s     DOUBLE PRECISION NOT NULL
);

CREATE TABLE sessions (
    token_hash   TEXT COLLATE "C" PRIMARY KEY,
    therapist_id BIGINT NOT NULL REFERENCES therapists(id) ON DELETE CASCADE,
    expires_s    DOUBLE PRECISION NOT NULL
);
CREATE INDEX sessions_therapist ON sessions(therapist_id);

CREATE TABLE patients (
    id           BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY,
    code         TEXT COLLATE "C" NOT NULL UNIQUE,
    therapist_id BIGINT REFERENCES therapists(id) ON DELETE SET NULL,
    notes        TEXT COLLATE "C" NOT NULL DEFAULT '',
    created_s    DOUBLE PRECISION NOT NULL
);

-- seq: insertion order, the tie-break SQLite gets from rowid (list_rooms).
CREATE TABLE rooms (
    id           TEXT COLLATE "C" PRIMARY KEY,
    name         TEXT COLLATE "C" NOT NULL,
    config       TEXT COLLATE "C" NOT NULL,
    therapist_id BIGINT REFERENCES therapists(id) ON DELETE SET NULL,
    created_s    DOUBLE PRECISION NOT NULL,
    closed_s     DOUBLE PRECISION,
    seq          BIGINT GENERATED ALWAYS AS IDENTITY UNIQUE
);

CREATE TABLE tokens (
    token_hash TEXT COLLATE "C" PRIMARY KEY,
    room_id    TEXT COLLATE "C" NOT NULL REFERENCES rooms(id) ON DELETE CASCADE,
    role       TEXT COLLATE "C" NOT NULL,
    slot       BIGINT NOT NULL,
    expires_s  DOUBLE PRECISION NOT NULL
);
CREATE INDEX tokens_room ON tokens(room_id);

CREATE TABLE trials (
    id              BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY,
    room_id         TEXT COLLATE "C" NOT NULL REFERENCES rooms(id),
    number          BIGINT NOT NULL,
    condition       TEXT COLLATE "C" NOT NULL,
    resistance_n    DOUBLE PRECISION NOT NULL,
    predictor       TEXT COLLATE "C" NOT NULL,
    latency_profile TEXT COLLATE "C" NOT NULL,
    users           BIGINT NOT NULL,
    seconds         DOUBLE PRECISION NOT NULL,
    trajectory      TEXT COLLATE "C" NOT NULL,
    trajectory_seed BIGINT NOT NULL,
    started_s       DOUBLE PRECISION NOT NULL,
    ended_s         DOUBLE PRECISION,
    status          TEXT COLLATE "C" NOT NULL
);
CREATE INDEX trials_room ON trials(room_id);

CREATE TABLE trial_patients (
    trial_id   BIGINT NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    slot       BIGINT NOT NULL,
    patient_id BIGINT NOT NULL REFERENCES patients(id),
    PRIMARY KEY (trial_id, slot),
    UNIQUE (trial_id, patient_id)
);
CREATE INDEX trial_patients_patient ON trial_patients(patient_id);

CREATE TABLE metrics (
    trial_id BIGINT NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    slot     BIGINT NOT NULL,
    name     TEXT COLLATE "C" NOT NULL,
    value    DOUBLE PRECISION,
    PRIMARY KEY (trial_id, slot, name)
);

CREATE TABLE trial_log (
    id        BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY,
    trial_id  BIGINT NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    slot      BIGINT NOT NULL,
    seq       BIGINT NOT NULL,
    t_s       DOUBLE PRECISION NOT NULL,
    game_t_s  DOUBLE PRECISION NOT NULL,
    rx_s      DOUBLE PRECISION NOT NULL,
    x_m       DOUBLE PRECISION NOT NULL,
    v_m_s     DOUBLE PRECISION NOT NULL,
    box_x_m   DOUBLE PRECISION NOT NULL,
    box_v_m_s DOUBLE PRECISION NOT NULL,
    force_n   DOUBLE PRECISION NOT NULL,
    flags     BIGINT NOT NULL
);
CREATE INDEX trial_log_trial ON trial_log(trial_id);

CREATE TABLE trial_frames (
    id         BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY,
    trial_id   BIGINT NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    game_t_s   DOUBLE PRECISION NOT NULL,
    target_x_m DOUBLE PRECISION NOT NULL,
    box_x_m    DOUBLE PRECISION NOT NULL,
    caught     BIGINT NOT NULL,
    dropped    BIGINT NOT NULL
);
CREATE INDEX trial_frames_trial ON trial_frames(trial_id);
"""

PG_V2 = """
ALTER TABLE trials ADD COLUMN phase TEXT COLLATE "C" NOT NULL DEFAULT 'training';
CREATE TABLE questionnaires (
    id BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY,
    room_id TEXT COLLATE "C" NOT NULL REFERENCES rooms(id),
    trial_id BIGINT REFERENCES trials(id),
    phase TEXT COLLATE "C" NOT NULL,
    slot BIGINT NOT NULL,
    patient_id BIGINT REFERENCES patients(id),
    engagement BIGINT NOT NULL CHECK (engagement BETWEEN 1 AND 5),
    haptic_realism BIGINT NOT NULL CHECK (haptic_realism BETWEEN 1 AND 5),
    cooperation_difficulty BIGINT CHECK (cooperation_difficulty BETWEEN 1 AND 5),
    cooperation_realism BIGINT CHECK (cooperation_realism BETWEEN 1 AND 5),
    created_s DOUBLE PRECISION NOT NULL
);
CREATE INDEX questionnaires_trial ON questionnaires(trial_id);
CREATE INDEX questionnaires_room ON questionnaires(room_id);
"""

# Version 3 (issues 11, 13): one questionnaire answer per (room, phase, slot), and the hardware
# each slot ran on. Written by hand as the upgrade must run; from here on released, never edited.
_DEDUPE_ANSWERS = """
DELETE FROM questionnaires WHERE id NOT IN
    (SELECT MIN(id) FROM questionnaires GROUP BY room_id, phase, slot);
"""
_UNIQUE_ANSWER = """
CREATE UNIQUE INDEX questionnaires_answer ON questionnaires(room_id, phase, slot);
"""
SQLITE_V3 = (
    _DEDUPE_ANSWERS
    + """
CREATE TABLE trial_devices (
    trial_id      INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    slot          INTEGER NOT NULL,
    device_id     TEXT NOT NULL,
    serial_number TEXT NOT NULL,
    firmware      TEXT NOT NULL,
    calibrated    TEXT NOT NULL,
    PRIMARY KEY (trial_id, slot)
);
"""
    + _UNIQUE_ANSWER
)
PG_V3 = (
    _DEDUPE_ANSWERS
    + """
CREATE TABLE trial_devices (
    trial_id      BIGINT NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    slot          BIGINT NOT NULL,
    device_id     TEXT COLLATE "C" NOT NULL,
    serial_number TEXT COLLATE "C" NOT NULL,
    firmware      TEXT COLLATE "C" NOT NULL,
    calibrated    TEXT COLLATE "C" NOT NULL,
    PRIMARY KEY (trial_id, slot)
);
"""
    + _UNIQUE_ANSWER
)

# Version 4 changed data only (NULL movement metrics), no structure: a no-op script stands for it.
SQLITE_V4 = PG_V4 = "SELECT 1;"

# Version 5: the trial log in binary blocks (server.records.log_block), one row per flushed batch.
# Written by hand as the upgrade must run; from here on released, never edited.
SQLITE_V5 = """
CREATE TABLE trial_log_blocks (
    id       INTEGER PRIMARY KEY,
    trial_id INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    n_rows   INTEGER NOT NULL CHECK (n_rows > 0),
    data     BLOB NOT NULL CHECK (length(data) = 88 * n_rows)
);
CREATE INDEX trial_log_blocks_trial ON trial_log_blocks(trial_id);
"""
PG_V5 = """
CREATE TABLE trial_log_blocks (
    id       BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY,
    trial_id BIGINT NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    n_rows   BIGINT NOT NULL CHECK (n_rows > 0),
    data     BYTEA NOT NULL CHECK (length(data) = 88 * n_rows)
);
CREATE INDEX trial_log_blocks_trial ON trial_log_blocks(trial_id);
"""

# Version 6 (issue 16): when each trial was last flushed, and each live room's progress.
SQLITE_V6 = """
ALTER TABLE trials ADD COLUMN flushed_s REAL;
CREATE TABLE room_progress (
    room_id     TEXT PRIMARY KEY REFERENCES rooms(id),
    trials_done INTEGER NOT NULL,
    plan        TEXT NOT NULL,
    updated_s   REAL NOT NULL
);
"""
PG_V6 = """
ALTER TABLE trials ADD COLUMN flushed_s DOUBLE PRECISION;
CREATE TABLE room_progress (
    room_id     TEXT COLLATE "C" PRIMARY KEY REFERENCES rooms(id),
    trials_done BIGINT NOT NULL,
    plan        TEXT COLLATE "C" NOT NULL,
    updated_s   DOUBLE PRECISION NOT NULL
);
"""

# Version 7 (issue 17): the accounts' role, and the audit log.
SQLITE_V7 = """
ALTER TABLE therapists ADD COLUMN role TEXT NOT NULL DEFAULT 'therapist'
    CHECK (role IN ('therapist', 'admin'));
CREATE TABLE audit (
    id      INTEGER PRIMARY KEY,
    t_s     REAL NOT NULL,
    actor   TEXT NOT NULL,
    action  TEXT NOT NULL,
    target  TEXT NOT NULL,
    address TEXT NOT NULL,
    status  INTEGER NOT NULL,
    detail  TEXT NOT NULL
);
CREATE INDEX audit_time ON audit(t_s);
"""
PG_V7 = """
ALTER TABLE therapists ADD COLUMN role TEXT COLLATE "C" NOT NULL DEFAULT 'therapist'
    CHECK (role IN ('therapist', 'admin'));
CREATE TABLE audit (
    id      BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY,
    t_s     DOUBLE PRECISION NOT NULL,
    actor   TEXT COLLATE "C" NOT NULL,
    action  TEXT COLLATE "C" NOT NULL,
    target  TEXT COLLATE "C" NOT NULL,
    address TEXT COLLATE "C" NOT NULL,
    status  BIGINT NOT NULL,
    detail  TEXT COLLATE "C" NOT NULL
);
CREATE INDEX audit_time ON audit(t_s);
"""

# Version 8 (issue 17): rooms and patients shared with other therapists.
SQLITE_V8 = """
CREATE TABLE room_shares (
    room_id      TEXT NOT NULL REFERENCES rooms(id) ON DELETE CASCADE,
    therapist_id INTEGER NOT NULL REFERENCES therapists(id) ON DELETE CASCADE,
    PRIMARY KEY (room_id, therapist_id)
);
CREATE INDEX room_shares_therapist ON room_shares(therapist_id);
CREATE TABLE patient_shares (
    patient_id   INTEGER NOT NULL REFERENCES patients(id) ON DELETE CASCADE,
    therapist_id INTEGER NOT NULL REFERENCES therapists(id) ON DELETE CASCADE,
    PRIMARY KEY (patient_id, therapist_id)
);
CREATE INDEX patient_shares_therapist ON patient_shares(therapist_id);
"""
PG_V8 = """
CREATE TABLE room_shares (
    room_id      TEXT COLLATE "C" NOT NULL REFERENCES rooms(id) ON DELETE CASCADE,
    therapist_id BIGINT NOT NULL REFERENCES therapists(id) ON DELETE CASCADE,
    PRIMARY KEY (room_id, therapist_id)
);
CREATE INDEX room_shares_therapist ON room_shares(therapist_id);
CREATE TABLE patient_shares (
    patient_id   BIGINT NOT NULL REFERENCES patients(id) ON DELETE CASCADE,
    therapist_id BIGINT NOT NULL REFERENCES therapists(id) ON DELETE CASCADE,
    PRIMARY KEY (patient_id, therapist_id)
);
CREATE INDEX patient_shares_therapist ON patient_shares(therapist_id);
"""

# Version 9: what each trial ran — its haptic channel and whether its state stream had the
# perceptual deadband (trials recorded before ran the gain schedule without one: the defaults).
SQLITE_V9 = """
ALTER TABLE trials ADD COLUMN channel TEXT NOT NULL DEFAULT 'gain';
ALTER TABLE trials ADD COLUMN deadband INTEGER NOT NULL DEFAULT 0 CHECK (deadband IN (0, 1));
"""
PG_V9 = """
ALTER TABLE trials ADD COLUMN channel TEXT COLLATE "C" NOT NULL DEFAULT 'gain';
ALTER TABLE trials ADD COLUMN deadband BIGINT NOT NULL DEFAULT 0 CHECK (deadband IN (0, 1));
"""

# Version 10 (issue 18): the physiological recordings (one XDF file per trial and slot).
SQLITE_V10 = """
CREATE TABLE physio_recordings (
    trial_id   INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    slot       INTEGER NOT NULL,
    path       TEXT NOT NULL,
    sha256     TEXT NOT NULL,
    bytes      INTEGER NOT NULL CHECK (bytes >= 0),
    uploaded_s REAL NOT NULL,
    streams    TEXT NOT NULL,
    missing    TEXT NOT NULL,
    dropped    TEXT NOT NULL,
    PRIMARY KEY (trial_id, slot)
);
"""
PG_V10 = """
CREATE TABLE physio_recordings (
    trial_id   BIGINT NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    slot       BIGINT NOT NULL,
    path       TEXT COLLATE "C" NOT NULL,
    sha256     TEXT COLLATE "C" NOT NULL,
    bytes      BIGINT NOT NULL CHECK (bytes >= 0),
    uploaded_s DOUBLE PRECISION NOT NULL,
    streams    TEXT COLLATE "C" NOT NULL,
    missing    TEXT COLLATE "C" NOT NULL,
    dropped    TEXT COLLATE "C" NOT NULL,
    PRIMARY KEY (trial_id, slot)
);
"""
