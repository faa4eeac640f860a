"""The operations the CLI, the HTTP API and the worker share, so all give the same numbers."""
