"""Provenance recorded with every artefact: package versions, command line, code revision, hardware."""

from __future__ import annotations

import functools
import hashlib
import json
import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

TRACKED_PACKAGES = ("llit-bench", "metaworld", "mujoco", "gymnasium", "minari", "h5py", "numpy", "torch")


def package_versions(packages: tuple[str, ...] = TRACKED_PACKAGES) -> dict[str, str]:
    """Installed version of each package, or "absent"."""
    out = {"python": platform.python_version()}
    for name in packages:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def command_line() -> str:
    """The command as the user typed it (program name normalised to `llit-bench`)."""
    argv = list(sys.argv)
    if argv and (argv[0].endswith("llit-bench") or argv[0].endswith("cli.py") or argv[0] == "-m"):
        argv[0] = "llit-bench"
    return shlex.join(argv)


@functools.cache
def git_revision() -> str | None:
    """Commit of the checkout llit-bench runs from, if it is one (with `-dirty` when modified).

    Read once per process: a long job calls it when it starts, so it records the code it was
    loaded from, not a commit made in the checkout while it ran."""
    root = Path(__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return None
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", "llit_bench"], capture_output=True, text=True)
        return sha.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return None


def hardware() -> dict[str, Any]:
    """CPU model and count, and torch's intra-op threads (a float reduction's order can depend on them)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    return {"cpu": cpu, "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(), "platform": platform.platform()}


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def stable_hash(obj: Any, n: int = 12) -> str:
    """Short hash of a JSON-serialisable object, independent of key order."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:n]


def _atomic_write(path: str | os.PathLike, write: Callable[[Path], None]) -> None:
    """`write` a temporary file next to `path`, then rename it over `path`: readers see the old or
    the new file, never a half-written one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    write(tmp)
    os.replace(tmp, path)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write a text file atomically (see `_atomic_write`)."""
    _atomic_write(path, lambda tmp: tmp.write_text(text))


def atomic_torch_save(path: str | os.PathLike, obj: Any) -> None:
    """`torch.save` atomically (see `_atomic_write`)."""
    import torch

    _atomic_write(path, lambda tmp: torch.save(obj, tmp))
