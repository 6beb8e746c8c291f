"""SkyFed federation package: FedAvg and DFRL (paper section IV-D) over lossy links.

- :mod:`federation.aggregate`: eqs. (26)-(27) and FedAvg as pure array functions.
- :mod:`federation.uav_update`: the UAV side of DFRL, eq. (28), batched over the fleet.
- :mod:`federation.virtual_states`: the server's M virtual states.
- :mod:`federation.link`: each UAV's exchange in a round happens with probability V.
- :mod:`federation.strategy`: strategies (none, FedAvg, DFRL), validated uploads and
  :class:`~federation.strategy.FederationRuntime`, run after every episode.
- :mod:`federation.plots`: KL heatmaps, mean-KL curves, per-episode KL matrices.

Never imports ``mjsim``: it sees agents' parameters and policy outputs only.
"""
