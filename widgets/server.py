"""The meshcat server process and the socket that talks to it (meshcat-python 0.3.2).

* The servers listen on 127.0.0.1 only. meshcat's stock ``ZMQWebSocketBridge`` binds its zmq
  socket to 127.0.0.1 but its tornado web server with ``app.listen(port)``, i.e. on every
  interface (meshcat-dev/meshcat-python issue #14). :class:`Server` runs the same bridge from
  ``python -m widgets.server --serve`` with the web server bound to loopback, in a session of
  its own, and the child ends itself when its parent (the kernel) is gone.
* One request at a time on the zmq socket (:class:`Window`): JupyterLab 4 sends widget
  messages on a kernel subshell, so ipywidgets callbacks run in a thread of their own,
  possibly while a cell runs in the main one; a lock serializes every request (a zmq socket
  must never be used by two threads at once). It times out instead of hanging the kernel.
* :class:`RecordingWindow` keeps the commands instead (headless tests).

The scene API on top of a window is :mod:`widgets.viewer`.
"""
from __future__ import annotations

import argparse
import os
import select
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import IO, Any

LOOPBACK = "127.0.0.1"


# --------------------------------------------------------------------------------------------
# The server process
# --------------------------------------------------------------------------------------------
def serve(parent_pid: int) -> None:
    """Run meshcat's zmq <-> websocket bridge with every socket on loopback (child process).

    Prints ``zmq_url=`` and ``web_url=`` lines, then silences stdout (nobody reads it any more,
    and a full pipe would block the server) and serves until the parent process is gone.
    """
    import tornado.ioloop
    from meshcat.servers import zmqserver

    class _LoopbackBridge(zmqserver.ZMQWebSocketBridge):
        def make_app(self):
            app = super().make_app()
            listen = app.listen
            # The stock bridge calls app.listen(port): every interface. Pin the address.
            app.listen = lambda port, **kw: listen(port, address=LOOPBACK, **kw)
            return app

    bridge = _LoopbackBridge(host=LOOPBACK)
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)

    def watch_parent() -> None:
        # A kernel killed with SIGKILL runs no atexit hook: the server ends itself.
        if os.getppid() != parent_pid:
            tornado.ioloop.IOLoop.current().stop()

    tornado.ioloop.PeriodicCallback(watch_parent, 500).start()
    bridge.run()


class Server:
    """A meshcat server child process and the urls it announced."""

    def __init__(self, timeout_s: float = 30.0):
        repo_root = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (repo_root, env.get("PYTHONPATH")) if p)
        self._log = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            [sys.executable, "-u", "-m", "widgets.server", "--serve",
             "--parent-pid", str(os.getpid())],
            stdout=subprocess.PIPE, stderr=self._log, stdin=subprocess.DEVNULL, env=env,
            start_new_session=True)  # an interrupted cell must not take the server down
        try:
            self.zmq_url = self._read_line("zmq_url=", timeout_s)
            self.web_url = self._read_line("web_url=", timeout_s)
        except BaseException:
            self.stop()
            raise
        self._stdout().close()

    def _stdout(self) -> IO[bytes]:
        assert self.proc.stdout is not None  # started with stdout=PIPE
        return self.proc.stdout

    def _read_line(self, prefix: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        line = b""
        while not line.endswith(b"\n"):
            left = deadline - time.monotonic()
            if self.proc.poll() is not None or left <= 0:
                raise RuntimeError(f"meshcat server did not start: {self._log_tail()}")
            ready, _, _ = select.select([self._stdout()], [], [], min(left, 0.2))
            if ready:
                chunk = os.read(self._stdout().fileno(), 1)
                if not chunk:
                    continue
                line += chunk
        text = line.decode("utf-8").strip()
        if not text.startswith(prefix):
            raise RuntimeError(f"meshcat server said {text!r}, expected {prefix}...")
        return text[len(prefix):]

    def _log_tail(self) -> str:
        self._log.seek(0)
        return self._log.read().decode("utf-8", "replace").strip()[-2000:] or "(no output)"

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout_s)
        self._log.close()


class Window:
    """What meshcat's ``Visualizer`` needs from a window: ``send``, ``get_scene``, ``web_url``.

    Unlike meshcat's ``ViewerWindow`` its zmq socket times out instead of hanging the kernel
    when the server is gone, and it never starts a server of its own.
    """

    def __init__(self, zmq_url: str, web_url: str, timeout_s: float = 10.0):
        import zmq
        self._zmq = zmq
        self._lock = threading.Lock()
        self.zmq_url = zmq_url
        self.web_url = web_url
        self._socket: Any = zmq.Context.instance().socket(zmq.REQ)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.RCVTIMEO, int(timeout_s * 1000))
        self._socket.setsockopt(zmq.SNDTIMEO, int(timeout_s * 1000))
        # After a timeout a plain REQ socket refuses to send again; relaxed mode recovers.
        self._socket.setsockopt(zmq.REQ_RELAXED, 1)
        self._socket.setsockopt(zmq.REQ_CORRELATE, 1)
        self._socket.connect(zmq_url)

    def _request(self, frames: list[bytes]) -> bytes:
        with self._lock:  # one request-reply at a time, whatever thread asks
            try:
                self._socket.send_multipart(frames)
                return self._socket.recv()
            except self._zmq.Again:
                raise RuntimeError(f"meshcat server at {self.zmq_url} did not answer") from None

    def send(self, command) -> None:
        import umsgpack
        data = command.lower()
        self._request([data["type"].encode("utf-8"), data["path"].encode("utf-8"),
                       umsgpack.packb(data)])

    def get_scene(self) -> str:
        return self._request([b"get_scene"]).decode("utf-8")

    def close(self) -> None:
        with self._lock:
            self._socket.close(linger=0)


class RecordingWindow:
    """A window that keeps the lowered commands instead of sending them.

    For headless tests: ``Viewer(window=RecordingWindow())`` runs every scene function without
    a server, and ``commands`` holds what would have gone out, in order.
    """

    web_url = "about:blank"

    def __init__(self) -> None:
        self.commands: list[dict] = []

    def send(self, command) -> None:
        self.commands.append(command.lower())

    def get_scene(self) -> str:
        raise RuntimeError("a RecordingWindow has no server to build a static scene")

    def close(self) -> None:
        pass


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(description="SPCP's loopback-only meshcat server")
    _parser.add_argument("--serve", action="store_true", required=True)
    _parser.add_argument("--parent-pid", type=int, required=True)
    serve(_parser.parse_args().parent_pid)
