"""The onboard model (paper §III-D): two Gaussian RBF networks, their replay buffer and on-line training."""
