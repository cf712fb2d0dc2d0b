"""Errors the localizer reports to a user."""

from __future__ import annotations

from evac.core.errors import EvacError


class LocalizeError(EvacError):
    """Bad input to the localizer: unreadable footage, a mismatched camera, an unusable map."""
