"""The tunnel's free stream: `tunnel.V`, `tunnel.rho` at 10 Hz."""


def __getattr__(name: str):
    """PROCESS loads on demand, so importing a pure core of this package does not import the bus."""
    if name != "PROCESS":
        raise AttributeError(name)
    from .process import Tunnel
    return Tunnel
