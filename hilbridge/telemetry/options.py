"""``--rerun spawn | connect URL | save FILE | serve | off``: where the telemetry of a command goes.

The laws of a demo run in worker processes; each law's run streams (a
:class:`~hilbridge.telemetry.stream.RunTelemetry` and its sender process) into the same
recording (one recording id, the laws told apart by entity path):

- ``save FILE``: each law's sender writes ``.FILE.parts/<law>.rrd`` beside FILE; when the command
  ends (also on failure or Ctrl-C: nothing is lost) the parts are merged into FILE with the
  default blueprint and removed. The demo does this by default into ``<out>/telemetry.rrd``.
- ``connect URL``: every worker connects to a viewer or server at URL (``rerun+http://.../proxy``);
  the command sends the blueprint. An endpoint nobody listens on is found before the run (a TCP
  connect): the run goes on without telemetry and says so once.
- ``spawn``: starts a native viewer (``rerun``) on a free port and connects to it.
- ``serve``: starts ``rerun --serve-web --bind 127.0.0.1`` (the gRPC proxy and the web viewer on
  localhost only), prints the page's address and keeps serving after the run until Ctrl-C.
"""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import sys
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hilbridge.errors import ConfigError
# the option and the endpoints are shared with firmware-sim's drive side (the core module)
from hilbridge.rerunio import (DEFAULT_FILE, MODES, add_arguments, free_port, host_port, in_background_thread,
                               listening, parse_choice, rerun_executable, serve_web_viewer, spawn_viewer, stop_group)

APPLICATION_ID = "hilbridge"
#: how often a run's new rows are sent (s): the longest the issue allows (20-100 ms), because the
#: cost of a flush is mostly fixed, whatever its rows (the sender process's CPU per cycle is
#: ``telemetry_sender_cpu_us_per_cycle`` of hilbridge.benchmarks.telemetry, docs/telemetry.md)
FLUSH_S = 0.1


def say(text: str) -> None:
    print(f"[hilbridge] {text}", file=sys.stderr, flush=True)


@dataclass(frozen=True)
class TelemetrySpec:
    """What a worker does with its law's telemetry (picklable: it crosses to worker processes).

    Attributes:
        mode: ``save`` (into ``target``, a folder of parts) or ``connect`` (to ``target``, a URL).
        recording_id: the one recording all laws of the command write into.
        flush_s: how often the telemetry thread sends the new rows (s).
    """

    mode: str
    target: str
    recording_id: str
    application_id: str = APPLICATION_ID
    flush_s: float = FLUSH_S


