"""The force balance: `balance.F` [Fx, Fy, Mz] at 1 kHz in the balance frame (turns with the table)."""

from .process import Balance

PROCESS = Balance
