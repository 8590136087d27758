"""Ctrl-C and SIGTERM, sent for real to a real ``hilbridge demo`` process (and its workers).

Each test starts the command in its own session (a process group, as a shell job is), waits on
its stderr until a law is under way, sends the signal, and checks what a user gets: the exit
code (130 / 143), no traceback, the drives' stop reason, and every output of what ran: the
finished laws complete, the interrupted one up to the interrupt, the one not started absent.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[2]
# 0.5 s trajectory periods (500 cycles): short laws, the same machinery as the full demo
SHORT = ["--trajectory-period-s", "0.5", "--no-figures", "--rerun", "off"]


class Job:
    """A command in its own process group, its stderr collected line by line."""

    def __init__(self, argv: list[str]):
        self.proc = subprocess.Popen([str(BIN / "hilbridge"), *argv], cwd=ROOT, start_new_session=True,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []  # stderr
        self.out: list[str] = []
        self._readers = [threading.Thread(target=self._read, args=(self.proc.stderr, self.lines), daemon=True),
                         threading.Thread(target=self._read, args=(self.proc.stdout, self.out), daemon=True)]
        for t in self._readers:
            t.start()

    @staticmethod
    def _read(stream, into: list[str]) -> None:
        for line in stream:
            into.append(line)

    def wait_for(self, text: str, timeout_s: float = 120.0) -> None:
        end = time.monotonic() + timeout_s
        while not any(text in line for line in self.lines):
            if self.proc.poll() is not None or time.monotonic() > end:
                self.kill()
                pytest.fail(f"never saw {text!r}; stderr:\n{''.join(self.lines)}")
            time.sleep(0.02)

    def finish(self, timeout_s: float = 60.0) -> int:
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            pytest.fail(f"did not stop within {timeout_s} s; stderr:\n{''.join(self.lines)}")
        for t in self._readers:
            t.join(10)
        return self.proc.returncode

    @property
    def stderr(self) -> str:
        return "".join(self.lines)

    def kill(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()

    def group_gone(self, timeout_s: float = 10.0) -> bool:
        """No process of the group is left (the workers ended with the parent)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                os.killpg(self.proc.pid, 0)
            except ProcessLookupError:
                return True
            time.sleep(0.1)
        return False


@pytest.fixture
def quick(tmp_path) -> list[str]:
    """The default config with the better of two trajectory draws instead of the best of many
    (choosing costs about 2 s in each process; the interrupt does not depend on which trajectory;
    the first draw alone does not fit the limits at a 0.5 s period)."""
    text = (ROOT / "configs" / "lwr2.yaml").read_text()
    fast, n = re.subn(r"^(\s*candidates:)\s*\d+", r"\1 2", text, flags=re.M)
    assert n == 1
    path = tmp_path / "quick.yaml"
    path.write_text(fast)
    return ["--config", str(path)]


def _kept(out: Path) -> tuple[dict, dict]:
    summary = json.loads((out / "summary.json").read_text())
    with np.load(out / "signals.npz") as z:
        lengths = {k[: -len("_t")]: len(z[k]) for k in z.files if k.endswith("_t")}
    return summary, lengths


def _period(job: Job, law: str) -> int:
    """The last period the job's stderr reported for ``law`` (0: none yet)."""
    done = [int(m.group(1)) for line in job.lines if (m := re.match(rf"\[hilbridge\] {law}: period (\d+)/", line))]
    return max(done, default=0)


