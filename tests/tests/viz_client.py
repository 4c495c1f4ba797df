"""A client of the Foxglove WebSocket protocol (subprotocol foxglove.sdk.v1), written from its
specification with the `websockets` package, that shares no code with capstep: it connects to a
running viz node, subscribes to the transforms, the markers, the robot description and the state
estimate, decodes what arrives with `mcap-ros2-support` from the schemas the server advertised,
and prints one JSON object with what it saw.

usage: viz_client.py PORT CONNECT_TIMEOUT_S LISTEN_S
"""

import json
import struct
import sys
import time

from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from foxglove_ws import connect_when_up

WANTED = ["/tf", "/markers", "/robot_description", "state/estimate"]


def stamp_ns(t):
    return t.sec * 1_000_000_000 + t.nanosec


def main():
    port, connect_timeout, listen = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
    ws = connect_when_up(port, connect_timeout)
    out = {"subprotocol": ws.subprotocol, "server": None, "channels": {}, "received": {}}
    decoders, subscribed = {}, {}
    frames, namespaces, stamps = set(), set(), {}
    description = None
    first, last = {}, {}
    start = None
    with ws:
        while True:
            if start is not None and time.monotonic() - start > listen:
                break
            try:
                msg = ws.recv(timeout=1.0)
            except TimeoutError:
                continue
            if isinstance(msg, str):
                m = json.loads(msg)
                if m["op"] == "serverInfo":
                    out["server"] = m.get("name")
                elif m["op"] == "advertise":
                    subs = []
                    for c in m["channels"]:
                        out["channels"][c["topic"]] = c["schemaName"]
                        if c["topic"] in WANTED and c["topic"] not in subscribed.values():
                            sid = len(subscribed) + 1
                            subscribed[sid] = c["topic"]
                            schema = Schema(
                                id=c["id"],
                                name=c["schemaName"],
                                encoding=c["schemaEncoding"],
                                data=c["schema"].encode(),
                            )
                            decoders[sid] = DecoderFactory().decoder_for(c["encoding"], schema)
                            subs.append({"id": sid, "channelId": c["id"]})
                    if subs:
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            if msg[0] != 1:  # message data
                continue
            sid, log_time = struct.unpack_from("<IQ", msg, 1)
            topic = subscribed.get(sid)
            if topic is None:
                continue
            decoded = decoders[sid](msg[13:])
            if start is None and topic == "/tf":
                start = time.monotonic()
            out["received"][topic] = out["received"].get(topic, 0) + 1
            first.setdefault(topic, log_time)
            last[topic] = log_time
            if topic == "/tf":
                for t in decoded.transforms:
                    frames.add(t.child_frame_id)
                    stamps["tf"] = stamp_ns(t.header.stamp)
            elif topic == "/markers":
                for mk in decoded.markers:
                    if mk.action == 0:
                        namespaces.add(mk.ns)
            elif topic == "/robot_description":
                description = decoded.data
            elif topic == "state/estimate":
                stamps["estimate_base_z"] = decoded.base_pos[2]
    out["frames"] = sorted(frames)
    out["namespaces"] = sorted(namespaces)
    out["description_chars"] = len(description or "")
    out["span_s"] = {t: (last[t] - first[t]) / 1e9 for t in first}
    out["last_log_time"] = last
    out["now_unix_ns"] = time.time_ns()
    out["stamps"] = stamps
    print(json.dumps(out))


if __name__ == "__main__":
    main()
