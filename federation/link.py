"""The UAV-server link: each exchange succeeds with probability V (section V-F, Fig. 9).

Every round (one per training episode) each UAV's upload and each UAV's
download succeed independently with probability ``success``. The draws come
from a seeded numpy Generator, always 2U uniforms per round whatever V is,
so the stream of outcomes does not depend on earlier outcomes and
``state_dict`` / ``load_state_dict`` resume it exactly.

``random() < V`` with ``random()`` in [0, 1): V = 0 never succeeds (no
federation at all) and V = 1 always does.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

__all__ = ["Link", "LinkDraw", "generator_state", "set_generator_state"]


@dataclass(frozen=True)
class LinkDraw:
    """One round's outcomes, (U,) bool each."""

    upload: np.ndarray
    download: np.ndarray


def generator_state(rng: np.random.Generator) -> dict:
    """A Generator's state as checkpointable plain data (its 128-bit integers as strings)."""
    st = rng.bit_generator.state
    return {"bit_generator": st["bit_generator"], "state": str(st["state"]["state"]),
            "inc": str(st["state"]["inc"]), "has_uint32": int(st["has_uint32"]), "uinteger": int(st["uinteger"])}


def set_generator_state(rng: np.random.Generator, d: Mapping) -> None:
    """Restore what :func:`generator_state` saved (a PCG64 generator)."""
    if d["bit_generator"] != rng.bit_generator.state["bit_generator"]:
        raise ValueError(f"generator state is for {d['bit_generator']}, not {rng.bit_generator.state['bit_generator']}")
    rng.bit_generator.state = {"bit_generator": d["bit_generator"],
                               "state": {"state": int(d["state"]), "inc": int(d["inc"])},
                               "has_uint32": int(d["has_uint32"]), "uinteger": int(d["uinteger"])}


class Link:
    """Lossy uploads and downloads.

    Args:
        n_agents: U.
        success: V in [0, 1], the probability that one exchange succeeds.
        seed: seeds the generator of the outcomes.
    """

    def __init__(self, n_agents: int, success: float = 1.0, seed: int = 0):
        if int(n_agents) < 1:
            raise ValueError(f"n_agents must be a positive integer, got {n_agents!r}")
        if not 0.0 <= float(success) <= 1.0:
            raise ValueError(f"success must be in [0, 1], got {success!r}")
        self.n_agents, self.success = int(n_agents), float(success)
        self.rng = np.random.default_rng(seed)

    def draw(self) -> LinkDraw:
        """This round's outcomes: upload and download success per UAV."""
        u = self.rng.random((2, self.n_agents))
        ok = u < self.success
        return LinkDraw(upload=ok[0], download=ok[1])

    def state_dict(self) -> dict:
        return {"n_agents": self.n_agents, "success": self.success, "rng": generator_state(self.rng)}

    def load_state_dict(self, d: Mapping) -> None:
        if int(d["n_agents"]) != self.n_agents:
            raise ValueError(f"link state is for {d['n_agents']} UAVs, not {self.n_agents}")
        self.success = float(d["success"])
        set_generator_state(self.rng, d["rng"])
