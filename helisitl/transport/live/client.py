"""A small client of the Foxglove WebSocket protocol (subprotocol ``foxglove.sdk.v1``), for tests and benchmarks.

It speaks what the Foxglove app speaks to the live view: it reads the advertisements, subscribes, decodes
data messages (binary opcode 1: subscription id, log time, payload) and the server time (opcode 2), calls
services (client opcode 2, answered by opcode 3 or a JSON ``serviceCallFailure``), gets and sets parameters,
and sends playback control requests (client opcode 3, answered by playback state, opcode 5). Needs the
``websockets`` package (the ``test`` extra). A reader thread collects everything; :meth:`LiveClient.pause`
stops reading (the socket then fills, as a frozen viewer's does).
"""

from __future__ import annotations

import json
import struct
import threading
import time
from collections import defaultdict, deque

SUBPROTOCOL = "foxglove.sdk.v1"
PLAY, PAUSE = 0, 1
STATUS_NAMES = {0: "playing", 1: "paused", 2: "buffering", 3: "ended"}


class LiveClient:
    def __init__(self, url: str, *, keep: int = 4096, open_timeout: float = 10.0):
        from websockets.sync.client import connect

        self._connection = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=open_timeout, max_size=None)
        self.ws = self._connection.__enter__()  # closed in close()
        self.channels: dict[int, dict] = {}  # channel id -> its advertisement
        self.services: dict[str, dict] = {}
        self.messages: dict[str, deque] = defaultdict(lambda: deque(maxlen=keep))  # topic -> (log ns, payload)
        self.counts: dict[str, int] = defaultdict(int)
        self.times: deque = deque(maxlen=keep)  # (wall s, server time ns)
        self.playback: deque = deque(maxlen=keep)  # (status, current ns, speed, did_seek, request id)
        self.server_info: dict = {}
        self.parameters: dict[str, object] = {}
        self._subscriptions: dict[int, int] = {}  # subscription id -> channel id
        self._replies: dict[int, tuple] = {}  # call id -> ("ok", payload) | ("failed", message)
        self._param_replies: dict[str, list] = {}
        self._next = 1
        self._lock = threading.Lock()
        self._reading = threading.Event()
        self._reading.set()
        self._closed = False
        self._info = threading.Event()  # the server's first message, serverInfo, has come
        self._thread = threading.Thread(target=self._read, daemon=True, name="live-client")
        self._thread.start()
        if not self._info.wait(open_timeout):  # its capabilities say what may be asked: wait for them
            self.close()
            raise OSError(f"no serverInfo from {url} within {open_timeout:g} s")

    # -- reading ----------------------------------------------------------------------------
    def _read(self) -> None:
        try:
            while not self._closed:
                self._reading.wait()
                message = self.ws.recv()
                if isinstance(message, bytes):
                    self._binary(message)
                else:
                    self._json(json.loads(message))
        except Exception:  # noqa: BLE001 - the connection closed: the reader ends
            pass

    def _binary(self, data: bytes) -> None:
        op = data[0]
        if op == 1:
            sub, t = struct.unpack_from("<IQ", data, 1)
            channel = self.channels.get(self._subscriptions.get(sub, -1))
            if channel is not None:
                self.messages[channel["topic"]].append((t, data[13:]))
                self.counts[channel["topic"]] += 1
        elif op == 2:
            self.times.append((time.monotonic(), struct.unpack_from("<Q", data, 1)[0]))
        elif op == 3:
            _service, call, n = struct.unpack_from("<III", data, 1)
            self._replies[call] = ("ok", data[13 + n :])
        elif op == 5:
            status, now, speed, seeked, n = struct.unpack_from("<BQfBI", data, 1)
            request = data[19 : 19 + n].decode() or None
            self.playback.append((STATUS_NAMES.get(status, status), now, speed, bool(seeked), request))

    def _json(self, msg: dict) -> None:
        op = msg.get("op")
        with self._lock:
            if op == "serverInfo":
                self.server_info = msg
                self._info.set()
            elif op == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["id"]] = ch
            elif op == "unadvertise":
                for cid in msg.get("channelIds", []):
                    self.channels.pop(cid, None)
            elif op == "advertiseServices":
                for s in msg["services"]:
                    self.services[s["name"]] = s
            elif op == "serviceCallFailure":
                self._replies[msg["callId"]] = ("failed", msg.get("message", ""))
            elif op == "parameterValues":
                for p in msg.get("parameters", []):
                    self.parameters[p["name"]] = p.get("value")
                if msg.get("id"):
                    self._param_replies[msg["id"]] = msg.get("parameters", [])

    # -- asking -----------------------------------------------------------------------------
    def _id(self) -> int:
        with self._lock:
            self._next += 1
            return self._next

    def subscribe(self, topics=None) -> list[str]:
        """Subscribe to every advertised channel (or those of ``topics``); the topics subscribed."""
        with self._lock:
            todo = [c for c in self.channels.values() if c["id"] not in self._subscriptions.values()
                    and (topics is None or c["topic"] in topics)]  # fmt: skip
        subs = []
        for c in todo:
            sid = self._id()
            self._subscriptions[sid] = c["id"]
            subs.append({"id": sid, "channelId": c["id"]})
        if subs:
            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        return [c["topic"] for c in todo]

    def call(self, service: str, request: dict, timeout: float = 60.0) -> tuple[str, object]:
        """("ok", response JSON) or ("failed", the server's message)."""
        s = self.services[service]
        call = self._id()
        body = json.dumps(request).encode()
        self.ws.send(struct.pack("<BIII", 2, s["id"], call, 4) + b"json" + body)
        deadline = time.monotonic() + timeout
        while call not in self._replies:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no answer to {service}")
            time.sleep(0.01)
        kind, payload = self._replies.pop(call)
        return kind, json.loads(payload) if kind == "ok" else payload

    def _params(self, msg: dict, timeout: float) -> list:
        rid = f"p{self._id()}"
        self.ws.send(json.dumps({**msg, "id": rid}))
        deadline = time.monotonic() + timeout
        while rid not in self._param_replies:
            if time.monotonic() > deadline:
                raise TimeoutError("no parameter values")
            time.sleep(0.01)
        return self._param_replies.pop(rid)

    def get_parameters(self, names: list[str], timeout: float = 60.0) -> dict:
        return {p["name"]: p.get("value") for p in self._params({"op": "getParameters", "parameterNames": names},
                                                                 timeout)}  # fmt: skip

    def set_parameters(self, values: dict, timeout: float = 60.0) -> dict:
        params = [{"name": k, "value": float(v), "type": "float64"} for k, v in values.items()]
        return {p["name"]: p.get("value") for p in self._params({"op": "setParameters", "parameters": params},
                                                                 timeout)}  # fmt: skip

    def control_playback(self, command: int, speed: float = 1.0, seek_ns: int | None = None) -> str:
        rid = f"r{self._id()}"
        body = struct.pack("<BfBQ", command, speed, seek_ns is not None, seek_ns or 0)
        self.ws.send(bytes([3]) + body + struct.pack("<I", len(rid)) + rid.encode())
        return rid

    # -- the viewer stops reading -----------------------------------------------------------
    def pause(self) -> None:
        self._reading.clear()

    def resume(self) -> None:
        self._reading.set()

    def latest_time(self) -> int | None:
        return self.times[-1][1] if self.times else None

    def close(self) -> None:
        self._closed = True
        self._reading.set()
        try:
            self.ws.close()
        except Exception:  # noqa: BLE001 - already gone
            pass
        self._thread.join(5)
