"""A fleet of U independent MLPs held as one module.

Every parameter is stacked on a leading agent axis, so the whole fleet runs
as one batched matrix multiply per layer (``torch.baddbmm``) instead of a
Python loop over UAVs. The agents share nothing: agent j's output depends
only on agent j's input rows and agent j's slice of every parameter, and so
do its gradients.

One agent's parameters can be read and written as a name -> tensor map or
as one flat vector; federation moves them that way. The map uses the keys
and shapes of the equivalent plain network
``torch.nn.Sequential(Linear, ReLU, ..., Linear)`` (``"0.weight"`` is
(out, in), ``"0.bias"`` is (out,), ``"2.weight"`` the next linear layer, and
so on), so one agent loads straight into a plain torch module and back.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

__all__ = ["FleetMLP", "polyak_update", "rows_as_batch", "keep_freed_memory", "native_bf16", "cpu_numerics",
           "PRECISIONS", "resolve_precision", "DEVICES", "resolve_device", "FleetRows"]


@dataclass(frozen=True)
class FleetRows:
    """Which UAVs of a fleet an agent holds: ``count`` of them from ``first`` on, in a fleet of ``total``.

    A shard of a fleet learns exactly what those UAVs learn in the whole fleet
    when every random draw is made at the whole fleet's shape and the shard
    keeps its rows: the initial weights, the replay's sample indices, the
    sampled actions. Each UAV's computation is its own (batched matrix
    products and Adam are per agent), so nothing else couples them.
    """

    total: int
    first: int
    count: int

    def __post_init__(self):
        if not (1 <= int(self.count) and 0 <= int(self.first) and int(self.first) + int(self.count) <= int(self.total)):
            raise ValueError(f"fleet rows need 1 <= count and 0 <= first <= first + count <= total, got "
                             f"total={self.total!r}, first={self.first!r}, count={self.count!r}")

    @classmethod
    def whole(cls, n: int) -> FleetRows:
        """All ``n`` UAVs of a fleet of ``n``."""
        return cls(int(n), 0, int(n))

    @property
    def rows(self) -> slice:
        """The shard's rows of a (total, ...) array."""
        return slice(self.first, self.first + self.count)

    def rand(self, cols: int, generator: torch.Generator, dtype=torch.float32) -> Tensor:
        """(count, cols) uniforms: the shard's rows of a (total, cols) draw."""
        return torch.rand((self.total, int(cols)), generator=generator, dtype=dtype)[self.rows]

    def multinomial(self, probs: Tensor, generator: torch.Generator) -> Tensor:
        """(count,) one draw per row of (count, A) ``probs``: the shard's rows of a draw for the whole fleet,
        whose other rows are uniform (a draw's stream depends only on the shape)."""
        full = torch.full((self.total, probs.shape[-1]), 1.0 / probs.shape[-1], dtype=probs.dtype)
        full[self.rows] = probs
        return torch.multinomial(full, 1, generator=generator).squeeze(-1)[self.rows]

    def as_dict(self) -> dict:
        return {"total": self.total, "first": self.first, "count": self.count}


