"""The one exception type for problems a user can cause and fix."""


class DepthPoseError(Exception):
    """Bad input or a failed stage, with a message that names the file and the fix.

    Operators turn it into ``self.report({'ERROR'}, str(e))``; the CLI prints it on
    one line and exits non-zero. Never raise it for programming errors.
    """


class Cancelled(DepthPoseError):
    """The user cancelled a long call (its progress callback returned True, see
    core/progress.py). What was written so far is left consistent: a results folder
    keeps the frames fitted until then, a reconstruction or an import writes nothing.
    Callers recognise it by type (``isinstance(e, Cancelled)``), before DepthPoseError."""
