"""How models are named and referred to: ``contact-<target>``, ``NAME@VERSION`` and the
``champion`` alias."""

from __future__ import annotations

from dataclasses import dataclass

from .errors import TrainerError

__all__ = ["CHAMPION", "MODEL_VERSION_MAX", "ModelRef", "model_name"]

CHAMPION = "champion"
# MLflow keeps a model version in a 32-bit INTEGER column on PostgreSQL: a larger number names
# no version, and is refused here rather than overflowing inside the registry.
MODEL_VERSION_MAX = 2**31 - 1


def model_name(target: str) -> str:
    """The registered model a recipe of ``target`` is a version of."""
    return f"contact-{target}"


@dataclass
class ModelRef:
    name: str
    version: int | None = None  # None: the champion
    alias: str | None = None

    @classmethod
    def parse(cls, text: str) -> ModelRef:
        name, _, rest = text.partition("@")
        if not name:
            raise TrainerError(
                f"bad model reference {text!r}; use NAME, NAME@VERSION or NAME@champion"
            )
        if rest in ("", CHAMPION):
            return cls(name, None, CHAMPION)
        # isascii: str.isdigit also takes "²", which int() refuses.
        if not (rest.isascii() and rest.isdigit()) or not 1 <= int(rest) <= MODEL_VERSION_MAX:
            raise TrainerError(f"bad model version {rest!r} in {text!r}")
        return cls(name, int(rest))
