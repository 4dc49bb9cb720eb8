"""The tunnel's free stream: `tunnel.V`, `tunnel.rho` at 10 Hz."""

from .process import Tunnel

PROCESS = Tunnel
