"""SkyFed simulation package: cities, quadrotor fleets, physics and power.

This package never imports torch; learning code sees it only through
Gymnasium spaces and named observation layouts.
"""

__all__ = ["city", "fleet", "power", "sim", "constants"]
