"""User-facing errors: one line that names the problem and the fix; the CLI prints it and exits 2."""


class LlitError(Exception):
    """An error caused by the user's input or environment, not by a bug in llit-bench."""


class Interrupted(LlitError):
    """The user stopped a long job (Ctrl-C); what it finished is kept and a rerun resumes. Exit code 130."""


# C0 and C1 controls, DEL, and the Unicode bidirectional overrides and isolates: what can move the
# cursor, recolour, hide or reorder what a terminal shows
_UNSAFE = {c: f"\\x{c:02x}" for c in [*range(0x20), 0x7F, *range(0x80, 0xA0)]} | {
    c: f"\\u{c:04x}" for c in [*range(0x202A, 0x202F), *range(0x2066, 0x206A)]
}


def printable(text: str, keep_newlines: bool = False) -> str:
    """`text` with every terminal control escaped (a result's method name can carry a newline and an
    escape sequence that would print a forged line); tabs stay, newlines too with `keep_newlines`."""
    table = {k: v for k, v in _UNSAFE.items() if k != 0x09 and not (keep_newlines and k == 0x0A)}
    return text.translate(table)
