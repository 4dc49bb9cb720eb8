"""The online optimiser (paper §III): virtual shape, cost, CMA-ES on the onboard model, the test matrix."""
