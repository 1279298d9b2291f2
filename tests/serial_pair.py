"""A serial null-modem cable made of two pseudo-terminal pairs, for tests.

Each end is a real tty device (``/dev/pts/N``) that pyserial opens like a USB
radio; a thread copies bytes between the two master sides. The cable can be
cut and restored (a link loss), and can inject bytes (garbage, truncated
MAVLink frames) towards either end. Every wait is bounded; `close` stops the
thread and closes every descriptor.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import tty


class NullModem:
    def __init__(self) -> None:
        self._a_master, a_slave = os.openpty()
        self._b_master, b_slave = os.openpty()
        for fd in (a_slave, self._a_master, self._b_master, b_slave):
            tty.setraw(fd)
        self.a_path, self.b_path = os.ttyname(a_slave), os.ttyname(b_slave)
        self._slaves = (a_slave, b_slave)  # kept open so the devices exist while the cable does
        self.connected = threading.Event()
        self.connected.set()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.copied = 0
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="null-modem", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        peers = {self._a_master: self._b_master, self._b_master: self._a_master}
        while not self._stop.is_set():
            ready, _, _ = select.select(list(peers), [], [], 0.05)
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                except OSError:
                    continue
                if not self.connected.is_set():
                    self.dropped += len(data)
                    continue
                self._write(peers[fd], data)

    def _write(self, fd: int, data: bytes) -> None:
        with self._lock:
            try:
                os.write(fd, data)
                self.copied += len(data)
            except OSError:
                self.dropped += len(data)

    def inject(self, data: bytes, towards: str = "b") -> None:
        """Write ``data`` into the cable so the ``towards`` end ("a" or "b") reads it."""
        self._write(self._b_master if towards == "b" else self._a_master, data)

    def cut(self) -> None:
        self.connected.clear()

    def restore(self) -> None:
        self.connected.set()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for fd in (self._a_master, self._b_master, *self._slaves):
            with contextlib.suppress(OSError):
                os.close(fd)
