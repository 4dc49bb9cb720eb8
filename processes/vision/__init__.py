"""Vision: five-camera marker tracking and trailing-edge shape reconstruction (paper §IV-A)."""


def __getattr__(name: str):
    """PROCESS loads on demand, so importing a pure core of this package does not import the bus."""
    if name != "PROCESS":
        raise AttributeError(name)
    from .process import Vision
    return Vision
