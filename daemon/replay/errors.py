"""The replay package's errors: one base, and the set-up errors a replay refuses to start with."""

from __future__ import annotations

from daemon.core.errors import Atlascar2Error


class ReplayError(Atlascar2Error):
    """Base of every error of replay (HIL and fast) and of comparing drive logs."""


class ReplaySetupError(ReplayError):
    """A replay that cannot start as asked: a bus it may not write to, a port taken, nothing to replay, no
    configuration."""