class TelemetrySession:
    """The command's side of the telemetry: the endpoint, the blueprint, the merge of the parts.

    ``spec`` is None when the telemetry is off (asked, or its endpoint is dead).
    """

    def __init__(self, mode: str, arg: str | None, *, laws: Sequence[str], joint_names: Sequence[str],
                 keep_serving: bool = True, flush_s: float = FLUSH_S):
        self.mode = mode
        self.laws = tuple(laws)
        self.joint_names = tuple(joint_names)
        self.keep_serving = keep_serving
        self.recording_id = str(uuid.uuid4())
        self.spec: TelemetrySpec | None = None
        self.file: Path | None = None
        self.parts: Path | None = None
        self.url: str | None = None
        self.web_url: str | None = None
        self._server: subprocess.Popen | None = None
        self._rec: Any = None
        self._flush_s = flush_s
        self._arg = arg

    # --- life cycle ---------------------------------------------------------------------------
    def open(self) -> "TelemetrySession":
        mode, arg = self.mode, self._arg
        if mode == "off":
            return self
        if mode == "save":
            assert arg is not None
            self.file = Path(arg)
            if self.file.is_dir():
                raise ConfigError(f"--rerun save: {arg} is a folder; give a file name (e.g. {DEFAULT_FILE})")
            self.file.parent.mkdir(parents=True, exist_ok=True)
            self.parts = self.file.parent / f".{self.file.name}.parts"
            shutil.rmtree(self.parts, ignore_errors=True)
            self.parts.mkdir(parents=True)
            self.spec = TelemetrySpec("save", str(self.parts), self.recording_id, flush_s=self._flush_s)
            return self
        if mode == "connect":
            assert arg is not None
            host, port = host_port(arg)
            if not listening(host, port):
                say(f"telemetry off: nobody listens at {arg} (start a viewer: 'rerun', or use --rerun spawn)")
                return self
            self.url = arg
        elif mode == "spawn":
            self.url = self._spawn()
        elif mode == "serve":
            self.url = self._serve()
        if self.url is not None:
            self.spec = TelemetrySpec("connect", self.url, self.recording_id, flush_s=self._flush_s)
            self._send_blueprint()
        return self

    def close(self) -> None:
        try:
            if self.parts is not None and self.file is not None:
                self._merge()
            if self._rec is not None:
                try:
                    self._rec.flush(timeout_sec=10.0)
                except RuntimeError as err:  # the viewer went away: the run's results are not affected
                    say(f"telemetry: the viewer at {self.url} did not take everything: {err}")
        finally:
            if self._server is not None:
                if self.keep_serving and self._server.poll() is None:
                    say(f"the web viewer stays up at {self.web_url} until Ctrl-C")
                    with contextlib.suppress(KeyboardInterrupt):
                        self._server.wait()
                stop_group(self._server)

    def __enter__(self) -> "TelemetrySession":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the endpoints ---------------------------------------------------------------------------
    def _spawn(self) -> str | None:
        return spawn_viewer(say)

    def _serve(self) -> str | None:
        served = serve_web_viewer(say)
        if served is None:
            return None
        url, self.web_url, self._server = served
        return url

    def _stream(self) -> Any:
        import rerun as rr

        return rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)

    def _blueprint(self) -> Any:
        from .entities import blueprint

        return blueprint(self.laws, self.joint_names)

    def _send_blueprint(self) -> None:
        assert self.url is not None
        self._rec = self._stream()
        self._rec.connect_grpc(self.url, default_blueprint=self._blueprint())

    def _merge(self) -> None:
        """The workers' parts into one file, laws in the command's order, with the blueprint. A part
        that holds nothing (a law stopped before its first row) is left out; if the merge fails
        the parts stay where they are, said, and nothing is lost."""
        from rerun.chunk import OptimizationProfile, RrdReader

        assert self.parts is not None and self.file is not None
        tmp = self.file.with_name(self.file.name + ".tmp")
        merged: list[str] = []
        try:
            rec = self._stream()
            rec.save(tmp, default_blueprint=self._blueprint())
            for law in self.laws:
                part = self.parts / f"{law}.rrd"
                if not part.is_file():
                    continue
                try:
                    # compacted: each worker's chunk is one flush; larger chunks make a smaller file
                    store = RrdReader(part).stream().collect(optimize=OptimizationProfile.LIVE)
                except ValueError:  # "no recording store": the law ended before its first row
                    continue
                rec.send_chunks(store)
                merged.append(law)
            rec.flush(timeout_sec=120.0)
            rec.disconnect()
            tmp.replace(self.file)
        except Exception as err:  # noqa: BLE001 - the parts are kept: say where, do not fail the command
            say(f"telemetry: could not merge the parts into {self.file} ({type(err).__name__}: {err}); "
                f"they are in {self.parts} (each opens with rerun)")
            return
        shutil.rmtree(self.parts, ignore_errors=True)
        say(f"telemetry: wrote {self.file} ({', '.join(merged) or 'no run'})")

    # --- the link factories ------------------------------------------------------------------------
    def wrap_maker(self, maker: Callable[..., Any], kwargs: dict) -> tuple[Callable[..., Any], dict]:
        """A factory maker (worker processes) whose links carry a telemetry; unchanged when off."""
        if self.spec is None:
            return maker, kwargs
        return telemetry_maker, {"inner": maker, "inner_kwargs": kwargs, "spec": self.spec}

    def wrap_factory(self, factory: Callable[..., Any], cfg: Any) -> Callable[..., Any]:
        """A link factory (this process) whose links carry a telemetry; unchanged when off."""
        if self.spec is None:
            return factory
        return wrap_factory(factory, cfg, self.spec)


