"""Vision: five-camera marker tracking and trailing-edge shape reconstruction (paper §IV-A)."""
