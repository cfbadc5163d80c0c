"""``haptinet sim --json`` against outputs recorded before the 1 kHz path was made cheap.

The files in ``sim_golden/`` were written by the code as it was before the fast box kernel and
the other per-tick cuts (commit 4cf697e, run from a separate worktree), one per case below, with
exactly these arguments. The cuts claim to change no number, so the output must stay byte for
byte what it was: every condition, every predictor, lossy and jittery links, the strokes
trajectory and the patient population.

Keys added to the output after the recording (``ADDED_SINCE``) are taken out before the
comparison, which is then number for number (JSON floats read back exactly); everything that
was there must be there unchanged, and nothing else may have appeared.

The files pin the numerics of this platform's libm and BLAS (pymunk, numpy's OpenBLAS): a
machine whose libraries round differently may need them recorded anew from that baseline — never
from the code under test.
"""

from __future__ import annotations

import io
import json
from contextlib import redirect_stdout
from pathlib import Path

import pytest

from haptinet.cli import main

GOLDEN = Path(__file__).parent / "sim_golden"
#: Output keys the recorded baseline did not have: each user's movement metrics (issue 14).
ADDED_SINCE = ("movement",)

CASES = {
    "haptic3_ilmp_d30_s1": "--condition haptic --users 3 --predictor ilmp --delay-ms 30 "
    "--seconds 3 --seed 1",
    "solo1_cvmp_s2": "--condition solo --users 1 --predictor cvmp --seconds 3 --seed 2",
    "visual3_cvmp_d30_s3": "--condition visual --users 3 --predictor cvmp --delay-ms 30 "
    "--seconds 3 --seed 3",
    "haptic2_nmp_jit_s4": "--condition haptic --users 2 --predictor nmp --delay-ms 50 "
    "--jitter-ms 3 --loss 0.02 --seconds 3 --seed 4",
    "haptic3_cvmp_strokes_patient_s5": "--condition haptic --users 3 --predictor cvmp "
    "--link intercity-ab --trajectory strokes --population patient --resistance 20 "
    "--seconds 3 --seed 5",
    # Without loss since the ILMP bridges lost packets (issue 15), a change of behaviour the
    # recording cannot pin; recorded anew from 4cf697e with these arguments. The bridge itself
    # is held to a plain reference in tests/predictors/test_ilmp_fast_paths.py.
    "haptic3_ilmp_patient_jit_s6": "--condition haptic --users 3 --predictor ilmp --delay-ms 40 "
    "--jitter-ms 2 --population patient --resistance 4 --seconds 3 --seed 6",
}


def test_every_recorded_case_has_its_file_and_no_file_is_orphaned():
    assert sorted(p.stem for p in GOLDEN.glob("*.json")) == sorted(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_sim_json_is_byte_identical_to_the_recorded_output(name):
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(["sim", *CASES[name].split(), "--json"]) == 0
    expected = json.loads((GOLDEN / f"{name}.json").read_text())
    got = json.loads(buf.getvalue())
    for key in ADDED_SINCE:
        assert key in got and key not in expected, key
        del got[key]
    assert list(got) == list(expected)  # the same keys, in the same order
    assert got == expected
