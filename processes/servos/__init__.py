"""The 12 wing servos: `control.theta_cmd` in, `servos.theta` out; the sim driver writes `truth.z`."""

from .process import Servos

PROCESS = Servos
