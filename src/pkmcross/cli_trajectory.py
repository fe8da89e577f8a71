"""``pkmcross trajectory`` (filled in with the trajectory module)."""


def add_parser(sub):
    return None
