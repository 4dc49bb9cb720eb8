"""The zenoh key layout of a dsim session (README, "Wire format")."""


def frame(session: str, process: str) -> str:
    return f"dsim/{session}/frame/{process}"


def blob(session: str, process: str) -> str:
    return f"dsim/{session}/blob/{process}"


def alive(session: str, host: str, process: str) -> str:
    return f"dsim/{session}/alive/{host}/{process}"


def meta(session: str, process: str) -> str:
    return f"dsim/{session}/meta/{process}"


def snapshot(session: str, process: str) -> str:
    return f"dsim/{session}/snapshot/{process}"


def setter(session: str, process: str) -> str:
    return f"dsim/{session}/set/{process}"


def last(key: str) -> str:
    """The process name at the end of a key."""
    return str(key).rsplit("/", 1)[-1]
