"""Shape control: vision-based adaptive control of the 12 TE actuators and its baselines (paper §IV-B)."""


def __getattr__(name: str):
    """PROCESS loads on demand, so importing a pure core of this package does not import the bus."""
    if name != "PROCESS":
        raise AttributeError(name)
    from .process import Control
    return Control
