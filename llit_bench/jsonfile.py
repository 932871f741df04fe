"""One reader for every JSON file the package reads: results, submissions, verification records,
backbone records, manifests, dataset metadata and caches.

It opens regular files only (a FIFO would block, /dev/zero never ends), reads at most `max_bytes`,
refuses nesting deeper than `max_depth` without recursing, and turns every failure into a one-line
LlitError naming the file, what it was read as, and what to do.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

from .errors import LlitError

MAX_BYTES = 64 << 20
"""the largest JSON file read: a cw10 submission of three seeds is about 1 MB"""
MAX_DEPTH = 32
"""the deepest nesting read: a result nests about 8 deep"""


def read_json(path: str | os.PathLike, what: str = "JSON file", max_bytes: int = MAX_BYTES, max_depth: int = MAX_DEPTH) -> Any:
    """The parsed JSON of a regular file of at most `max_bytes`, nested at most `max_depth` deep."""
    path = Path(path)
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise LlitError(f"{path}: not a regular file; give the path of a {what}")
        with open(path, "rb") as f:
            raw = f.read(max_bytes + 1)  # the cap bounds the read itself, whatever the file's size says
    except OSError as e:
        raise LlitError(f"{path}: cannot read ({e.strerror or e.__class__.__name__})") from None
    if len(raw) > max_bytes:
        raise LlitError(f"{path}: more than the {max_bytes} bytes a {what} may have")
    try:
        doc = json.loads(raw)
    except RecursionError:
        raise LlitError(f"{path}: JSON nested more than {max_depth} deep; not a {what}") from None
    except ValueError as e:
        raise LlitError(f"{path}: not valid JSON (truncated or edited?): {e}; not a {what}") from None
    if depth(doc, max_depth) > max_depth:
        raise LlitError(f"{path}: JSON nested more than {max_depth} deep; not a {what}")
    return doc


def depth(doc: Any, limit: int = MAX_DEPTH) -> int:
    """Nesting depth of parsed JSON, without recursion; stops counting past `limit`."""
    deepest, stack = 0, [(doc, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if d > limit:
            break
        children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        stack.extend((c, d + 1) for c in children if isinstance(c, dict | list))
    return deepest
