"""The wind tunnel twin (simulation only): the aerodynamic plant in the loop of the simulated rig."""


def __getattr__(name: str):
    """PROCESS loads on demand, so importing a pure core of this package does not import the bus."""
    if name != "PROCESS":
        raise AttributeError(name)
    from .sim import WindTunnel
    return WindTunnel
