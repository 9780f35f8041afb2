"""Who scored: rater names, pairwise choices, and how they are checked.

Every score a person gives is stored with the rater who gave it (docs/learning.md, "Raters").
On loopback a rater's name is free text; under the remote profile it is the authenticated user
of the link the score came over (the API decides which). Either way the name is checked here,
so that the page, ``hubot eval``, the API and the store refuse the same names with the same
words.
"""

from __future__ import annotations

from dataclasses import dataclass

#: The rater of a score given before raters were recorded, or by a client that named none.
UNKNOWN = "unknown"

#: What a learning curve over every rater is called (so no rater may have the name).
ALL_RATERS = "*"

#: The longest rater name, in characters: a person's name or a study's participant code fits;
#: the schema checks it too.
MAX_RATER_LENGTH = 64

#: A pairwise answer about candidates A (shown first) and B (shown after it): which was better.
CHOICES = ("a", "same", "b")


def check_rater(name: object) -> str:
    """``name`` trimmed, if it is a usable rater name; else a ValueError saying why."""
    if not isinstance(name, str):
        raise ValueError(f"rater {name!r}: expected a name (text)")
    trimmed = name.strip()
    if not trimmed:
        raise ValueError("rater name is empty: expected 1 to 64 printable characters")
    if len(trimmed) > MAX_RATER_LENGTH:
        raise ValueError(
            f"rater name of {len(trimmed)} characters: expected at most {MAX_RATER_LENGTH}"
        )
    if trimmed == ALL_RATERS:
        raise ValueError(f"rater name {ALL_RATERS!r} is reserved for every rater together")
    if not trimmed.isprintable():
        bad = next(c for c in trimmed if not c.isprintable())
        raise ValueError(
            f"rater name {trimmed!r} holds the control character U+{ord(bad):04X}: "
            "expected printable characters only"
        )
    return trimmed


def check_choice(choice: object) -> str:
    """``choice`` if it is one of :data:`CHOICES`, else a ValueError naming them."""
    if not isinstance(choice, str) or choice not in CHOICES:
        raise ValueError(f"choice {choice!r}: expected one of 'a' (A better), 'same', 'b'")
    return choice


@dataclass(frozen=True, slots=True)
class Rating:
    """One rater's answer about one candidate: a score 0–9, or a choice against candidate
    ``versus`` (A) when the candidate is B; ``seconds`` from the candidate's display to it."""

    rater: str
    score: int | None = None
    choice: str | None = None
    versus: int | None = None
    seconds: float | None = None

    def __post_init__(self) -> None:
        check_rater(self.rater)
        if (self.score is None) == (self.choice is None):
            raise ValueError("a rating is a score or a choice, exactly one of them")
        if self.choice is not None:
            check_choice(self.choice)
            if self.versus is None or self.versus < 1:
                raise ValueError(f"choice {self.choice!r} needs the candidate it is against")
        elif self.versus is not None:
            raise ValueError("a score is against no other candidate: versus must be None")
        if self.seconds is not None and not (self.seconds >= 0):
            raise ValueError(f"seconds {self.seconds!r}: expected a time >= 0")
