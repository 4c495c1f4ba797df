"""What the test clients of the Foxglove WebSocket protocol share (`viz_client.py`,
`teleop_client.py`): connecting to a viz node that may still be starting."""

import time

from websockets.sync.client import connect


def connect_when_up(port, timeout_s):
    """A connection (subprotocol foxglove.sdk.v1) to 127.0.0.1:PORT, tried until the server is up
    or TIMEOUT_S have passed."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return connect(
                f"ws://127.0.0.1:{port}",
                subprotocols=["foxglove.sdk.v1"],
                open_timeout=2,
                max_size=None,
            )
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