@pytest.mark.timing  # the Ctrl-C must land while the third law runs
def test_ctrl_c_in_the_demo_keeps_finished_and_interrupted_laws(tmp_path, quick):
    """Two laws finish in the two workers, the third is interrupted by a terminal's Ctrl-C (the
    whole group), twice: the finished ones are complete, the third up to the interrupt. Coupled
    directly (the same workers and outputs as through the bus, and fast)."""
    laws = ("nonadaptive", "adaptive", "baseline")
    periods = 16
    # The third law starts once a worker is free and must still be under way when the other of the
    # first two ends. Which law that is depends on the workers' start-up and speed (baseline costs
    # half a cycle of the others; one worker's imports can take seconds longer): the scenario is
    # set up again, at most three times, until a law is under way with the two others finished.
    for attempt in range(3):
        out = tmp_path / f"demo{attempt}"
        job = Job(["demo", *quick, "--out", str(out), "--transport", "direct", "--jobs", "2", "--periods",
                   str(periods), *SHORT, "--laws", ",".join(laws), "--check"])
        end = time.monotonic() + 240
        while sum(_period(job, law) == periods for law in laws) < 2 and time.monotonic() < end and job.proc.poll() is None:
            time.sleep(0.01)
        third = [law for law in laws if _period(job, law) < periods]
        if len(third) == 1 and 0 < _period(job, third[0]) <= periods - 4:
            break
        job.kill()
    else:
        pytest.fail(f"in three tries no law was under way once the other two had finished; stderr:\n{job.stderr}")
    third_law = third[0]
    os.killpg(job.proc.pid, signal.SIGINT)
    time.sleep(0.05)
    os.killpg(job.proc.pid, signal.SIGINT)  # a second Ctrl-C while stopping
    assert job.finish() == 130
    assert "Traceback" not in job.stderr, job.stderr
    summary, lengths = _kept(out)
    failed = summary["failed"]
    complete = [law for law in laws if law != third_law]
    assert failed["error"] == "interrupted (Ctrl-C (SIGINT))"
    assert failed["complete"] == complete and failed["not_run"] == [], job.stderr
    cut = failed["partial"][third_law]
    assert 0 < cut < summary["cycles"]
    assert lengths == {**{law: summary["cycles"] for law in complete}, third_law: cut}
    assert set(summary["runs"]) == set(laws)
    # the claims on the two complete laws only: adaptation against non-adaptive needs both
    claims = [c["claim"] for c in summary["claims"]]
    if third_law == "baseline":
        assert len(claims) == 3, claims
    elif third_law == "nonadaptive":
        assert claims and not any("non-adaptive" in c for c in claims), claims
    else:
        assert claims == [], claims
    report = (out / "report.md").read_text()
    assert "## Stopped early" in report and f"{third_law} up to cycle {cut}" in report
    assert f"part way: {third_law} up to cycle {cut} of {summary['cycles']}" in job.stderr
    assert job.group_gone()


def test_sigterm_to_the_demo_alone_stops_its_workers(tmp_path, quick):
    """SIGTERM to the parent only (as a service manager sends it): the workers are told, both laws
    come back up to the interrupt, exit 143, no process left."""
    out = tmp_path / "demo"
    job = Job(["demo", *quick, "--out", str(out), "--transport", "direct", "--jobs", "2", "--periods", "60", *SHORT,
               "--laws", "nonadaptive,adaptive"])
    job.wait_for("[hilbridge] nonadaptive: period 1/60", timeout_s=240)
    job.wait_for("[hilbridge] adaptive: period 1/60", timeout_s=240)
    job.proc.send_signal(signal.SIGTERM)
    assert job.finish() == 143
    assert "Traceback" not in job.stderr, job.stderr
    assert job.stderr.endswith("hilbridge: interrupted (SIGTERM)\n")
    summary, lengths = _kept(out)
    failed = summary["failed"]
    assert failed["error"] == "interrupted (SIGTERM)" and failed["complete"] == []
    assert set(failed["partial"]) == {"nonadaptive", "adaptive"}
    assert lengths == failed["partial"] and all(0 < n < summary["cycles"] for n in lengths.values())
    assert summary["claims"] == []
    assert job.group_gone()


def test_sigterm_between_laws_in_one_process(tmp_path, quick):
    """One process (as ``hilbridge run``): the first law ends normally, the second is stopped by
    SIGTERM part way; the first is kept complete, its log and the second's are there."""
    out = tmp_path / "demo"
    job = Job(["demo", *quick, "--out", str(out), "--jobs", "1", "--periods", "2", *SHORT,
               "--laws", "adaptive,baseline"])
    job.wait_for("baseline: period 1/2", timeout_s=240)
    job.proc.send_signal(signal.SIGTERM)
    assert job.finish() == 143
    assert "Traceback" not in job.stderr, job.stderr
    assert "adaptive: drives left safe (quick stop, disabled, pre-operational): normal end" in job.stderr
    assert "baseline: drives left safe (quick stop, disabled, pre-operational): interrupted (SIGTERM)" in job.stderr
    summary, lengths = _kept(out)
    assert summary["failed"]["complete"] == ["adaptive"]
    assert lengths["adaptive"] == summary["cycles"] == 1000
    assert 500 <= lengths["baseline"] < 1000
    assert (out / "adaptive.log").stat().st_size > 0 and (out / "baseline.log").stat().st_size > 0
    assert "candump logs adaptive.log, baseline.log" in job.stderr
