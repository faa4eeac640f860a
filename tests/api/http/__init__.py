"""The HTTP API: its spec, error table, validation, limits and predictions."""
