"""Deprecated names kept for one release: renamed keywords and functions warn and work."""

from __future__ import annotations

import functools
import warnings


def warn(old: str, new: str, stacklevel: int = 3) -> None:
    warnings.warn(f"jilqr: {old} is deprecated and will be removed in the next release; use {new}",
                  DeprecationWarning, stacklevel=stacklevel)


def renamed_keyword(old: str, new: str):
    """Decorator: accept ``old=`` as a deprecated spelling of the keyword ``new=``."""

    def wrap(fun):
        @functools.wraps(fun)
        def inner(*args, **kwargs):
            if old in kwargs:
                if new in kwargs:
                    raise TypeError(f"{fun.__name__}() got both {new}= and its deprecated spelling {old}=")
                warn(f"the keyword {old}= of {fun.__name__}()", f"{new}=")
                kwargs[new] = kwargs.pop(old)
            return fun(*args, **kwargs)

        return inner

    return wrap


def renamed_function(fun, old: str, new: str):
    """A deprecated alias `old` of `fun` (known as `new`) that warns on every call."""

    @functools.wraps(fun)
    def alias(*args, **kwargs):
        warn(f"{old}()", f"{new}()")
        return fun(*args, **kwargs)

    alias.__name__ = alias.__qualname__ = old.rsplit(".", 1)[-1]
    alias.__doc__ = f"Deprecated alias of `{new}` (kept for one release).\n\n" + (fun.__doc__ or "")
    return alias
