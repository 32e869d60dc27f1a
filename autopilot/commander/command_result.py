"""The answer to a command: a MAV_RESULT code and a message for the operator."""

from __future__ import annotations

from dataclasses import dataclass

# MAV_RESULT values used by the flight code (common.xml).
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_DENIED = 2


@dataclass(frozen=True)
class CommandResult:
    """The outcome of a command: a MAV_RESULT code and, if not empty, a message for the operator."""

    result: int
    text: str = ""


ACCEPTED = CommandResult(MAV_RESULT_ACCEPTED)


def denied(text: str) -> CommandResult:
    """A refusal, with the reason the operator is told."""
    return CommandResult(MAV_RESULT_DENIED, text)
