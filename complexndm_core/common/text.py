"""Text for a person: an exception as the one sentence a user reads."""


def one_line(err: BaseException) -> str:
    """An exception as one line: its message's first line (the type name when it has none)."""
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__
