"""Errors of the simulator's user-facing entry points."""

from ..errors import IngestError


class CampaignError(IngestError):
    """A campaign's options or output folder are unusable; the message says why in one line."""
