"""The recorder: the experiment's variables to an MCAP file (dsim/recording.py), kept with the run."""


def __getattr__(name: str):
    """PROCESS loads on demand, as in the other process packages."""
    if name != "PROCESS":
        raise AttributeError(name)
    from .process import Recorder
    return Recorder
