"""A robot link on a free loopback port in a thread (:class:`Running`) and a line client
(:class:`Client`): what the robot-link and registry tests talk to it with."""

from __future__ import annotations

import asyncio
import socket
import threading
import time

from eyetohand.service.robotlink import RobotLink


class Running:
    """A :class:`RobotLink` listening on a free loopback port, on an event loop in a thread."""

    def __init__(self, link: RobotLink):
        self.link = link
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        asyncio.run_coroutine_threadsafe(link.start("127.0.0.1", 0), self.loop).result(10)
        self.port = link.port

    def connect(self, timeout: float = 10.0) -> "Client":
        return Client(socket.create_connection(("127.0.0.1", self.port), timeout=timeout))

    def wait_connections(self, n: int, within: float = 10.0) -> int:
        """Poll until the link has ``n`` open connections (or ``within`` s pass); the count then."""
        end = time.monotonic() + within
        while self.link.connections != n and time.monotonic() < end:
            time.sleep(0.01)
        return self.link.connections

    def stop(self) -> None:
        asyncio.run_coroutine_threadsafe(self.link.close(), self.loop).result(10)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)
        self.loop.close()


class Client:
    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.file = sock.makefile("rb")

    def send(self, data: bytes | str) -> None:
        self.sock.sendall(data.encode() if isinstance(data, str) else data)

    def ask(self, line: str) -> str:
        self.send(line + "\n")
        return self.reply()

    def reply(self) -> str:
        got = self.file.readline()
        assert got.endswith(b"\n"), f"the server closed the connection (got {got!r})"
        return got[:-1].decode("ascii")

    def closed_by_server(self) -> bool:
        return self.file.readline() == b""

    def close(self) -> None:
        self.file.close()
        self.sock.close()
