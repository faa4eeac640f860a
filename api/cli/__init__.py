"""The ``contactlab`` command line: one module per command group, all on the group of ``main``.

Importing the package registers every command; ``main`` is the console script.
"""

from . import data, dataset, demo, jobs, label, serve, tables, token, train  # noqa: F401
from .main import main

__all__ = ["main"]
