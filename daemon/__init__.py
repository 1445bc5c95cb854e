"""atlascar2-nav: the ATLASCAR2's local-navigation and driver-assist daemon.

This package is the application layer (CLI, configuration, clock, logging, and later the runtime that wires
the drivers and the planner). `daemon.clock`, `daemon.config`, `daemon.errors` and `daemon.jit` are leaf
modules that the drivers and the planner may import; nothing here imports a driver or the planner at module level.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("atlascar2-nav")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
