#!/usr/bin/env python3
"""A TCP proxy that injects the faults this kernel's tc cannot (no netem): delay, jitter,
reordering and duplication of what crosses it, switched at run time by a control file.

    proxy.py LISTEN_HOST:PORT CONNECT_HOST:PORT CONTROL_FILE

The control file holds one mode: `pass`, `delay MS`, `jitter MS` (a uniform random delay in
[0, MS], order kept), `reorder` (each pair of received chunks forwarded swapped) or
`duplicate` (every fourth chunk forwarded twice). It is re-read every 50 ms. Each accepted
connection gets its own upstream connection; either side closing closes both.
"""
import asyncio, os, random, sys, time

listen, connect, control = sys.argv[1], sys.argv[2], sys.argv[3]
mode = ["pass"]


async def watch_control():
    last = None
    while True:
        try:
            st = os.stat(control)
            if st.st_mtime_ns != last:
                last = st.st_mtime_ns
                with open(control) as f:
                    mode[0] = f.read().strip() or "pass"
        except FileNotFoundError:
            mode[0] = "pass"
        await asyncio.sleep(0.05)


async def pump(reader, writer):
    queue = asyncio.Queue()

    async def send():
        while True:
            due, data = await queue.get()
            if data is None:
                break
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()

    sender = asyncio.create_task(send())
    held = None
    n = 0
    try:
        while True:
            data = await reader.read(65536)
            if not data:
                break
            n += 1
            m = mode[0].split()
            now = time.monotonic()
            if m[0] == "delay":
                queue.put_nowait((now + float(m[1]) / 1000, data))
            elif m[0] == "jitter":
                # Order is kept: each chunk is due no earlier than the one before it.
                queue.put_nowait((now + random.uniform(0, float(m[1])) / 1000, data))
            elif m[0] == "reorder":
                if held is None:
                    held = data
                else:
                    queue.put_nowait((now, data))
                    queue.put_nowait((now, held))
                    held = None
            elif m[0] == "duplicate":
                queue.put_nowait((now, data))
                if n % 4 == 0:
                    queue.put_nowait((now, data))
            else:
                if held is not None:
                    queue.put_nowait((now, held))
                    held = None
                queue.put_nowait((now, data))
    except (ConnectionError, OSError):
        pass
    finally:
        queue.put_nowait((0, None))
        try:
            await sender
        except (ConnectionError, OSError):
            pass
        writer.close()


async def handle(client_reader, client_writer):
    host, port = connect.rsplit(":", 1)
    try:
        up_reader, up_writer = await asyncio.open_connection(host, int(port))
    except OSError:
        client_writer.close()
        return
    await asyncio.gather(pump(client_reader, up_writer), pump(up_reader, client_writer))


async def main():
    host, port = listen.rsplit(":", 1)
    server = await asyncio.start_server(handle, host, int(port))
    asyncio.create_task(watch_control())
    print("proxy ready", flush=True)
    async with server:
        await server.serve_forever()


asyncio.run(main())
