"""How models are named and referred to: ``contact-<target>``, ``NAME@VERSION`` and the
``champion`` alias."""

from __future__ import annotations

from dataclasses import dataclass

from .errors import TrainerError

__all__ = ["CHAMPION", "ModelRef", "model_name"]

CHAMPION = "champion"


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
        if not rest.isdigit():
            raise TrainerError(f"bad model version {rest!r} in {text!r}")
        return cls(name, int(rest))
