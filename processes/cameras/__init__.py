"""Five calibrated IR cameras looking at the wing's 15 markers: 2-D blob centroids at 250 Hz."""

from .process import Cameras

PROCESS = Cameras
