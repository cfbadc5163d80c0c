"""Training conditions of the paper (Fig. 1C): Solo, Visual co-op, Haptic co-op."""

from __future__ import annotations

from enum import StrEnum


class Condition(StrEnum):
    #: One user, one box (n = 1, no synchronisation term).
    SOLO = "solo"
    #: Each user has a box of their own, coupled only to their own proxy (solo haptics); partners'
    #: boxes are shown, and the shared score uses the mean box position.
    VISUAL = "visual"
    #: The full coupled model of eq. 1–4: every proxy pulls every replica of the shared box.
    HAPTIC = "haptic"

    @classmethod
    def parse(cls, text: str) -> Condition:
        aliases = {"visual-coop": cls.VISUAL, "haptic-coop": cls.HAPTIC, "coop": cls.HAPTIC}
        key = text.strip().lower()
        if key in aliases:
            return aliases[key]
        try:
            return cls(key)
        except ValueError:
            names = ", ".join(c.value for c in cls)
            raise ValueError(f"unknown condition {text!r}; choose one of: {names}") from None

    @property
    def coupled(self) -> bool:
        """Whether remote proxies and replicas act on the local box."""
        return self is Condition.HAPTIC
