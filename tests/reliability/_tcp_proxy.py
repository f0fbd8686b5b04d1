"""A loopback TCP proxy that a test can cut and restore: the zenoh link between ground and sim.

The ground connects to the proxy's port, the proxy to the sim's zenoh listener. ``cut()`` closes
every proxied connection and refuses new ones (the ground's zenoh keeps trying to reconnect);
``restore()`` accepts again. ``uplink_only()`` keeps forwarding ground → vehicle but drops
everything the vehicle sends (telecommands arrive, their reports and telemetry are lost), which
is how a link can fail between a command's execution and its acknowledgement; ``blackhole()``
drops both ways without closing anything.
"""

from __future__ import annotations

import contextlib
import socket
import threading


class TcpProxy:
    """Forward 127.0.0.1:``port`` to 127.0.0.1:``target_port``.

    Args:
        port: Listening port (loopback).
        target_port: The sim's zenoh listener port (loopback).
    """

    def __init__(self, port: int, target_port: int) -> None:
        self.port, self.target_port = port, target_port
        self._lock = threading.Lock()
        self._conns: list[tuple[socket.socket, socket.socket]] = []
        self._open = True
        self._downlink = True
        self._uplink = True
        self._stop = threading.Event()
        self._srv = socket.create_server(("127.0.0.1", port), reuse_port=False)
        self._srv.settimeout(0.1)
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    @property
    def endpoint(self) -> str:
        """The zenoh endpoint the ground connects to."""
        return f"tcp/127.0.0.1:{self.port}"

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                client, _ = self._srv.accept()
            except (TimeoutError, OSError):
                continue
            if not self._open:
                client.close()
                continue
            try:
                upstream = socket.create_connection(("127.0.0.1", self.target_port), timeout=2)
            except OSError:
                client.close()
                continue
            for s in (client, upstream):
                s.settimeout(None)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._conns.append((client, upstream))
            threading.Thread(target=self._pump, args=(client, upstream, True),
                             daemon=True).start()
            threading.Thread(target=self._pump, args=(upstream, client, False),
                             daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket, uplink: bool) -> None:
        try:
            while True:
                data = src.recv(65536)
                if not data:
                    break
                if self._uplink if uplink else self._downlink:
                    dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)
                s.close()

    def uplink_only(self) -> None:
        """Keep forwarding to the vehicle; drop what it sends."""
        self._downlink = False

    def blackhole(self) -> None:
        """Keep the connections open but drop everything both ways (a link that fails
        without closing: the ground notices only when the zenoh lease expires)."""
        self._uplink = self._downlink = False

    def cut(self) -> None:
        """Close every connection and refuse new ones."""
        self._open = False
        with self._lock:
            conns, self._conns = self._conns, []
        for pair in conns:
            for s in pair:
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)
                s.close()

    def restore(self) -> None:
        """Accept connections again (forwarding both ways)."""
        self._uplink = self._downlink = True
        self._open = True

    def close(self) -> None:
        """Stop the proxy."""
        self.cut()
        self._stop.set()
        self._thread.join(2)
        self._srv.close()
