"""Example systems. They know nothing of the solver beyond the `Problem` signature."""

from . import acrobot as acrobot
