"""How a setting is declared: ``P`` (default, unit, meaning, bounds) and ``Section`` (a frozen table of them).

The drivers declare their link settings with these (``drivers.vocab.link_settings``) and the app composes them
with its own sections into one ``Config`` (``app/config.py``), so every parameter is declared once, with its
unit and bounds, and a driver needs no part of the app to know what it is configured with. Bounds are enforced
at load; a refusal names the key, the value and the allowed range (``app.config.format_validation_error``).
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


def P(default: Any, unit: str, doc: str, *, ge: float | None = None, le: float | None = None,
      gt: float | None = None, lt: float | None = None) -> Any:
    """Declare one parameter: default, unit, meaning and bounds (the bounds are enforced at load)."""
    return Field(default, ge=ge, le=le, gt=gt, lt=lt, description=doc, json_schema_extra={"unit": unit})


class Section(BaseModel):
    """Base of every config section: unknown keys are errors, values are frozen after load."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)
