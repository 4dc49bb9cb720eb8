"""The force balance: `balance.F` [Fx, Fy, Mz] at 1 kHz in the balance frame (turns with the table)."""


def __getattr__(name: str):
    """PROCESS loads on demand, so importing a pure core of this package does not import the bus."""
    if name != "PROCESS":
        raise AttributeError(name)
    from .process import Balance
    return Balance
