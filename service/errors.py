"""The service's refusals, one exception type per meaning; the API maps each to one status (``api/app.py``).

Every layer raises them (storage, spec, engine, api): this module imports
nothing of the service, so each can. None is a ``RuntimeError``: an
exception of another type that reaches the API is a bug, and a 500.

- :class:`NotFound` (404): no row with that id (job, trial, study, iteration).
- :class:`Conflict` (409): the operation does not fit the current state of
  what it names (cancel a job that has ended, tell a trial told before, read
  the best of a job that has none yet); it may fit later or after another call.
- :class:`BadState` (409): what is stored of a job cannot be used for
  the operation: a checkpoint that does not fit the job's optimizer, a best
  without usable metadata, a spec that no longer builds. Retrying will not help.
- :class:`Forbidden` (403): the caller is known, but its role (or ownership)
  does not allow the operation; the message names the role it needs.
- :class:`BadInput` (422): a field of the request is invalid; ``loc`` is
  its path (``SpecError``, the spec layer's name for it, is this class).
"""

from __future__ import annotations


class ServiceError(Exception):
    """A refusal whose message says what was refused and why (one sentence)."""


class NotFound(ServiceError, LookupError):
    """No row with the given id."""


class Conflict(ServiceError):
    """The operation does not fit the current state (of a job, a trial, a study)."""


class BadState(ServiceError):
    """What is stored of a job (checkpoint, best, spec) cannot be used for the operation."""


class Forbidden(ServiceError):
    """The authenticated caller may not do this: its role is too low, or what it names belongs to another owner."""


class BadInput(ServiceError, ValueError):
    """A request field is invalid; ``loc`` is the field's path, e.g. ``("algorithm", "params", "popsize")``."""

    def __init__(self, loc: tuple[str | int, ...], message: str) -> None:
        super().__init__(f"{'.'.join(map(str, loc))}: {message}")
        self.loc = loc
        self.message = message
