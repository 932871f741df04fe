"""Dataset manifests: `datasets/<sequence>.json` lists each dataset's id, size and sha256.

`sha256` is the hash of the dataset's `main_data.hdf5` (the data; `metadata.json` holds the
command and package versions, which may differ between two runs that write the same data).
Anyone can regenerate the datasets with the recorded command and compare hashes.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from .collect.writer import dataset_path
from .provenance import atomic_write_text, sha256_file

MANIFEST_VERSION = 1
DEFAULT_MANIFEST_DIR = Path("datasets")


def dataset_entry(dataset_id: str, root: str | os.PathLike | None = None) -> dict[str, Any]:
    """Manifest entry of a dataset on disk."""
    data = dataset_path(dataset_id, root) / "data"
    meta = json.loads((data / "metadata.json").read_text())
    llit = meta.get("llit", {})
    return {
        "id": dataset_id,
        "task": llit.get("task_card", {}).get("id"),
        "quality": llit.get("quality", {}).get("quality"),
        "episodes": meta["total_episodes"],
        "steps": meta["total_steps"],
        "size_bytes": (data / "main_data.hdf5").stat().st_size,  # not metadata.json: its command line varies
        "sha256": sha256_file(data / "main_data.hdf5"),
        "seed": llit.get("seed"),
        "horizon": llit.get("horizon"),
        "success_rate": llit.get("measured", {}).get("success_rate"),
        "command": llit.get("regenerate"),
    }


def read_manifest(path: str | os.PathLike) -> dict[str, Any]:
    path = Path(path)
    manifest = json.loads(path.read_text())
    if manifest.get("manifest_version") != MANIFEST_VERSION or "datasets" not in manifest:
        raise ValueError(f"{path} is not an llit-bench manifest (version {MANIFEST_VERSION})")
    return manifest


def manifest_hashes(manifest_dir: str | os.PathLike) -> dict[str, str]:
    """dataset id -> sha256 over every readable manifest in a folder (the first one listing an id wins)."""
    out: dict[str, str] = {}
    for path in sorted(Path(manifest_dir).glob("*.json")):
        try:
            entries = read_manifest(path)["datasets"]
        except (OSError, ValueError):
            continue  # not a manifest (e.g. expert_success.json)
        for e in entries:
            out.setdefault(e["id"], e["sha256"])
    return out


def update_manifest(path: str | os.PathLike, name: str, entries: list[dict[str, Any]]) -> None:
    """Insert or replace entries (by id) in a manifest; written atomically, sorted for clean diffs."""
    path = Path(path)
    manifest = read_manifest(path) if path.exists() else {"manifest_version": MANIFEST_VERSION, "name": name, "datasets": []}
    by_id = {e["id"]: e for e in manifest["datasets"]}
    by_id.update({e["id"]: e for e in entries})
    manifest["datasets"] = [by_id[k] for k in sorted(by_id)]
    atomic_write_text(path, json.dumps(manifest, indent=2) + "\n")


def verify_dataset(entry: dict[str, Any], root: str | os.PathLike | None = None) -> str | None:
    """None if the dataset on disk matches its entry, else a one-line problem naming the path."""
    import h5py

    data = dataset_path(entry["id"], root) / "data"
    hdf5 = data / "main_data.hdf5"
    if not hdf5.exists():
        hint = f"; regenerate with `{entry['command']}`" if entry.get("command") else ""
        return f"{data}: missing{hint}"
    try:
        json.loads((data / "metadata.json").read_text())
    except (OSError, ValueError) as e:
        return f"{data / 'metadata.json'}: unreadable metadata ({e.__class__.__name__})"
    try:
        with h5py.File(hdf5, "r") as f:
            n = len(f.keys())
            for key in f:  # touch every array so truncation inside the file is caught too
                for name in ("observations", "actions", "rewards"):
                    f[key][name][()]
    except Exception as e:  # h5py raises OSError, KeyError, RuntimeError on damaged files
        return f"{hdf5}: unreadable HDF5 ({str(e).splitlines()[0][:120]})"
    if n != entry["episodes"]:
        return f"{hdf5}: {n} episodes, manifest says {entry['episodes']}"
    digest = sha256_file(hdf5)
    if digest != entry["sha256"]:
        return f"{hdf5}: sha256 mismatch (manifest {entry['sha256'][:12]}…, file {digest[:12]}…)"
    return None


def verify_manifest(path: str | os.PathLike, root: str | os.PathLike | None = None) -> list[str]:
    """Every problem found for the datasets of a manifest, one line each."""
    return [p for e in read_manifest(path)["datasets"] if (p := verify_dataset(e, root))]
