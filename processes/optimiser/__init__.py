"""The online optimiser (paper §III): virtual shape, cost, CMA-ES on the onboard model, the test matrix."""


def __getattr__(name: str):
    """PROCESS loads on demand, so importing a pure core of this package does not import the bus."""
    if name != "PROCESS":
        raise AttributeError(name)
    from .process import Optimiser
    return Optimiser
