"""SkyFed federation package: aggregation of agents' parameters."""
