"""dsim: a decentralised shared-variable bus on Eclipse Zenoh."""

__version__ = "0.1.0"

from .bus import Bus, Sample  # noqa: E402
from .runtime import Process  # noqa: E402
from .spec import Var, VarError  # noqa: E402

__all__ = ["Bus", "Process", "Sample", "Var", "VarError", "__version__"]
