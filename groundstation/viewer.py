"""The rerun viewer as a process this package drives: started on a file, asked what it loaded.

``rerun FILE`` (the binary in the rerun-sdk wheel) loads the file in the background and
plays it from the start; whether it loaded anything, and what, is not in its exit code
or its output. The viewer serves a control API (``ViewerControlService``, gRPC on its
``--port``) and the same binary ships an MCP server for it (``rerun mcp --endpoint
URL``), a JSON-RPC 2.0 peer on stdin/stdout. :class:`Viewer` starts both and talks MCP:

- ``viewer_get_state``: the open recordings, their timelines with recorded ranges and
  time cursors, the views of the active blueprint with the errors each view reports;
- ``viewer_set_time_cursor``: seek and pause;
- ``viewer_query_view_latest_at``: an entity's components as a view sees them at a time
  (this also makes the viewer stream in the data it has not loaded yet);
- ``viewer_save_screenshot``: the whole window, or one view, to a PNG;
- ``viewer_get_logs``: the warnings and errors the user would see (a file that failed to
  load says so there).

Everything binds to loopback: the viewer's ``--bind 127.0.0.1 --port 0`` (its chosen port
is read from its log line ``Listening for gRPC connections on 127.0.0.1:PORT``). Every
wait is bounded; :meth:`Viewer.close` ends both processes by their pids.

Tested against rerun 0.46 (``tests/groundstation/test_replay.py``); the tool names and
JSON shapes are rerun's and may change with a minor version, which is why pyproject pins
``rerun-sdk`` to the minor version the tests prove (docs/decisions.md: "rerun pin").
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
from collections import deque
from pathlib import Path

#: How long the viewer may take to print its gRPC port.
START_TIMEOUT_S = 30.0
#: How long one MCP call may take.
CALL_TIMEOUT_S = 30.0
MCP_PROTOCOL = "2025-03-26"

_LISTEN = re.compile(r"Listening for gRPC connections on ([0-9.]+):(\d+)")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
#: A viewer log line about loading data ("reload" in an X11 complaint is not one).
_ABOUT_LOADING = re.compile(r"\bload|\brrd\b|data.source")


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when this process dies, even by SIGKILL (Linux)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


_PREEXEC = _die_with_parent if sys.platform == "linux" else None


class ViewerError(RuntimeError):
    """The viewer could not be started, driven, or did not load what it was given.

    The message is one line (the viewer's own multi-line messages are joined)."""

    def __init__(self, message: str):
        super().__init__("; ".join(ln.strip(" -") for ln in str(message).splitlines()
                                   if ln.strip(" -")))


def _clean(line: str) -> str:
    return _ANSI.sub("", line).strip()


class _Reader(threading.Thread):
    """Collects a pipe's lines (ANSI colours stripped) so that it never fills."""

    def __init__(self, pipe, keep: int = 2000):
        super().__init__(daemon=True)
        self.pipe = pipe
        self.lines: deque[str] = deque(maxlen=keep)
        self.cond = threading.Condition()
        self.eof = False

    def run(self) -> None:
        for raw in iter(self.pipe.readline, ""):
            with self.cond:
                self.lines.append(_clean(raw))
                self.cond.notify_all()
        with self.cond:
            self.eof = True
            self.cond.notify_all()

    def wait_for(self, pattern: re.Pattern, timeout_s: float) -> re.Match | None:
        end = time.monotonic() + timeout_s
        seen = 0
        with self.cond:
            while True:
                lines = list(self.lines)
                for line in lines[seen:] if seen <= len(lines) else lines:
                    m = pattern.search(line)
                    if m:
                        return m
                seen = len(lines)
                left = end - time.monotonic()
                if self.eof or left <= 0:
                    return None
                self.cond.wait(min(left, 0.2))


class Viewer:
    """A rerun viewer on ``paths`` and an MCP session with it.

    ``headless``: no window (``--headless --renderer vulkan``, needs a Vulkan driver);
    ``window_size``: "WxH" in logical points.
    """

    def __init__(self, rerun: str, paths: list[str | Path], *, headless: bool = False,
                 window_size: str | None = None, env: dict | None = None):
        self.rerun = rerun
        self.paths = [str(p) for p in paths]
        self.headless = headless
        self.window_size = window_size
        self.env = dict(os.environ if env is None else env)
        self.env.setdefault("XDG_RUNTIME_DIR", f"/tmp/runtime-{os.getuid()}")
        Path(self.env["XDG_RUNTIME_DIR"]).mkdir(mode=0o700, parents=True, exist_ok=True)
        self.viewer: subprocess.Popen | None = None
        self.mcp: subprocess.Popen | None = None
        self._vlog: _Reader | None = None
        self._mlog: _Reader | None = None
        self._out: _Reader | None = None
        self._id = 0
        self.endpoint: str | None = None
        #: called once by :meth:`close`, after both processes ended (e.g. removing the
        #: files the viewer was given, which it may still be reading until then)
        self.on_close: list = []

    # --- processes --------------------------------------------------------------------

    @classmethod
    def attach(cls, rerun: str, endpoint: str) -> Viewer:
        """An MCP session with a viewer that is already running at ``endpoint``."""
        v = cls(rerun, [])
        v.endpoint = endpoint
        v._start_mcp()
        return v

    def start(self) -> Viewer:
        cmd = [self.rerun, *self.paths, "--bind", "127.0.0.1", "--port", "0"]
        if self.headless:
            cmd += ["--headless", "--renderer", "vulkan"]
        if self.window_size:
            cmd += ["--window-size", self.window_size]
        try:
            self.viewer = subprocess.Popen(cmd, stdin=subprocess.DEVNULL,
                                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                           text=True, env=self.env, start_new_session=True,
                                           preexec_fn=_PREEXEC)
        except OSError as exc:
            raise ViewerError(f"cannot start the viewer {self.rerun}: {exc}") from None
        self._vlog = _Reader(self.viewer.stderr)
        self._vlog.start()
        m = self._vlog.wait_for(_LISTEN, START_TIMEOUT_S)
        if m is None:
            self.close()
            raise ViewerError("the viewer did not start: " + self._last_error(self._vlog))
        self.endpoint = f"http://127.0.0.1:{m.group(2)}"
        self._start_mcp()
        return self

    def _start_mcp(self) -> None:
        self.mcp = subprocess.Popen([self.rerun, "mcp", "--endpoint", self.endpoint,
                                     "--toolsets", "viewer"],
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True, env=self.env,
                                    start_new_session=True, preexec_fn=_PREEXEC)
        self._out = _Reader(self.mcp.stdout)
        self._out.start()
        self._mlog = _Reader(self.mcp.stderr)
        self._mlog.start()
        self._request("initialize", {"protocolVersion": MCP_PROTOCOL, "capabilities": {},
                                     "clientInfo": {"name": "groundstation", "version": "1"}})
        self._send({"jsonrpc": "2.0", "method": "notifications/initialized"})

    def alive(self) -> bool:
        """The viewer runs (an attached session assumes it does)."""
        return self.viewer is None or self.viewer.poll() is None

    def wait(self) -> int:
        """Until the user closes the viewer's window; its exit code."""
        assert self.viewer is not None
        return self.viewer.wait()

    def close(self) -> None:
        """End the MCP server and the viewer: each by its pid, then anything it started
        (each leads its own session, so its process group is its pid)."""
        for p in (self.mcp, self.viewer):
            if p is None:
                continue
            for sig, wait_s in ((signal.SIGTERM, 10), (signal.SIGKILL, 10)):
                try:
                    if p.poll() is None:
                        os.kill(p.pid, sig)
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass
                try:
                    p.wait(timeout=wait_s)
                    break
                except subprocess.TimeoutExpired:
                    continue
        for p in (self.mcp,):
            if p is not None and p.stdin:
                try:
                    p.stdin.close()
                except OSError:
                    pass
        hooks, self.on_close = self.on_close, []
        for hook in hooks:
            hook()

    def __enter__(self) -> Viewer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    @staticmethod
    def _last_error(reader: _Reader | None) -> str:
        if reader is None:
            return "no output"
        lines = [ln for ln in reader.lines if ln]
        bad = [ln for ln in lines if " ERROR " in f" {ln} " or "error:" in ln.lower()
               or " WARN " in f" {ln} "]
        pick = (bad or lines or ["no output"])[-1]
        return pick[:300]

    # --- MCP ----------------------------------------------------------------------------

    def _send(self, msg: dict) -> None:
        if self.mcp is None or self.mcp.poll() is not None:
            raise ViewerError("the viewer's MCP server is not running: "
                              + self._last_error(self._mlog))
        try:
            self.mcp.stdin.write(json.dumps(msg) + "\n")
            self.mcp.stdin.flush()
        except OSError as exc:
            raise ViewerError(f"the viewer's MCP server went away: {exc}") from None

    def _request(self, method: str, params: dict) -> dict:
        self._id += 1
        rid = self._id
        self._send({"jsonrpc": "2.0", "id": rid, "method": method, "params": params})
        end = time.monotonic() + CALL_TIMEOUT_S
        assert self._out is not None
        with self._out.cond:
            while True:
                while self._out.lines:
                    line = self._out.lines.popleft()
                    try:
                        msg = json.loads(line)
                    except ValueError:
                        continue
                    if msg.get("id") == rid:
                        if "error" in msg:
                            raise ViewerError(f"{method}: {msg['error'].get('message')}")
                        return msg["result"]
                left = end - time.monotonic()
                if self._out.eof or left <= 0:
                    raise ViewerError(f"{method}: no answer from the viewer's MCP server in "
                                      f"{CALL_TIMEOUT_S:g} s: " + self._last_error(self._mlog))
                self._out.cond.wait(min(left, 0.2))

    def call(self, tool: str, **arguments) -> dict | list | str:
        """One viewer tool; its first text content, parsed as JSON when it is JSON.

        A tool that reports an error raises :class:`ViewerError` with its text.
        """
        try:
            res = self._request("tools/call", {"name": tool, "arguments": arguments})
        except ViewerError:
            self._raise_if_dead()
            raise
        texts = [c.get("text", "") for c in res.get("content", []) if c.get("type") == "text"]
        if res.get("isError"):
            self._raise_if_dead()
            raise ViewerError(f"{tool}: {' '.join(texts)[:300]}")
        if not texts:
            return {}
        try:
            return json.loads(texts[0])
        except ValueError:
            return texts[0]

    def _raise_if_dead(self) -> None:
        if self.viewer is not None:
            try:
                self.viewer.wait(timeout=0.5)
            except subprocess.TimeoutExpired:
                return
            raise ViewerError(f"the viewer exited (code {self.viewer.returncode}): "
                              + self._last_error(self._vlog))

    # --- what the viewer shows ----------------------------------------------------------

    def state(self) -> dict:
        st = self.call("viewer_get_state")
        if not isinstance(st, dict):
            raise ViewerError(f"viewer_get_state: unexpected answer {str(st)[:200]}")
        return st

    def logs(self) -> list[dict]:
        out = self.call("viewer_get_logs")
        if isinstance(out, dict):
            return list(out.get("entries") or out.get("logs") or [])
        return out if isinstance(out, list) else []

    def load_errors(self) -> list[str]:
        """The viewer's own ERROR and WARN lines about loading (its log and its stderr)."""
        found = []
        for e in self.logs():
            level = str(e.get("level", "")).upper()
            text = str(e.get("message") or e)
            about = f"{e.get('target', '')} {text}".lower()
            # about loading, not the window system's complaints (XSETTINGS under Xvfb)
            if ("ERROR" in level or "WARN" in level) and _ABOUT_LOADING.search(about):
                # multi-line messages: the reason is on the second line
                found.append(": ".join(dict.fromkeys(
                    ln.strip() for ln in text.splitlines() if ln.strip())))
        if found:
            return found
        assert self._vlog is not None
        return [ln for ln in self._vlog.lines
                if " ERROR " in f" {ln} " or "failed to load" in ln.lower()]

    def wait_recording(self, timeline: str, timeout_s: float) -> dict:
        """The first open recording with ``timeline``; ViewerError with the viewer's own
        explanation when none appears within ``timeout_s`` or the viewer dies."""
        end = time.monotonic() + timeout_s
        while True:
            if not self.alive():
                raise ViewerError("the viewer exited: " + self._last_error(self._vlog))
            st = self.state()
            for rec in st.get("recordings") or []:
                names = [tl.get("timeline", {}).get("name") for tl in rec.get("timelines", [])]
                if timeline in names:
                    return rec
            errors = self.load_errors()
            if errors:
                raise ViewerError(errors[-1][:300])
            if time.monotonic() > end:
                opened = [r.get("store_id") for r in st.get("recordings") or []]
                raise ViewerError(f"no recording with a {timeline!r} timeline after "
                                  f"{timeout_s:g} s (open: {opened or 'none'})")
            time.sleep(0.2)

    def seek(self, store_id: str, timeline: str, t_ns: int, pause: bool = True) -> None:
        args = {"store_id": store_id, "timeline": {"name": timeline}, "time": {"time": int(t_ns)}}
        if pause:
            args["play_state"] = "PLAY_STATE_PAUSED"
        self.call("viewer_set_time_cursor", **args)

    def latest_at(self, view_id: str, entity: str, timeline: str, t_ns: int,
                  components: list[str] | None = None) -> dict:
        args = {"view_id": view_id, "entity_path": entity, "timeline": {"name": timeline},
                "time": {"time": int(t_ns)}}
        if components:
            args["components"] = components
        out = self.call("viewer_query_view_latest_at", **args)
        return out if isinstance(out, dict) else {"raw": out}

    def screenshot(self, png: str | Path, view_id: str | None = None, max_size: int = 0) -> Path:
        png = Path(png).resolve()
        args = {"file_path": str(png), "max_size": int(max_size)}
        if view_id:
            args["view_id"] = view_id
        self.call("viewer_save_screenshot", **args)
        end = time.monotonic() + CALL_TIMEOUT_S
        while not (png.exists() and png.stat().st_size > 0):
            if time.monotonic() > end:
                raise ViewerError(f"the viewer did not write {png}")
            time.sleep(0.1)
        return png
