"""Uploads: multipart and resumable (tus) bodies, staging, the upload's metadata."""
