"""What the vision process's sources (its drivers: sim, natnet, opencv) share: their error."""


class SourceError(RuntimeError):
    """The cameras failed (one gives no image); the process shows its fault state and tries again."""
