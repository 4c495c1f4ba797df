"""A client of the Foxglove WebSocket protocol (subprotocol foxglove.sdk.v1), written from its
specification with the `websockets` package, that shares no code with capstep: it publishes as
Foxglove's Teleop panel does. It connects to a running viz node, advertises its channels, sends
what the server must refuse (a message on another topic, a malformed Twist, one out of range),
one turning Twist in CDR, then turning Twists in JSON at 10 Hz for SECONDS, and falls silent. It
prints one JSON object with the server's capabilities and what it sent.

usage: teleop_client.py PORT CONNECT_TIMEOUT_S SECONDS YAW_RATE
"""

import json
import struct
import sys
import time

from foxglove_ws import connect_when_up

TWIST = "geometry_msgs/msg/Twist"


def twist_json(vx, yaw_rate):
    return json.dumps(
        {"linear": {"x": vx, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": yaw_rate}}
    ).encode()


def twist_cdr(vx, yaw_rate):
    # Little-endian CDR encapsulation, then six float64 (already aligned after the header).
    return b"\x00\x01\x00\x00" + struct.pack("<6d", vx, 0.0, 0.0, 0.0, 0.0, yaw_rate)


def message(channel, payload):
    return struct.pack("<BI", 1, channel) + payload


def main():
    port, connect_timeout = int(sys.argv[1]), float(sys.argv[2])
    seconds, yaw_rate = float(sys.argv[3]), float(sys.argv[4])
    ws = connect_when_up(port, connect_timeout)
    out = {"capabilities": None, "encodings": None, "sent": {}}
    with ws:
        while out["capabilities"] is None:
            m = ws.recv(timeout=10)
            if isinstance(m, str) and json.loads(m)["op"] == "serverInfo":
                info = json.loads(m)
                out["capabilities"] = info.get("capabilities", [])
                out["encodings"] = info.get("supportedEncodings", [])
        channels = [
            {"id": 1, "topic": "/cmd_vel", "encoding": "json", "schemaName": TWIST},
            {"id": 2, "topic": "/cmd_vel", "encoding": "cdr", "schemaName": TWIST},
            {"id": 3, "topic": "/other", "encoding": "json", "schemaName": TWIST},
        ]
        ws.send(json.dumps({"op": "advertise", "channels": channels}))
        time.sleep(0.5)

        def send(kind, channel, payload):
            ws.send(message(channel, payload))
            out["sent"][kind] = out["sent"].get(kind, 0) + 1

        send("other_topic", 3, twist_json(0.0, yaw_rate))
        send("malformed", 1, b"{")
        send("out_of_range", 1, twist_json(5.0, 0.0))
        send("cdr", 2, twist_cdr(0.0, yaw_rate))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            send("twist", 1, twist_json(0.0, yaw_rate))
            time.sleep(0.1)
        out["stopped_unix_ns"] = time.time_ns()
        ws.send(json.dumps({"op": "unadvertise", "channelIds": [1, 2, 3]}))
        time.sleep(0.2)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
