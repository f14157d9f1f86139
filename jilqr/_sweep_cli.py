"""Placeholder registration for `jilqr sweep` (see issue 5); replaced by the sweep module."""


def register(sub):
    return None
