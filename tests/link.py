"""A TCP link between two zenoh routers that a test can cut: a forwarder on loopback.

``Link(target_port)`` listens on a free loopback port and forwards every connection to
``target_port``. ``cut()`` closes every connection and refuses new ones (a link that
drops: the routers see it at once); ``silence()`` keeps the connections open and forwards
nothing (a link that goes quiet: the routers see it when zenoh's lease runs out);
``heal()`` undoes either."""

from __future__ import annotations

import select
import socket
import threading
from contextlib import suppress


class Link:
    def __init__(self, target_port: int) -> None:
        self.target = ("127.0.0.1", target_port)
        self._server = socket.socket()
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind(("127.0.0.1", 0))
        self._server.listen(16)
        self.port = int(self._server.getsockname()[1])
        self.up = True
        self.quiet = False
        self.connections = 0
        self._lock = threading.Lock()
        self._open: list[socket.socket] = []
        self._closed = False
        threading.Thread(target=self._accept, daemon=True).start()

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def _accept(self) -> None:
        while not self._closed:
            try:
                near, _ = self._server.accept()
            except OSError:
                return
            if not self.up:
                near.close()
                continue
            try:
                far = socket.create_connection(self.target, timeout=2.0)
            except OSError:
                near.close()
                continue
            with self._lock:
                self._open += [near, far]
                self.connections += 1
            threading.Thread(target=self._pump, args=(near, far), daemon=True).start()

    def _pump(self, a: socket.socket, b: socket.socket) -> None:
        try:
            while True:
                ready, _, _ = select.select([a, b], [], [], 0.2)
                if self.quiet:
                    continue
                for s in ready:
                    data = s.recv(65536)
                    if not data:
                        raise OSError("closed")
                    (b if s is a else a).sendall(data)
        except (OSError, ValueError):
            pass
        for s in (a, b):
            with suppress(OSError):
                s.close()

    def cut(self) -> None:
        self.up = False
        with self._lock:
            for s in self._open:
                with suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)
                with suppress(OSError):
                    s.close()
            self._open = []

    def silence(self) -> None:
        self.quiet = True

    def heal(self) -> None:
        self.quiet = False
        self.up = True

    def close(self) -> None:
        self._closed = True
        self.cut()
        with suppress(OSError):
            self._server.close()
