"""drivers/mavlink_link.py on real transports: UDP on 127.0.0.1, TCP with a peer that drops and comes
back, and a serial port on a pseudo-terminal. Corrupt frames are counted, never fatal."""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import tty

from pymavlink.dialects.v20 import ardupilotmega as mav2

from drivers.mavlink_link import LinkError, MavlinkLink


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def frame(msg: object, sysid: int, compid: int = 1, seq: int = 0) -> bytes:
    mav = mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    return bytes(msg.pack(mav))  # type: ignore[attr-defined]


def heartbeat(sysid: int, compid: int = 1, seq: int = 0) -> bytes:
    return frame(mav2.MAVLink_heartbeat_message(12, 3, 0, 0, 4, 3), sysid, compid, seq)


def test_udp_bad_crc_counted_and_subscriptions_filter() -> None:
    """GIVEN a udpin link and a raw UDP sender
    WHEN it sends garbage, a frame with a broken CRC, and good frames from two systems
    THEN the bad ones are counted, the good ones delivered, and each subscriber sees only its sysid; the
    link answers the peer it heard from."""
    port = free_port()

    async def scenario() -> None:
        async with MavlinkLink(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1) as link:
            only_7 = link.subscribe("HEARTBEAT", sysid=7)
            everyone = link.subscribe()
            peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            peer.setblocking(False)
            try:
                assert not link.send(mav2.MAVLink_heartbeat_message(12, 3, 0, 0, 4, 3))  # nobody heard yet
                broken = bytearray(heartbeat(7))
                broken[-1] ^= 0x55
                peer.sendto(b"\x00\x13garbage\xfd\x01", ("127.0.0.1", port))
                peer.sendto(bytes(broken), ("127.0.0.1", port))
                peer.sendto(heartbeat(9) + heartbeat(7, seq=1), ("127.0.0.1", port))  # two in one datagram
                got7 = await only_7.get(5.0)
                assert got7.get_srcSystem() == 7
                first, second = await everyone.get(5.0), await everyone.get(5.0)
                assert {first.get_srcSystem(), second.get_srcSystem()} == {7, 9}
                assert link.stats.bad_frames >= 1 and link.stats.received == 2
                assert link.last_heard(7) is not None and link.last_heard(8) is None
                # udpin answers whoever it heard from
                assert link.send(mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
                loop = asyncio.get_running_loop()
                data = await asyncio.wait_for(loop.sock_recv(peer, 1024), 5.0)
                assert data[0] == 0xFD and data[5] == 1  # MAVLink 2, from system 1
            finally:
                peer.close()
        assert only_7.closed  # closing the link ends its subscriptions

    asyncio.run(asyncio.wait_for(scenario(), 20.0))


def test_tcp_peer_drop_and_reconnect() -> None:
    """GIVEN a TCP server that sends one heartbeat and hangs up
    WHEN the link loses the connection
    THEN its upkeep (``run()``, in a TaskGroup) reconnects and it hears the next heartbeat; the refused open names
    the URI."""
    port = free_port(socket.SOCK_STREAM)

    async def scenario() -> None:
        accepted = 0

        async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            nonlocal accepted
            accepted += 1
            writer.write(heartbeat(3, seq=accepted))
            await writer.drain()
            await asyncio.sleep(0.2)
            writer.close()

        server = await asyncio.start_server(serve, "127.0.0.1", port)
        link = MavlinkLink(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190,
                           reconnect_interval_s=0.1)
        try:
            await link.open()
            async with asyncio.TaskGroup() as tg:
                upkeep = tg.create_task(link.run())
                with link.subscribe("HEARTBEAT") as sub:
                    a = await sub.get(5.0)
                    b = await sub.get(5.0)  # only after the reconnect
                upkeep.cancel()
            assert (a.get_seq(), b.get_seq()) == (1, 2)
            assert link.stats.reconnects >= 1
        finally:
            await link.close()
            server.close()
            await server.wait_closed()
        closed_port = free_port(socket.SOCK_STREAM)
        try:
            await MavlinkLink(f"tcp:127.0.0.1:{closed_port}", source_system=1, source_component=1).open()
        except LinkError as e:
            assert f"tcp:127.0.0.1:{closed_port}" in str(e)
        else:
            raise AssertionError("opening a closed TCP port did not fail")

    asyncio.run(asyncio.wait_for(scenario(), 20.0))


def test_serial_on_a_pseudo_terminal() -> None:
    """GIVEN a pty pair, the link on the slave as serial:PATH:115200
    WHEN the master side writes a frame in two pieces and reads what the link sends
    THEN the frame is reassembled and the link's frame arrives intact."""
    master, slave = os.openpty()
    tty.setraw(master)
    path = os.ttyname(slave)

    async def scenario() -> None:
        async with MavlinkLink(f"serial:{path}:115200", source_system=1, source_component=1) as link:
            with link.subscribe("HEARTBEAT") as sub:
                hb = heartbeat(5)
                os.write(master, hb[:7])
                await asyncio.sleep(0.05)
                os.write(master, hb[7:])
                got = await sub.get(5.0)
                assert got.get_srcSystem() == 5
            assert link.send(mav2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
            loop = asyncio.get_running_loop()
            data = b""
            deadline = loop.time() + 5.0
            while len(data) < 21 and loop.time() < deadline:  # a v2 HEARTBEAT is 21 bytes
                await asyncio.sleep(0.02)
                with contextlib.suppress(BlockingIOError):
                    data += os.read(master, 1024)
            parsed = mav2.MAVLink(None).parse_buffer(data)
            assert parsed and parsed[0].get_type() == "HEARTBEAT" and parsed[0].get_srcSystem() == 1

    os.set_blocking(master, False)
    try:
        asyncio.run(asyncio.wait_for(scenario(), 20.0))
    finally:
        os.close(master)
        os.close(slave)


def test_an_unsigned_send_is_pymavlinks_frame_and_the_message_keeps_it() -> None:
    """GIVEN a udpout link and a UDP peer
    WHEN the link sends built messages (telemetry, a status text, a parameter)
    THEN the peer receives pymavlink's frames with the link's ids and sequence, and each message's frame and
    header are what ``msg.pack`` leaves (the recorder logs a sent message's frame)."""
    port = free_port()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", port))
    peer.settimeout(5.0)
    msgs = [mav2.MAVLink_heartbeat_message(12, 3, 0, 0, 4, 3),
            mav2.MAVLink_attitude_message(1234, 0.1, -0.2, 2.5, 0.0, 0.0, 0.0),
            mav2.MAVLink_global_position_int_message(1000, 231512345, -823598765, -1500, 1500, 10, -20, 0, 9000),
            mav2.MAVLink_statustext_message(6, b"mission: RUNNING"),
            mav2.MAVLink_param_value_message(b"WP_RADIUS", 2.5, 9, 120, 9)]

    async def scenario() -> None:
        async with MavlinkLink(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191) as link:
            for i, msg in enumerate(msgs):
                assert link.send(msg)
                got = peer.recv(512)
                want = frame(type(msg)(*(getattr(msg, f) if type(msg).fieldtypes[k] != "char"  # type: ignore
                                         else getattr(msg, f"_{f}_raw")
                                         for k, f in enumerate(type(msg).fieldnames))), 1, 191, seq=i)
                assert got == want, type(msg).__name__
                assert bytes(msg.get_msgbuf()) == want
                h = msg.get_header()
                assert (h.seq, h.srcSystem, h.srcComponent, h.mlen) == (i, 1, 191, want[1])
                assert bytes(msg.get_payload()) == want[10:-2] and msg.get_crc() == want[-2] | want[-1] << 8

    try:
        asyncio.run(scenario())
    finally:
        peer.close()
