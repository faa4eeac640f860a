"""Shapes every network shares: 28 × 28 windows in, 64-d embeddings out."""

from dataset.schema import N_CHANNELS, WINDOW_SAMPLES

EMBEDDING_DIM = 64

__all__ = ["EMBEDDING_DIM", "N_CHANNELS", "WINDOW_SAMPLES"]
