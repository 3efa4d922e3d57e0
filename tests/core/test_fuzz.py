"""Seeded mutations of valid files through every reader a user's file reaches (OBJ, TLMS, .rps,
PNG and JPEG headers, MATLAB v5 and v7.3, FLAME pickles, eos .bin): 2,000 each, in a child process whose
memory is bounded (``fuzz_readers.py``). Every case either reads or ends in the project's one-line
error: no other exception, no crash, no case over 10 s, no allocation past the limits."""
from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import pytest

CASES = 2000


@pytest.mark.slow
@pytest.mark.lane_b      # CI's lanes evened out (testing.md)
def test_mutated_files_read_or_end_in_one_line_errors(repo, tmp_path):
    out = tmp_path / "fuzz.json"
    r = subprocess.run([sys.executable, str(pathlib.Path(__file__).with_name("fuzz_readers.py")), str(repo), str(CASES),
                        "2026", str(out)], capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, f"the fuzzing process ended with {r.returncode}: {r.stderr[-3000:]}"
    report = json.loads(out.read_text())
    assert set(report) == {"obj", "tlms", "rps", "png", "jpeg", "mat-v5", "mat-v7.3", "flame-pickle", "eos-bin"}
    findings = {name: s["findings"] for name, s in report.items() if s["findings"]}
    assert not findings, json.dumps(findings, indent=1)[:4000]
    for name, s in report.items():
        assert s["cases"] == CASES and s["ok"] + s["refused"] == CASES, name
        assert s["ok"] > 0 and s["refused"] > 0, (name, s)           # the mutations reach both outcomes


CLI_CASES = 60


@pytest.mark.slow
@pytest.mark.lane_b
def test_mutated_inputs_through_the_commands_keep_every_earlier_result(repo, tmp_path):
    """``fit`` (photo, landmarks, --init), ``render``, ``texture`` and ``convert`` on mutated
    inputs, each into an --out that holds a finished result (``fuzz_cli.py``): exit 0, 1 or 2 with
    one error line, nothing written outside --out, the earlier result intact after a failure and a
    complete set after a success."""
    out = tmp_path / "fuzz_cli.json"
    r = subprocess.run([sys.executable, str(pathlib.Path(__file__).with_name("fuzz_cli.py")), str(repo),
                        str(CLI_CASES), "2026", str(out)], capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, f"the fuzzing process ended with {r.returncode}: {r.stderr[-3000:]}"
    report = json.loads(out.read_text())
    assert set(report) == {"fit-photo", "fit-landmarks", "fit-init", "render-params", "texture-fit", "convert-bfm"}
    findings = {name: s["findings"] for name, s in report.items() if s["findings"]}
    assert not findings, json.dumps(findings, indent=1)[:4000]
    for name, s in report.items():
        assert s["cases"] == CLI_CASES and s["ok"] + s["refused"] == CLI_CASES, name
        assert s["refused"] > 0, (name, s)
    assert sum(s["ok"] for s in report.values()) > 0
