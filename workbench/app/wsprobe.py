"""A minimal viser websocket client for measurements: it receives what a browser would and sends clicks.

It speaks viser 1.1.1's wire format (subprotocol ``viser-v<version>``; server frames = 8-byte inflated
length, 8-byte compressed length, zstd-compressed msgpack, then 8-byte aligned raw array buffers;
client frames = plain msgpack of one message). It records the arrival time of every update of the
mesh node's vertices with a digest of the vertex bytes, so that a benchmark can tell exactly when a
given vertex array reached the client.
"""

from __future__ import annotations

import hashlib
import threading
import time
from dataclasses import dataclass

import msgspec
import numpy as np
import viser
import zstandard
from websockets.sync.client import connect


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
