"""The contactlab command: its exit codes, ingest from the command line, progress bars."""