def telemetry_maker(cfg: Any, robot: Any, *, inner: Callable[..., Any], inner_kwargs: dict,
                    spec: TelemetrySpec) -> Callable[..., Any]:
    """A picklable factory maker: ``inner``'s factory with telemetry (top-level for worker processes)."""
    return wrap_factory(inner(cfg, robot, **inner_kwargs), cfg, spec)


def wrap_factory(factory: Callable[..., Any], cfg: Any, spec: TelemetrySpec) -> Callable[..., Any]:
    @contextlib.contextmanager
    def wrapped(law: str, traj: Any) -> Iterator[Any]:
        # before the drives are brought up: the sender process's imports (rerun, pyarrow) and its
        # sink get ready meanwhile, not while the drives run
        sender = prepare_run(spec, law, cfg)
        tel = None
        link = None
        try:
            with factory(law, traj) as link:
                tel = attach_run(sender, law, cfg, link, flush_s=spec.flush_s)
                if tel is not None:
                    link.telemetry = tel
                yield link
        finally:
            if tel is not None:  # after the master's shutdown: its report is the last event
                report = getattr(getattr(link, "master", None), "shutdown_report", None)
                tel.close(f"drives left safe: {report}" if report is not None else None)
            elif sender is not None:  # started, never attached: it ends without a row
                sender.finish(5.0)
                sender.kill()

    return wrapped


def open_stream(spec: TelemetrySpec, name: str) -> Any:
    """A recording stream of one part as ``spec`` says (``<target>/<name>.rrd`` or the URL), in
    this process (the live runs' streams are their sender processes'). Made in a thread off the
    real-time policy and CPU: the threads rerun starts for the stream inherit that thread's."""
    import rerun as rr

    def make() -> Any:
        rec = rr.RecordingStream(spec.application_id, recording_id=spec.recording_id, send_properties=False)
        if spec.mode == "save":
            rec.save(Path(spec.target) / f"{name}.rrd")
        else:
            rec.connect_grpc(spec.target)
        return rec

    return in_background_thread(make)


def prepare_run(spec: TelemetrySpec, law: str, cfg: Any) -> Any:
    """The sender process of one law (:class:`~hilbridge.telemetry.stream.SenderProcess`), started
    now; None (said once) if it cannot be started."""
    try:
        from .stream import SenderProcess

        return SenderProcess(spec, law, cfg, flush_s=spec.flush_s)
    except Exception as err:  # noqa: BLE001 - telemetry never stops a run
        say(f"{law}: telemetry off: {type(err).__name__}: {err}")
        return None


def attach_run(sender: Any, law: str, cfg: Any, link: Any, *, flush_s: float = FLUSH_S) -> Any:
    """The :class:`RunTelemetry` of one law on its link (after bring-up: it watches the master)."""
    if sender is None:
        return None
    try:
        from .stream import RunTelemetry

        return RunTelemetry(sender, law, cfg, link, flush_s=flush_s)
    except Exception as err:  # noqa: BLE001 - telemetry never stops a run
        say(f"{law}: telemetry off: {type(err).__name__}: {err}")
        sender.kill()
        return None


def open_run(spec: TelemetrySpec, law: str, cfg: Any, link: Any) -> Any:
    """:func:`prepare_run` and :func:`attach_run` at once (a link without drives to wait for)."""
    return attach_run(prepare_run(spec, law, cfg), law, cfg, link, flush_s=spec.flush_s)


__all__ = ["MODES", "TelemetrySpec", "TelemetrySession", "add_arguments", "parse_choice", "open_run",
           "telemetry_maker", "wrap_factory", "listening", "free_port", "rerun_executable", "open_stream"]
