"""The emergency stop: `estop.active`, which every actuator obeys (their safe state)."""


def __getattr__(name: str):
    """PROCESS loads on demand, as in the other process packages."""
    if name != "PROCESS":
        raise AttributeError(name)
    from .process import EStop
    return EStop
