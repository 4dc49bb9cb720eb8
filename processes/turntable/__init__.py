"""The turntable: `opt.psi_ref` in, `table.psi`, `table.rate`, `table.cmd` out; the sim driver writes `truth.alpha`."""


def __getattr__(name: str):
    """PROCESS loads on demand, so importing a pure core of this package does not import the bus."""
    if name != "PROCESS":
        raise AttributeError(name)
    from .process import Turntable
    return Turntable
