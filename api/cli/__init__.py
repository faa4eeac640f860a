"""The ``contactlab`` command line: one module per command group, all on the group of ``main``.

Importing the package registers every command; ``main`` is the console script.
"""

# Each import registers its commands on the group.
from . import data, dataset, demo, jobs, label, models, serve, tables, token, train  # noqa: F401
from .main import main

__all__ = ["main"]
