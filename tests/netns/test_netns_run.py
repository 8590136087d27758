"""tools/netns-run itself: the namespace it makes, exit codes, timeout, stdin, what CMD leaves.

These run tools/netns-run from inside the tier's own namespace (a namespace in a namespace, which
needs the same rights as the first one).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TOOL = str(ROOT / "tools" / "netns-run")


def _run(*args: str, stdin: str | None = None, timeout_s: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([TOOL, *args], input=stdin, capture_output=True, text=True, timeout=timeout_s)


def test_lo_alone_up_with_multicast_and_the_route():
    code = ("import socket, fcntl, struct, os; "
            "print([n for _, n in socket.if_nameindex()]); "
            "f = fcntl.ioctl(socket.socket(), 0x8913, struct.pack('16sH22x', b'lo', 0)); "
            "flags = struct.unpack_from('H', f, 16)[0]; print(bool(flags & 1), bool(flags & 0x1000)); "
            "print(os.environ.get('NETNS_RUN'))")
    r = _run(sys.executable, "-c", code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[:3] == ["['lo']", "True True", "1"]
    assert "[netns-run] running in a private network namespace" in r.stderr
    route = _run("ip", "route", "show", "224.0.0.0/4")
    assert route.returncode == 0 and route.stdout.startswith("224.0.0.0/4 dev lo"), route


def test_python_setup_gives_the_same_namespace():
    r = subprocess.run(["env", "NETNS_RUN_SETUP=python", TOOL, "ip", "route"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("224.0.0.0/4 dev lo"), r.stdout
    assert "set up with python" in r.stderr


def test_exit_code_output_and_stdin_are_the_commands():
    r = _run("sh", "-c", "read x; echo out:$x; echo err >&2; exit 3", stdin="hello\n")
    assert (r.returncode, r.stdout) == (3, "out:hello\n")
    assert "err" in r.stderr


def test_timeout_kills_and_exits_124():
    t0 = time.monotonic()
    r = _run("--timeout", "1", "sleep", "30")
    assert r.returncode == 124 and time.monotonic() - t0 < 20
    assert "timed out after 1s" in r.stderr


def test_processes_left_in_the_namespace_are_ended():
    r = _run("sh", "-c", "sleep 300 & echo $!")
    assert r.returncode == 0
    pid = int(r.stdout.strip())
    assert "ending 1 process(es)" in r.stderr
    assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text()


def test_usage_errors_and_check():
    assert _run().returncode == 2
    assert _run("--bogus", "true").returncode == 2
    assert _run("--timeout", "x", "true").returncode == 2
    h = _run("--help")
    assert h.returncode == 0 and "tools/netns-run [OPTIONS]" in h.stdout
    c = _run("--check")
    assert c.returncode == 0 and "ok:" in c.stderr
