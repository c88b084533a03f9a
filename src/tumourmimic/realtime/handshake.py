"""The host's side of the handshake: HELLO until HELLO_ACK and sensor frame 0 are in.

Shared by the control loop (:class:`tumourmimic.realtime.loop.RemoteLoop`) and the valve
identification over the link (:class:`tumourmimic.realtime.identify.LinkPlant`).
"""

from __future__ import annotations

import select
import socket
from collections.abc import Callable

from tumourmimic.realtime import protocol as pr
from tumourmimic.realtime.scheduler import clock

#: HELLO is sent again after this long without an answer, s.
HELLO_RESEND_S = 0.2


def handshake(sock: socket.socket, hello: bytes, send: Callable[[bytes], None],
              recv: Callable[[], pr.Frame | None], timeout_s: float, url: str,
              error: Callable[..., Exception]
              ) -> tuple[pr.HelloAck, pr.SensorFrame, float]:
    """Send ``hello`` until the box's HELLO_ACK and SENSOR 0 have come.

    ``recv()`` returns one decoded frame of this session or None; ``send(data)`` sends one
    datagram. Returns ``(ack, sensor frame 0, clock() when it came)``; after
    ``timeout_s`` without them raises ``error(text, source="io_url")``.
    """
    end = clock() + timeout_s
    ack: pr.HelloAck | None = None
    next_send = 0.0
    while True:
        now = clock()
        if now >= end:
            raise error(f"no answer from {url} within {timeout_s:g} s (is 'tumourmimic twin "
                        "serve' or the rig's box running there?)", source="io_url")
        if now >= next_send:
            send(hello)
            next_send = now + HELLO_RESEND_S
        select.select([sock], [], [], min(0.05, max(0.0, end - now)))
        while True:
            frame = recv()
            if frame is None:
                break
            if isinstance(frame, pr.HelloAck):
                ack = frame
            elif isinstance(frame, pr.SensorFrame) and ack is not None and frame.seq == 0:
                return ack, frame, clock()
