"""The wind tunnel twin (simulation only): the aerodynamic plant in the loop of the simulated rig."""

from .sim import WindTunnel

PROCESS = WindTunnel
