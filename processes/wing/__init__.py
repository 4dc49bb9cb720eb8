"""The wing itself: geometry and the virtual shape, shared by the twins, the controller and the optimiser."""
