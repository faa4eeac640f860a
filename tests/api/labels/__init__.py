"""Labels over HTTP: edits, exports, concurrent writers, suggestions, the run view's data."""
