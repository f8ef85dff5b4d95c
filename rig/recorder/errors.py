"""Typed errors of the recorder. Each message says which file or topic failed and what to do."""

from __future__ import annotations


class RecorderError(RuntimeError):
    """Recording, reading or salvaging an MCAP file failed; the message names the file and the fix."""


class RecorderClosedError(RecorderError):
    """A write was attempted after the recorder was closed (or failed)."""


class SalvageError(RecorderError):
    """A file could not be salvaged (not an MCAP file, empty, nothing readable, output exists ...)."""


class ManifestError(RecorderError):
    """A run manifest is missing, unreadable or fails validation; the message names the field."""
