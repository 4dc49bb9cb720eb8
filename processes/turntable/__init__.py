"""The turntable: `opt.psi_ref` in, `table.psi`, `table.rate`, `table.cmd` out; the sim driver writes `truth.alpha`."""

from .process import Turntable

PROCESS = Turntable
