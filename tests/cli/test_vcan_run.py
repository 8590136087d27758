"""tools/vcan-run under User-Mode Linux: the command's output streams live, and a Ctrl-C stops
it at once, prints what the command wrote up to then and keeps it.

Needs the UML cache (.cache/uml, fetched by tools/uml/setup, which the vcan tier runs anyway):
skipped without it locally; under HILBRIDGE_CI=1 it is fetched."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# a User-Mode Linux of its own and a Ctrl-C timed against its output; not beside the vcan tier's
pytestmark = pytest.mark.timing


@pytest.fixture(scope="module")
def uml() -> None:
    ok = subprocess.run([str(ROOT / "tools/uml/setup"), "--quiet"] if os.environ.get("HILBRIDGE_CI") == "1"
                        else ["test", "-s", str(ROOT / ".cache/uml/uml.ok")], capture_output=True)
    if ok.returncode != 0:
        pytest.skip("no User-Mode Linux cache (.cache/uml; tools/uml/setup fetches it)")


def test_output_streams_live_and_is_kept_on_ctrl_c(uml):
    script = "echo first; echo to-stderr >&2; sleep 3; echo second; sleep 60"
    proc = subprocess.Popen([str(ROOT / "tools/vcan-run"), "--uml", "--", "sh", "-c", script],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(proc.stderr), daemon=True)  # type: ignore[arg-type]
    reader.start()
    seen: list[tuple[float, str]] = []
    assert proc.stdout is not None
    try:
        for line in proc.stdout:
            seen.append((time.monotonic(), line))
            if line == "second\n":
                proc.send_signal(signal.SIGINT)
                break
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(10)
    assert [line for _, line in seen] == ["first\n", "second\n"]
    assert seen[1][0] - seen[0][0] > 2.0  # 'first' came while the command was still sleeping
    assert rc == 130
    text = "".join(err)
    assert "to-stderr\n" in text and "interrupted: stopping User-Mode Linux" in text
    kept = re.search(r"kept in (\S+)/stdout", text)
    assert kept, text
    d = Path(kept.group(1))
    assert (d / "stdout").read_text() == "first\nsecond\n" and (d / "stderr").read_text() == "to-stderr\n"
    shutil.rmtree(d)
