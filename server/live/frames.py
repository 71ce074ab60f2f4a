"""Decode viser's websocket frames (for tests and benchmarks that watch what a browser receives).

Wire format (viser 1.x): ``[8 B decompressed size][8 B compressed size][zstd msgpack][padding]
[binary buffers, each 8-byte aligned]``. The msgpack payload is ``{"messages": [...],
"timestampSec": ..., "binaryBufferLengths": [...]}``; numpy arrays inside messages are placeholders
``{"__binary_index": i, "dtype": "<f4"}`` into the binary buffers.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def decode_frame(frame: bytes) -> list[dict[str, Any]]:
    """The messages of one viser frame, with arrays restored as numpy arrays."""
    import msgspec.msgpack
    import zstandard

    inner_size = int.from_bytes(frame[0:8], "little")
    compressed_size = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + compressed_size], max_output_size=inner_size)
    payload = msgspec.msgpack.decode(inner)
    offset = 16 + compressed_size
    buffers = []
    for length in payload.get("binaryBufferLengths", ()):
        offset += (8 - offset % 8) % 8
        buffers.append(frame[offset : offset + length])
        offset += length

    def restore(value: Any) -> Any:
        if isinstance(value, dict):
            if "__binary_index" in value and "dtype" in value:
                return np.frombuffer(buffers[value["__binary_index"]], dtype=np.dtype(value["dtype"]))
            return {k: restore(v) for k, v in value.items()}
        if isinstance(value, list):
            return [restore(v) for v in value]
        return value

    return [restore(m) for m in payload.get("messages", ())]


def pose_updates(messages: list[dict[str, Any]]) -> dict[str, dict[str, np.ndarray]]:
    """The scene-node updates among ``messages``: node name → {property: array}."""
    updates: dict[str, dict[str, np.ndarray]] = {}
    for message in messages:
        if message.get("type") == "SceneNodeUpdateMessage":
            updates.setdefault(message["name"], {}).update(message.get("updates", {}))
    return updates
