"""The errors of a headless flight (`tar-gcs fly`, `tar-gcs eval`): each message is one clear line."""

from __future__ import annotations

from pathlib import Path


class EvalError(RuntimeError):
    """The simulator or a flight step failed. The message is one clear line."""


class FollowEndedError(EvalError):
    """The follow ended before its duration (watchdog, geofence, link, takeover); the vehicle is in Hold.

    Attributes:
        folder: the run folder recorded up to then (it can still be scored).
    """

    def __init__(self, message: str, folder: Path) -> None:
        super().__init__(message)
        self.folder = folder
