"""The application layer: the Workspace and settings, the one error table, and the use cases
that compose the domain packages, so the CLI, the HTTP API and the worker give the same numbers."""
