"""Shared test helpers: a real loopback listener that records what a bridge sends."""

import json
import socket
import threading
import time

import pytest


class Listener:
    """Accepts connections on 127.0.0.1 and records every NDJSON line per connection."""

    def __init__(self, port: int = 0):
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", port))
        self.sock.listen(8)
        self.port = self.sock.getsockname()[1]
        self.connections = []  # list of lists of decoded messages
        self.raw = []
        self.stopped = False
        self.peers = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while not self.stopped:
            try:
                c, _ = self.sock.accept()
            except OSError:
                return
            self.peers.append(c)
            msgs = []
            self.connections.append(msgs)
            threading.Thread(target=self._read, args=(c, msgs), daemon=True).start()

    def _read(self, c, msgs):
        buf = b""
        while True:
            try:
                d = c.recv(65536)
            except OSError:
                return
            if not d:
                return
            buf += d
            self.raw.append(d)
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                msgs.append(json.loads(line))

    def messages(self):
        return [m for conn in self.connections for m in conn]

    def wait_for(self, pred, timeout=5.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred(self):
                return True
            time.sleep(0.01)
        return False

    def drop_peers(self):
        for c in self.peers:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()
        self.peers.clear()

    def close(self):
        self.stopped = True
        self.drop_peers()
        self.sock.close()


@pytest.fixture
def listener():
    lst = Listener()
    yield lst
    lst.close()
