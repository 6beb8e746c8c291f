"""What the ServerApp and the ClientApps send each other, as Flower records.

Every message's content is a RecordDict with a ConfigRecord ``"config"``
(scalars and lists) and, where arrays travel, an ArrayRecord ``"arrays"``
(name -> numpy array). :func:`pack` and :func:`unpack` are the only
converters, so both sides agree on the layout.

:func:`content_bytes` is a message's size as Flower serialises it (its
object tree: the record headers and every array's bytes), gRPC and TLS
framing excluded; bytes_per_round adds it over a round's messages.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from flwr.app import Array, ArrayRecord, ConfigRecord, RecordDict

__all__ = ["pack", "unpack", "content_bytes"]


def pack(config: Mapping | None = None, arrays: Mapping[str, np.ndarray] | None = None) -> RecordDict:
    """A RecordDict of a config (str -> int/float/str/bool or lists of them) and named arrays."""
    rd = RecordDict({"config": ConfigRecord(dict(config or {}))})
    if arrays:
        rd["arrays"] = ArrayRecord({k: Array(np.ascontiguousarray(v)) for k, v in arrays.items()})
    return rd


def unpack(content: RecordDict) -> tuple[dict, dict[str, np.ndarray]]:
    """The (config, arrays) of a RecordDict made by :func:`pack`."""
    config = dict(content["config"]) if "config" in content else {}
    arrays = {k: v.numpy() for k, v in content["arrays"].items()} if "arrays" in content else {}
    return config, arrays


def content_bytes(obj) -> int:
    """Bytes of an inflatable Flower object (a RecordDict, a Message's content) and all its children."""
    total = len(obj.deflate())
    for child in (obj.children or {}).values():
        total += content_bytes(child)
    return total
