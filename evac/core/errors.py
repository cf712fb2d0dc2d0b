"""The one exception type that carries a message meant for the user."""


class EvacError(Exception):
    """Bad input or an unmet precondition, with a message a user can act on.

    The CLI prints it as one line on stderr and exits with code 2; the server
    turns it into a 4xx reply. Raise a subclass for a specific domain.
    """


class AlignmentError(EvacError):
    """A transform that cannot be estimated: anchors or pose pairs too few, degenerate or inconsistent."""


class FootageError(EvacError):
    """Footage that cannot be read or rendered: a missing or unreadable video or image, a bad frame list,
    impossible rendering settings."""
