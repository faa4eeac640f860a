"""``python -m api`` runs the contactlab command line."""

from .cli import main

main()
