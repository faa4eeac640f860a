"""The ``contactlab`` command line: one module per command group, all on the group of ``main``.

Importing the package registers every command; ``main`` is the console script.
"""

# Each import registers its commands on the group.
from . import (  # noqa: F401
    data,
    dataset,
    demo,
    detect,
    jobs,
    label,
    models,
    serve,
    tables,
    token,
    train,
)
from .main import main

__all__ = ["main"]
