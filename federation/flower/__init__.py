"""SkyFed's federation on Flower: the DFRL/FedAvg server as a ServerApp, UAV nodes as ClientApps.

Needs the ``flower`` extra (``pip install -e ".[flower]"``, flwr 1.42.0).
The strategy code is :mod:`federation.strategy`'s (through
:mod:`federation.flower.bridge`); the modules here only move parameters.
"""
