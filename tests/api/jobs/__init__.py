"""Durable jobs: the queue, leases, the worker, retraining, restarts."""
