"""Transport seam: UDP over loopback and memory, parsing, malformed input counted."""

from __future__ import annotations

import asyncio
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

from ftc_link.errors import LinkConfigError as ConfigError
from ftc_service.errors import TransportClosed
from ftc_link.endpoint import parse_endpoint
from ftc_link.transport import UdpTransport, memory_pair

pytestmark = pytest.mark.timeout(30)


def packet(t_ms: int = 1000) -> bytes:
    v = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return v.attitude_encode(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(v)


@pytest.mark.parametrize("text", ["udp:1.2.3.4:5", "udpout:127.0.0.1", "udpin:127.0.0.1:x",
                                  "udpout:127.0.0.1:0", "udpin::14550", "tcp:a:1"])
def test_bad_endpoints_are_refused_with_the_expected_form(text):
    with pytest.raises(ConfigError, match="udpin|port|host"):
        parse_endpoint(text)


def test_endpoint_parses():
    ep = parse_endpoint("udpout:127.0.0.1:14560")
    assert (ep.mode, ep.host, ep.port) == ("udpout", "127.0.0.1", 14560)
    assert str(ep) == "udpout:127.0.0.1:14560"


def test_memory_pair_delivers_parsed_messages_and_counts_garbage():
    async def main():
        a, b = memory_pair()
        await a.send(packet(1) + packet(2))  # two packets in one datagram
        b.feed(b"\x00garbage\xff" * 3)
        b.feed(packet(3)[:-4])  # cut short
        bad_crc = bytearray(packet(4))
        bad_crc[-1] ^= 0xFF
        b.feed(bytes(bad_crc))
        await a.send(packet(5))
        got = [(await b.recv()).time_boot_ms for _ in range(3)]
        assert got == [1, 2, 5]
        assert b.stats.received == 3
        assert b.stats.malformed >= 3
        b.close()
        with pytest.raises(TransportClosed):
            await b.recv()
    asyncio.run(main())


def test_udp_out_and_in_over_loopback():
    async def main():
        server = await UdpTransport.open("udpin:127.0.0.1:0")
        host, port = server.local_address
        client = await UdpTransport.open(f"udpout:{host}:{port}")
        await server.send(packet(9))  # nobody heard yet: dropped and counted
        assert server.stats.unsent == 1
        await client.send(packet(10))
        msg = await asyncio.wait_for(server.recv(), 5)
        assert msg.time_boot_ms == 10 and msg.get_srcSystem() == 1
        assert bytes(msg.get_msgbuf()) == packet(10)
        await server.send(packet(11))  # back to the peer heard from
        assert (await asyncio.wait_for(client.recv(), 5)).time_boot_ms == 11
        # a udpout socket is connected: a third socket's datagrams never reach it; the
        # udpin side counts garbage and keeps serving
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            raw.sendto(b"\xfd\x09garbage-not-mavlink", client.local_address)
            raw.sendto(packet(99), client.local_address)
            raw.sendto(b"hello", server.local_address)
            raw.sendto(b"\xfd\x09garbage-not-mavlink", server.local_address)
        await server.send(packet(12))
        assert (await asyncio.wait_for(client.recv(), 5)).time_boot_ms == 12
        assert client.stats.malformed == 0 and client.stats.received == 2
        await client.send(packet(13))
        assert (await asyncio.wait_for(server.recv(), 5)).time_boot_ms == 13
        assert server.stats.malformed == 2
        assert len(server._peers) == 1  # garbage never makes its sender a peer
        pending = asyncio.ensure_future(client.recv())
        await asyncio.sleep(0)
        client.close()
        with pytest.raises(TransportClosed):
            await asyncio.wait_for(pending, 5)
        server.close()
    asyncio.run(main())


def test_udp_open_reports_a_port_in_use():
    async def main():
        first = await UdpTransport.open("udpin:127.0.0.1:0")
        port = first.local_address[1]
        with pytest.raises(ConfigError, match="cannot open"):
            await UdpTransport.open(f"udpin:127.0.0.1:{port}")
        first.close()
    asyncio.run(main())


def test_udp_arrival_time_counts_the_wait_in_the_socket():
    """A datagram that waits in the socket while the loop is busy keeps its arrival time
    (the kernel's stamp), so the daemon's latency includes that wait."""
    import sys
    import time

    async def main():
        server = await UdpTransport.open("udpin:127.0.0.1:0")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            raw.sendto(packet(1), server.local_address)  # warm-up: stamping is on from here
            await asyncio.wait_for(server.recv(), 5)
            raw.sendto(packet(2), server.local_address)
            sent_ns = time.perf_counter_ns()
            time.sleep(0.05)  # the loop is busy: the datagram waits in the socket
            msg = await asyncio.wait_for(server.recv(), 5)
        read_ns = time.perf_counter_ns()
        server.close()
        return msg._ftc_rx_ns - sent_ns, read_ns - msg._ftc_rx_ns

    after_send_ns, age_ns = asyncio.run(main())
    if sys.platform.startswith("linux"):
        assert -1_000_000 < after_send_ns < 5_000_000  # stamped on arrival, not when read
        assert age_ns >= 50_000_000
    else:
        assert after_send_ns >= 50_000_000
