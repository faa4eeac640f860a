"""Durable jobs: the queue in the database, the worker that runs them, the retrain policy."""
