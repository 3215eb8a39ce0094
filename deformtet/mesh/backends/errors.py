"""The errors a mesher backend raises: a refusal or failure, and a crash by a signal."""
from __future__ import annotations

import signal


class BackendError(RuntimeError):
    """A mesher refused the input or failed; the message carries the backend's and a hint."""


class BackendCrash(BackendError):
    """A native mesher died by a signal (in its child process)."""

    def __init__(self, backend: str, signum: int):
        self.backend = backend
        self.signum = signum
        try:
            name = signal.Signals(signum).name
        except ValueError:
            name = f"signal {signum}"
        self.signal_name = name
        super().__init__(f"{backend} crashed with {name}; the input probably breaks its "
                         "assumptions (self-intersections, open or non-manifold surfaces). Use "
                         "backend='ftetwild' or 'auto', which falls back to it")
