"""Userspace network faults for tests (these kernels have no netem qdisc):
an asyncio TCP proxy that delays every byte by a fixed time and stalls now
and then, and a UDP proxy that drops and reorders datagrams. Loopback only;
each runs its own event loop in a thread and stops, bounded, on `close`."""

from __future__ import annotations

import asyncio
import contextlib
import random
import threading
import time


class _Loop:
    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()

    def call(self, coro):
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(10)

    def stop(self) -> None:
        async def cancel_all() -> None:
            tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

        with contextlib.suppress(Exception):
            self.call(cancel_all())
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5)
        self.loop.close()


class DelayProxy:
    """127.0.0.1:listen_port → 127.0.0.1:target_port, each chunk delivered
    ``delay_s`` after it arrived (order kept); every ``stall_every_s`` one
    direction holds everything for an extra ``stall_s``."""

    def __init__(self, listen_port: int, target_port: int, delay_s: float = 0.2, stall_every_s: float = 7.0,
                 stall_s: float = 0.2, seed: int = 3) -> None:
        self.delay_s, self.stall_every_s, self.stall_s = delay_s, stall_every_s, stall_s
        self.target_port = target_port
        self.rng = random.Random(seed)
        self.bytes = 0
        self.stalls = 0
        self._writers: list[asyncio.StreamWriter] = []
        self._loop = _Loop()
        self._server = self._loop.call(asyncio.start_server(self._client, "127.0.0.1", listen_port))

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers.append(writer)
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.target_port)
        except OSError:
            writer.close()
            return
        self._writers.append(up_writer)
        await asyncio.gather(self._pipe(reader, up_writer), self._pipe(up_reader, writer), return_exceptions=True)

    async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

        async def deliver() -> None:
            next_stall = time.monotonic() + self.stall_every_s * self.rng.uniform(0.5, 1.5)
            while True:
                due, data = await queue.get()
                if not data:
                    break
                now = time.monotonic()
                if now >= next_stall:
                    self.stalls += 1
                    await asyncio.sleep(self.stall_s)
                    next_stall = now + self.stall_every_s * self.rng.uniform(0.5, 1.5)
                if due > time.monotonic():
                    await asyncio.sleep(due - time.monotonic())
                writer.write(data)
                await writer.drain()
                self.bytes += len(data)

        task = asyncio.ensure_future(deliver())
        try:
            while data := await reader.read(65536):
                await queue.put((time.monotonic() + self.delay_s, data))
        except (ConnectionError, OSError):
            pass
        await queue.put((0.0, b""))
        with contextlib.suppress(Exception):
            await task
        writer.close()

    def close(self) -> None:
        async def shut() -> None:
            self._server.close()
            for writer in list(self._writers):
                writer.close()

        with contextlib.suppress(Exception):
            self._loop.call(shut())
        self._loop.stop()


class LossyUdpProxy:
    """Datagrams between a peer that sends to 127.0.0.1:listen_port and
    127.0.0.1:target_port, both ways: ``loss`` of them dropped, ``reorder``
    held back and sent after the next one."""

    def __init__(self, listen_port: int, target_port: int, loss: float = 0.2, reorder: float = 0.1,
                 seed: int = 5) -> None:
        self.loss, self.reorder = loss, reorder
        self.rng = random.Random(seed)
        self.forwarded = self.dropped = self.reordered = 0
        self._loop = _Loop()
        self._front, self._back = self._loop.call(self._open(listen_port, target_port))

    async def _open(self, listen_port: int, target_port: int):
        proxy = self
        peer: dict[str, tuple[str, int] | None] = {"front": None}
        held: dict[str, bytes | None] = {"to_back": None, "to_front": None}

        def send(direction: str, transport: asyncio.DatagramTransport, data: bytes, addr) -> None:
            if proxy.rng.random() < proxy.loss:
                proxy.dropped += 1
                return
            if held[direction] is None and proxy.rng.random() < proxy.reorder:
                held[direction] = data
                proxy.reordered += 1
                return
            transport.sendto(data, addr)
            proxy.forwarded += 1
            if held[direction] is not None:
                transport.sendto(held[direction], addr)
                held[direction] = None

        class Front(asyncio.DatagramProtocol):
            def connection_made(self, transport):
                self.transport = transport

            def datagram_received(self, data, addr):
                peer["front"] = addr
                send("to_back", back.transport, data, ("127.0.0.1", target_port))

        class Back(asyncio.DatagramProtocol):
            def connection_made(self, transport):
                self.transport = transport

            def datagram_received(self, data, addr):
                if peer["front"] is not None:
                    send("to_front", front.transport, data, peer["front"])

        loop = asyncio.get_running_loop()
        _, front = await loop.create_datagram_endpoint(Front, local_addr=("127.0.0.1", listen_port))
        _, back = await loop.create_datagram_endpoint(Back, local_addr=("127.0.0.1", 0))
        return front, back

    def close(self) -> None:
        async def shut() -> None:
            self._front.transport.close()
            self._back.transport.close()

        with contextlib.suppress(Exception):
            self._loop.call(shut())
        self._loop.stop()
