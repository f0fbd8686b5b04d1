"""Errors of the Monte Carlo campaign tool; each message says what to do."""

from __future__ import annotations

from ..errors import GroundopsError


class CampaignError(GroundopsError):
    """A campaign file, an output folder or an argument is unusable."""