class FleetMLP(nn.Module):
    """U independent MLPs with parameters stacked on a leading agent axis.

    Args:
        n_agents: U, the number of independent networks.
        in_dim: input features per agent.
        out_dim: outputs per agent.
        hidden: widths of the hidden layers (ReLU after each); the paper's
            networks are three layers of 256.
        generator: seeded generator for the initial weights; drawn like
            ``torch.nn.Linear`` (uniform in +-1/sqrt(fan_in)), agent by agent,
            layer by layer.
    """

    def __init__(
        self,
        n_agents: int,
        in_dim: int,
        out_dim: int,
        hidden: Sequence[int] = (256, 256, 256),
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        dims = (int(in_dim), *(int(h) for h in hidden), int(out_dim))
        if int(n_agents) < 1 or min(dims) < 1:
            raise ValueError(f"n_agents, in_dim, out_dim and hidden widths must be positive, got "
                             f"n_agents={n_agents!r}, dims={dims}")
        self.n_agents = int(n_agents)
        self.dims = dims
        # Stored (U, in, out) so that x @ W needs no transpose in the hot path.
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(dims[:-1], dims[1:]):
            bound = 1.0 / math.sqrt(fan_in)
            w = torch.empty(self.n_agents, fan_in, fan_out).uniform_(-bound, bound, generator=generator)
            b = torch.empty(self.n_agents, fan_out).uniform_(-bound, bound, generator=generator)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    @property
    def n_layers(self) -> int:
        return len(self.weights)

    @torch.no_grad()
    def take(self, agents: Sequence[int]) -> FleetMLP:
        """A new FleetMLP of these agents (copies of their parameters, in this order)."""
        index = torch.as_tensor(list(agents), dtype=torch.int64)
        out = FleetMLP(len(index), self.dims[0], self.dims[-1], self.dims[1:-1], generator=torch.Generator())
        for mine, theirs in ((out.weights, self.weights), (out.biases, self.biases)):
            for a, b in zip(mine, theirs):
                a.copy_(b[index])
        return out

    def features(self, x: Tensor) -> None:
        """None: an MLP reads its rows alone (an outcome network's ``features`` are what it reads of each
        action's outcome; learning/outcome.py)."""
        return None

    def forward(self, x: Tensor, features: None = None) -> Tensor:
        """(U, B, in_dim) -> (U, B, out_dim): agent j's rows through agent j's net."""
        if x.dim() != 3 or x.shape[0] != self.n_agents or x.shape[2] != self.dims[0]:
            raise ValueError(f"input must be (n_agents={self.n_agents}, B, {self.dims[0]}), got {tuple(x.shape)}")
        last = self.n_layers - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b.unsqueeze(1), x, w)
            if i < last:
                x = x.relu_()  # in place: baddbmm's backward does not need its output
        return x

    # ------------------------------------------------------- one agent in/out
    def _check_agent(self, j: int) -> int:
        if not 0 <= int(j) < self.n_agents:
            raise ValueError(f"agent index must be in [0, {self.n_agents}), got {j!r}")
        return int(j)

    def agent_state(self, j: int) -> dict[str, Tensor]:
        """Copies of agent j's tensors, keyed and shaped like the state_dict of
        the equivalent ``nn.Sequential(Linear, ReLU, ..., Linear)``."""
        j = self._check_agent(j)
        state = {}
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            state[f"{2 * i}.weight"] = w.detach()[j].t().clone()
            state[f"{2 * i}.bias"] = b.detach()[j].clone()
        return state

    @torch.no_grad()
    def load_agent_state(self, j: int, state: Mapping[str, Tensor]) -> None:
        """Write agent j's tensors from a map like :meth:`agent_state` gives;
        every key must be present with its exact shape."""
        j = self._check_agent(j)
        expected = {f"{2 * i}.{kind}" for i in range(self.n_layers) for kind in ("weight", "bias")}
        if set(state) != expected:
            raise ValueError(f"agent state keys must be {sorted(expected)}, got {sorted(state)}")
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            wt = torch.as_tensor(state[f"{2 * i}.weight"])
            bt = torch.as_tensor(state[f"{2 * i}.bias"])
            if wt.shape != w.shape[2:0:-1] or bt.shape != b.shape[1:]:
                raise ValueError(f"layer {2 * i}: expected weight {tuple(w.shape[2:0:-1])} and bias "
                                 f"{tuple(b.shape[1:])}, got {tuple(wt.shape)} and {tuple(bt.shape)}")
            w[j].copy_(wt.t())
            b[j].copy_(bt)

    @property
    def n_params(self) -> int:
        """P, the length of one agent's flat vector."""
        return sum(w[0].numel() + b[0].numel() for w, b in zip(self.weights, self.biases))

    def vectors(self) -> Tensor:
        """(U, P): every agent's parameters flattened in :meth:`agent_state`'s order."""
        parts = []
        for w, b in zip(self.weights, self.biases):
            parts.append(w.detach().transpose(1, 2).reshape(self.n_agents, -1))
            parts.append(b.detach())
        return torch.cat(parts, dim=1)

    @torch.no_grad()
    def load_vectors(self, vecs) -> None:
        """Write every agent from (U, P) vectors laid out like :meth:`vectors`."""
        vecs = torch.as_tensor(vecs, dtype=self.weights[0].dtype)
        if vecs.shape != (self.n_agents, self.n_params):
            raise ValueError(f"vectors must be ({self.n_agents}, {self.n_params}), got {tuple(vecs.shape)}")
        start = 0
        for w, b in zip(self.weights, self.biases):
            n = w[0].numel()
            w.copy_(vecs[:, start:start + n].reshape(self.n_agents, w.shape[2], w.shape[1]).transpose(1, 2))
            start += n
            b.copy_(vecs[:, start:start + b.shape[1]])
            start += b.shape[1]

    def agent_vector(self, j: int) -> Tensor:
        """(P,): a flat copy of agent j's parameters, in :meth:`agent_state`'s order."""
        j = self._check_agent(j)
        parts = []
        for w, b in zip(self.weights, self.biases):
            parts.append(w.detach()[j].t().reshape(-1))
            parts.append(b.detach()[j])
        return torch.cat(parts)

    @torch.no_grad()
    def load_agent_vector(self, j: int, vec) -> None:
        """Write agent j from a flat (P,) vector laid out like :meth:`agent_vector`."""
        j = self._check_agent(j)
        vec = torch.as_tensor(vec, dtype=self.weights[0].dtype)
        if vec.shape != (self.n_params,):
            raise ValueError(f"agent vector must be ({self.n_params},), got {tuple(vec.shape)}")
        start = 0
        for w, b in zip(self.weights, self.biases):
            n = w[0].numel()
            w[j].copy_(vec[start:start + n].reshape(w.shape[2], w.shape[1]).t())
            start += n
            b[j].copy_(vec[start:start + b.shape[1]])
            start += b.shape[1]


