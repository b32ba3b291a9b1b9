"""The client against a scripted misbehaving controller: resync, length cap, bad replies, truncation."""

from __future__ import annotations

import asyncio
import struct

import pytest

from nbs_edge.drivers.kinova.client import KortexClient, KortexConnectionLost
from nbs_edge.drivers.kinova.codec import (
    MAGIC,
    UID,
    FrameHeader,
    FrameType,
    KortexFrame,
    KortexProtocolError,
    SubError,
    TcpDeframer,
    decode_frame,
    encode_frame,
    encode_tcp,
    tcp_record,
)
from nbs_edge.drivers.kinova.proto import pb
from tests.kinova.conftest import run


def _reply(req: KortexFrame, payload: bytes = b"", uid: int | None = None, **kw) -> bytes:
    h = FrameHeader.for_uid(FrameType.RESPONSE, req.header.uid if uid is None else uid,
                            message_id=req.header.message_id, session_id=7, **kw)
    return tcp_record(encode_frame(KortexFrame(h, payload)))


async def _scripted(script):
    """A server that answers the n-th request (after CreateSession) with ``script[n](request)``."""

    async def handle(reader, writer):
        deframer = TcpDeframer()
        n = 0
        while data := await reader.read(65536):
            for body in deframer.feed(data):
                req = decode_frame(body)
                if req.header.uid in (UID.CreateSession, UID.KeepAlive):
                    writer.write(_reply(req))
                else:
                    out = script[n](req)
                    n += 1
                    if out is None:
                        writer.close()
                        return
                    writer.write(out)

    return await asyncio.start_server(handle, "127.0.0.1", 0)


STATE = pb.ArmStateInformation(active_state=pb.ARMSTATE_SERVOING_READY).SerializeToString()


def test_client_resyncs_skips_over_cap_and_types_bad_replies():
    script = [
        lambda r: b"\x00garbage\x07xE" + _reply(r, STATE),  # resync on the magic
        lambda r: MAGIC + struct.pack(">I", 5000) + b"\x00" * 5000 + _reply(r, STATE),  # over the 1 KiB cap
        lambda r: _reply(r, b"\x0a\xff"),  # garbage payload
        lambda r: _reply(r, uid=0x2FFFF),  # unknown function id
        lambda r: tcp_record(pb.Frame(header=pb.Header(frame_info=0x23000000, message_info=r.header.message_id,
                                                       service_info=0x100200AF)).SerializeToString()),  # version 2
        lambda r: _reply(r, STATE),
    ]

    async def scenario():
        server = await _scripted(script)
        port = server.sockets[0].getsockname()[1]
        client = KortexClient("127.0.0.1", port, max_frame=1024, request_timeout=1.0)
        await client.connect("u", "p", udp=False)
        assert client.session_id == 7
        assert await client.get_arm_state() == pb.ARMSTATE_SERVOING_READY
        assert await client.get_arm_state() == pb.ARMSTATE_SERVOING_READY
        with pytest.raises(KortexProtocolError) as e:
            await client.get_arm_state()
        assert e.value.sub_error == SubError.PAYLOAD_DECODING_ERR
        with pytest.raises(KortexProtocolError) as e:
            await client.get_arm_state()
        assert e.value.sub_error == SubError.UNSUPPORTED_METHOD
        with pytest.raises(KortexProtocolError) as e:
            await client.get_arm_state()
        assert e.value.sub_error == SubError.INCOMPATIBLE_HEADER_VERSION
        assert await client.get_arm_state() == pb.ARMSTATE_SERVOING_READY
        assert client.stats.protocol_errors >= 4 and client.connected  # + the payload error, on its future
        await client.close()
        await asyncio.sleep(0.05)  # let the handler see EOF
        server.close()

    run(scenario())


def test_truncated_reply_then_eof_closes_with_a_typed_error():
    script = [lambda r: _reply(r, STATE)[:-3]]

    async def scenario():
        async def handle(reader, writer):
            deframer = TcpDeframer()
            while data := await reader.read(65536):
                for body in deframer.feed(data):
                    req = decode_frame(body)
                    if req.header.uid == UID.CreateSession:
                        writer.write(_reply(req))
                    elif req.header.uid == UID.GetArmState:
                        writer.write(script[0](req))
                        await writer.drain()
                        writer.close()
                        return

        server = await asyncio.start_server(handle, "127.0.0.1", 0)
        client = KortexClient("127.0.0.1", server.sockets[0].getsockname()[1], request_timeout=5.0)
        await client.connect("u", "p", udp=False)
        with pytest.raises(KortexConnectionLost, match="truncated"):
            await client.get_arm_state()
        assert not client.connected
        await client.close()
        await asyncio.sleep(0.05)  # let the handler see EOF
        server.close()

    run(scenario(), timeout=10)


def test_error_reply_without_error_payload_uses_frame_info():
    async def scenario():
        server = await _scripted([lambda r: _reply(r, error_code=3, sub_error_code=SubError.ROBOT_IN_FAULT)])
        client = KortexClient("127.0.0.1", server.sockets[0].getsockname()[1])
        await client.connect("u", "p", udp=False)
        from nbs_edge.errors import ArmFaultError

        with pytest.raises(ArmFaultError, match="ROBOT_IN_FAULT"):
            await client.get_arm_state()
        await client.close()
        await asyncio.sleep(0.05)  # let the handler see EOF
        server.close()

    run(scenario())


def test_encode_tcp_is_what_the_scripted_server_reads():
    rec = encode_tcp(KortexFrame(FrameHeader.for_uid(FrameType.REQUEST, UID.Stop, message_id=3)))
    assert decode_frame(TcpDeframer().feed(rec)[0]).header.uid == UID.Stop
