"""Five calibrated IR cameras looking at the wing's 15 markers: 2-D blob centroids at 250 Hz."""


def __getattr__(name: str):
    """PROCESS loads on demand, so importing a pure core of this package does not import the bus."""
    if name != "PROCESS":
        raise AttributeError(name)
    from .process import Cameras
    return Cameras
