"""Deployment: compose, MLflow as a server, S3, Ray, separate worker processes."""
