"""Decodes CAN frames with the cantools package and the robot's DBC, independently of capstep.

Input (stdin): one frame per line, `<id hex> <data hex>`. Output (stdout): one JSON object per
line with the decoded signal values, or {"error": ...} when cantools refuses the frame.
"""
import json
import sys

import cantools

db = cantools.database.load_file(sys.argv[1])
for line in sys.stdin:
    ident, data = line.split()
    try:
        m = db.get_message_by_frame_id(int(ident, 16))
        values = m.decode(bytes.fromhex(data), decode_choices=False, scaling=True)
        print(json.dumps({"name": m.name, "values": {k: float(v) for k, v in values.items()}}))
    except Exception as e:  # noqa: BLE001 - any refusal is reported, not raised
        print(json.dumps({"error": str(e)}))
