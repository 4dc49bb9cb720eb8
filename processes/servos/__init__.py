"""The 12 wing servos: `control.theta_cmd` in, `servos.theta` out; the sim driver writes `truth.z`."""


def __getattr__(name: str):
    """PROCESS loads on demand, so importing a pure core of this package does not import the bus."""
    if name != "PROCESS":
        raise AttributeError(name)
    from .process import Servos
    return Servos
