"""A minimal viser websocket client for measurements: it receives what a browser would and sends clicks.

:class:`MessageTap` counts, at the server, the messages and bytes each update queues for the browsers
(tests check with it what an update sends, e.g. that a surface update re-sends no slice image).

The raw client speaks viser 1.1.1's wire format (subprotocol ``viser-v<version>``; server frames = 8-byte inflated
length, 8-byte compressed length, zstd-compressed msgpack, then 8-byte aligned raw array buffers;
client frames = plain msgpack of one message). It records the arrival time of every update of the
mesh node's vertices with a digest of the vertex bytes, so that a benchmark can tell exactly when a
given vertex array reached the client.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np
import viser
import zstandard
from websockets.sync.client import connect


@dataclass(frozen=True)
class SentMessage:
    """One message the server queued for the browsers: its type, scene node (or GUI) name, the properties
    it updates (SceneNodeUpdateMessage) and its size in bytes (msgpack plus raw array buffers)."""

    type: str
    name: str
    props: tuple[str, ...]
    nbytes: int


class MessageTap:
    """Records every message a :class:`viser.ViserServer` queues while it is installed (a context manager).

    It wraps the server's ``queue_message`` (viser 1.1.1), where every outgoing message passes before
    viser's buffer drops superseded ones; so it counts what the view asks to send, the upper bound of
    what goes on the wire. ``messages`` is the list of :class:`SentMessage`.
    """

    def __init__(self, server: viser.ViserServer) -> None:
        self._ws = server._websock_server
        self._orig: Callable[[Any], None] | None = None
        self.messages: list[SentMessage] = []
        self._lock = threading.Lock()

    def __enter__(self) -> MessageTap:
        orig = self._ws.queue_message
        self._orig = orig

        def tap(message: Any) -> None:
            buffers: list[memoryview] = []
            d = message.as_serializable_dict(buffers)
            n = sum(b.nbytes for b in buffers) + len(msgspec.msgpack.encode(d))
            updates = d.get("updates")
            props = tuple(updates) if isinstance(updates, dict) else ()
            with self._lock:
                self.messages.append(SentMessage(type(message).__name__, str(d.get("name", "")), props, n))
            orig(message)

        self._ws.queue_message = tap  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        if self._orig is not None:
            self._ws.queue_message = self._orig  # type: ignore[method-assign, assignment]

    def clear(self) -> None:
        with self._lock:
            self.messages.clear()

    def scene(self) -> list[SentMessage]:
        """The recorded messages about scene nodes (not the GUI panel's, nor notifications)."""
        return [m for m in self.messages if m.name.startswith("/")]

    def names(self) -> set[str]:
        """The scene nodes the recorded messages touch."""
        return {m.name for m in self.scene()}

    @property
    def nbytes(self) -> int:
        return sum(m.nbytes for m in self.messages)

    def images(self) -> list[SentMessage]:
        """The recorded messages that carry image data (a new image node or new pixels)."""
        return [m for m in self.messages if m.type == "ImageMessage" or "_data" in m.props]


@dataclass(frozen=True)
class MeshArrival:
    """One vertex update received: monotonic time (s), digest of the float32 bytes, vertex count."""

    time: float
    digest: str
    n_vertices: int


def vertex_digest(vertices: np.ndarray) -> str:
    """Digest of a vertex array as the server sends it (float32, C order)."""
    return hashlib.blake2b(
        np.ascontiguousarray(vertices, dtype=np.float32).tobytes(), digest_size=12
    ).hexdigest()


class RawClient:
    """Connects to a viser server at ``url`` (``ws://host:port``) and listens in a background thread.

    Parameters
    ----------
    url: websocket address of the viser server.
    mesh_name: scene node whose vertex updates are recorded (the 3D pane's surface by default).
    """

    def __init__(self, url: str, mesh_name: str = "/board/view3d/mesh") -> None:
        self.mesh_name = mesh_name
        self.arrivals: list[MeshArrival] = []
        #: (monotonic s, node name) of every scene-node update received (any property)
        self.node_updates: list[tuple[float, str]] = []
        self.frames = 0
        self.bytes = 0
        self._ws = connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None)  # type: ignore[list-item]
        self._zstd = zstandard.ZstdDecompressor()
        self._stop = False
        self._lock = threading.Lock()
        self.send(
            {
                "type": "ViewerCameraMessage",
                "wxyz": (1.0, 0.0, 0.0, 0.0),
                "position": (0.0, 0.0, 500.0),
                "fov": 1.0,
                "near": 1.0,
                "far": 10000.0,
                "image_height": 800,
                "image_width": 1280,
                "look_at": (0.0, 0.0, 0.0),
                "up_direction": (0.0, 0.0, 1.0),
            }
        )
        self._thread = threading.Thread(target=self._run, name="raw-viser-client", daemon=True)
        self._thread.start()

    def send(self, message: dict) -> None:
        with self._lock:
            self._ws.send(msgspec.msgpack.encode(message))

    def click(self, ray_origin: np.ndarray, ray_direction: np.ndarray) -> float:
        """Send a scene click with this ray (world units); returns the monotonic send time."""
        msg = {
            "type": "ScenePointerMessage",
            "event_type": "click",
            "ray_origin": tuple(float(x) for x in ray_origin),
            "ray_direction": tuple(float(x) for x in ray_direction),
            "screen_pos": ((0.5, 0.5),),
            "modifier": None,
        }
        t = time.monotonic()
        self.send(msg)
        return t

    def close(self) -> None:
        self._stop = True
        try:
            self._ws.close()
        except Exception:
            pass
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop:
            try:
                raw = self._ws.recv()
            except Exception:
                return
            t = time.monotonic()
            if isinstance(raw, str):
                continue
            self.frames += 1
            self.bytes += len(raw)
            self._decode(memoryview(raw), t)

    def _decode(self, raw: memoryview, t: float) -> None:
        inflated = int.from_bytes(raw[0:8], "little")
        clen = int.from_bytes(raw[8:16], "little")
        payload = msgspec.msgpack.decode(
            self._zstd.decompress(bytes(raw[16 : 16 + clen]), max_output_size=inflated)
        )
        offset = 16 + clen
        buffers = []
        for n in payload.get("binaryBufferLengths", ()):
            offset += (8 - offset % 8) % 8
            buffers.append(raw[offset : offset + n])
            offset += n
        for m in payload.get("messages", ()):
            if m.get("type") != "SceneNodeUpdateMessage":
                continue
            self.node_updates.append((t, str(m.get("name"))))
            if m.get("name") != self.mesh_name:
                continue
            v = m.get("updates", {}).get("vertices")
            if isinstance(v, dict) and "__binary_index" in v:
                data = bytes(buffers[int(v["__binary_index"])])
                digest = hashlib.blake2b(data, digest_size=12).hexdigest()
                self.arrivals.append(MeshArrival(t, digest, len(data) // 12))
