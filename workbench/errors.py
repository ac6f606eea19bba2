"""Exception and warning types shared by the whole workbench.

Every error raised for bad user input is a :class:`WorkbenchError` whose message names the offending
file or parameter and the problem, so that the CLI, the browser app and the REST backend can show it
as it is.
"""

from __future__ import annotations

from pathlib import Path


class WorkbenchError(Exception):
    """Base class of all errors the workbench raises on purpose."""


class InputError(WorkbenchError, ValueError):
    """Bad input: a corrupt file, a wrong shape, an out-of-range parameter.

    Parameters
    ----------
    problem:
        What is wrong, in words a user understands.
    source:
        The file path or parameter name the problem is about (optional).
    """

    def __init__(self, problem: str, source: str | Path | None = None) -> None:
        self.problem = problem
        self.source = None if source is None else str(source)
        super().__init__(f"{self.source}: {problem}" if self.source else problem)


class FormatError(InputError):
    """A file that cannot be read: unknown format, corrupt or truncated content."""


class CommandError(WorkbenchError, ValueError):
    """A command that was rejected; the model it was applied to is unchanged."""


class ConvergenceError(WorkbenchError, RuntimeError):
    """A solver did not converge (or an element inverted); the model state is unchanged."""


class PluginError(WorkbenchError):
    """A plugin could not be loaded or does not implement its extension point."""


class MissingDependencyError(WorkbenchError, ImportError):
    """An optional dependency is needed for this feature; the message names the package to install."""


class WorkbenchWarning(UserWarning):
    """Warnings the workbench emits on purpose (tests turn them into errors unless expected)."""
