"""User-facing errors: one line that names the problem and the fix; the CLI prints it and exits 2."""


class LlitError(Exception):
    """An error caused by the user's input or environment, not by a bug in llit-bench."""
