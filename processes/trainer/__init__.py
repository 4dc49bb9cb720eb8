"""The onboard model (paper §III-D): two Gaussian RBF networks, their replay buffer and on-line training."""


def __getattr__(name: str):
    """PROCESS loads on demand, so importing a pure core of this package does not import the bus."""
    if name != "PROCESS":
        raise AttributeError(name)
    from .process import Trainer
    return Trainer
