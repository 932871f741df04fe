"""User-facing errors: one line that names the problem and the fix; the CLI prints it and exits 2."""


class LlitError(Exception):
    """An error caused by the user's input or environment, not by a bug in llit-bench."""


class Interrupted(LlitError):
    """The user stopped a long job (Ctrl-C); what it finished is kept and a rerun resumes. Exit code 130."""
