"""Errors and failure values shared by all stages.

Bad input raises :class:`InputError` (or a subclass) naming the file and the
field; a failed *estimate* inside a sweep is not an exception but a value (see
:class:`Failure`), so one bad case never ends a sweep.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


class InputError(ValueError):
    """Invalid user input.  ``str(err)`` reads ``SOURCE: FIELD: message``.

    ``source`` is the file (or preset) the value came from, ``field`` the dotted
    field name inside it, e.g. ``profile.aperture_radius``.
    """

    def __init__(self, message: str, *, field: str | None = None, source: str | None = None):
        self.message = message
        self.field = field
        self.source = source
        super().__init__(self._compose())

    def _compose(self) -> str:
        parts = [p for p in (self.source, self.field) if p]
        return ": ".join(parts + [self.message])

    def with_source(self, source: str) -> "InputError":
        """Same error, attributed to ``source`` (keeps an already-set source)."""
        if self.source:
            return self
        return type(self)(self.message, field=self.field, source=source)


class DesignError(InputError):
    """A mirror design that is invalid or physically impossible."""


class RigError(InputError):
    """A rig or world that cannot work (camera inside the glass, board behind a wall, a view blocked, ...)."""


class DeformationError(InputError):
    """A manufacturing deformation specification that is invalid."""


@dataclass(frozen=True)
class Failure:
    """A failed estimate: what was attempted and why it failed (never raised)."""

    stage: str
    reason: str
    detail: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"failed": True, "stage": self.stage, "reason": self.reason, "detail": self.detail or {}}