def rows_as_batch(obs, n_agents: int) -> Tensor:
    """Observations (N, D) as a network input: (U, 1, D), one row per agent, or for a single
    agent (1, N, D), every row through its one network (a fleet-shared network)."""
    x = torch.as_tensor(obs, dtype=torch.float32)
    if n_agents == 1:
        return x.unsqueeze(0)
    if x.shape[0] != n_agents:
        raise ValueError(f"need one observation row per agent ({n_agents}), got {tuple(x.shape)}")
    return x.unsqueeze(1)


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Soft target update in place: theta_target <- (1 - tau) theta_target + tau theta_source.

    ``tau = 1`` copies the source (a hard target sync). Both modules must
    have the same parameters in the same order.
    """
    if not 0.0 <= tau <= 1.0:
        raise ValueError(f"tau must be in [0, 1], got {tau!r}")
    tgt = list(target.parameters())
    src = list(source.parameters())
    if len(tgt) != len(src) or any(t.shape != s.shape for t, s in zip(tgt, src)):
        raise ValueError("target and source must have the same parameter shapes")
    if tau == 1.0:
        torch._foreach_copy_(tgt, src)
    else:
        torch._foreach_lerp_(tgt, src, float(tau))


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024  # glibc's ceiling on 64-bit


def keep_freed_memory() -> bool:
    """Let glibc reuse freed blocks of up to 32 MiB instead of returning them to the OS.

    A fleet update allocates and frees activations and gradients of a few
    MiB each. By default glibc serves such blocks with fresh ``mmap`` pages
    and unmaps them on free, so every update first-touches thousands of pages
    again (a large share of an update's CPU time, docs/performance.md).
    Raising the mmap and trim thresholds keeps those blocks in the heap.
    Process-wide and harmless to other code; a no-op (returning False) where
    the C library is not glibc. Scripts call it once at start.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    ok = mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX) == 1
    return ok and mallopt(_M_TRIM_THRESHOLD, 1 << 30) == 1


def native_bf16() -> bool:
    """Whether this CPU multiplies bfloat16 natively (AMX tiles or AVX512-BF16).

    Without either, oneDNN emulates bf16 and an autocast update is far slower
    than float32 (docs/performance.md), so ``bf16`` settings warn there.
    """
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in probes)


#: A run's precision: float32, bf16 (autocast of the matrix multiplies) or auto (bf16 only where native).
PRECISIONS = ("float32", "bf16", "auto")


def resolve_precision(precision: str) -> str:
    """``precision`` (one of :data:`PRECISIONS`) as it runs here: auto is bf16 on a CPU with native
    bf16 (:func:`native_bf16`), float32 elsewhere, where torch emulates bf16 far slower."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "auto":
        return "bf16" if native_bf16() else "float32"
    return precision


#: Where a learner's networks, optimiser and updates run: cpu, cuda, or auto (cuda where torch sees a GPU).
DEVICES = ("cpu", "cuda", "auto")


def resolve_device(device: str, name: str = "device") -> torch.device:
    """``device`` (one of :data:`DEVICES`, or ``cuda:N``) as a torch device that exists here; a ValueError
    names it ``name`` (a command passes its flag).

    Only the networks move: replay, observations and the random generators stay on the CPU, so a
    run's draws are the same streams on either device (its float bits are not: the GPU's kernels
    round differently)."""
    text = str(device)
    if text == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if text != "cpu" and text.split(":")[0] != "cuda":
        raise ValueError(f"{name} must be one of {', '.join(DEVICES)} (or cuda:N), got {device!r}")
    out = torch.device(text)
    if out.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{name} {device}: torch sees no CUDA GPU here (this torch is built "
                             f"{'with' if torch.backends.cuda.is_built() else 'without'} CUDA); use cpu or auto")
        if out.index is not None and out.index >= torch.cuda.device_count():
            raise ValueError(f"{name} {device}: this machine has {torch.cuda.device_count()} CUDA GPU(s)")
    return out


def cpu_numerics() -> dict:
    """torch's SIMD level on this CPU and whether it has native bf16: what a run's timings and bf16
    results depend on, recorded beside them."""
    return {"simd": torch.backends.cpu.get_cpu_capability(), "native_bf16": native_bf16()}
