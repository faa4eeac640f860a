"""A log's fingerprint (sha256 of its bytes) and the run ids derived from it."""

from __future__ import annotations

import hashlib
from pathlib import Path


def log_digest(path: Path) -> str:
    """sha256 over a file, or over a rosbag2 folder's files in name order."""
    digest = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for file in files:
        if path.is_dir():
            digest.update(str(file.relative_to(path)).encode() + b"\0")
        with file.open("rb") as f:
            while chunk := f.read(1 << 22):
                digest.update(chunk)
    return digest.hexdigest()


def log_size(path: Path) -> int:
    """Bytes of a log file, or of a rosbag2 folder's files."""
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def run_id_for(digest: str, topic: str) -> str:
    return hashlib.sha256(f"{digest}:{topic}".encode()).hexdigest()[:16]
