"""Verification records: checked again by `build` from the evidence they carry, and signed.

A record (`<records>/<run_sha256>.json`, written by `verify --write`) says that one run was rerun
and what the rerun gave: its success matrix and its returns matrix (`run.evidence`). `build` does
not take the record's word for the outcome (`passed`, `exact`, `dP`): it recomputes, from the
evidence and the submission's own run, whether the rerun was exact and whether it lies within the
episode-noise bounds of `verify.py`, with the episode counts of the protocol file. A record
without evidence (written before 2026-12-21) or for another protocol counts for nothing.

Anyone can write a file, evidence included. A record signed with an SSH key (`verify --sign KEY`:
`ssh-keygen -Y sign`, namespace `llit-bench-verification`, the signature beside the record as
`.json.sig`) says who stands behind it, and `build --allowed-signers FILE` (ssh-keygen's
allowed_signers format: `principal key-type key`) counts only records signed by a key listed
there, naming the signer on the board. Without that file a board marks its verified runs
"unsigned": they are as trustworthy as whoever committed the records.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import LlitError
from ..protocol.metrics import as_matrix, compute_metrics
from ..protocol.schedule import schedule_of
from ..protocol.spec import load_protocol

NAMESPACE = "llit-bench-verification"
"""the ssh-keygen -Y namespace of a record's signature: a signature made for anything else does not verify"""


@dataclass(frozen=True)
class Checked:
    """What a record shows about its run, recomputed from its evidence."""

    exact: bool
    """the rerun's success and returns equal the run's, entry for entry"""
    within: bool
    """every success entry within its episode-noise bound (`verify.entry_tolerance`)"""
    dP: float
    dF: float
    signer: str | None
    """the allowed principal whose key signed the record (None: unsigned, or no allowed signers given)"""


def check_evidence(record: Any, run: dict[str, Any]) -> Checked | None:
    """The record's evidence against `run` (a submission's run as a dict); None where the record holds
    none, or evidence of another shape or protocol."""
    from .verify import entry_tolerance

    if not isinstance(record, dict) or not isinstance(record.get("run"), dict):
        return None
    evidence = record["run"].get("evidence")
    proto_id, version = run["protocol"]["id"], run["protocol"]["version"]
    if not isinstance(evidence, dict) or record.get("protocol") != f"{proto_id} v{version}":
        return None
    try:
        proto = load_protocol(proto_id)
        ours, theirs = as_matrix(run["success_matrix"]["success"]), as_matrix(evidence.get("success"))
    except (LlitError, ValueError, TypeError):
        return None
    if ours.shape != theirs.shape or (np.isnan(ours) != np.isnan(theirs)).any():
        return None
    steps = run["success_matrix"]["steps"]
    _, counts = schedule_of(proto, run["sequence"]["tasks"])
    bound = np.vectorize(lambda n: entry_tolerance(int(n)) if n else 0.0)(np.asarray(counts, dtype=float))
    gap = np.nan_to_num(np.abs(ours - theirs))
    same_returns = _equal(run.get("returns_matrix"), evidence.get("returns"))
    m_ours = compute_metrics(ours, steps, proto.steps_per_task, proto.threshold, proto.consecutive)
    m_theirs = compute_metrics(theirs, steps, proto.steps_per_task, proto.threshold, proto.consecutive)
    return Checked(
        exact=bool((gap == 0).all()) and same_returns,
        within=bool((gap <= bound + 1e-9).all()),
        dP=m_theirs["P"] - m_ours["P"],
        dF=m_theirs["F"] - m_ours["F"],
        signer=None,
    )


def _equal(ours: Any, theirs: Any) -> bool:
    if ours is None:
        return theirs is None
    try:
        return np.array_equal(np.asarray(ours, dtype=float), np.asarray(theirs, dtype=float), equal_nan=True)
    except (ValueError, TypeError):
        return False


def sign(path: Path, key: Path) -> Path:
    """Sign the record at `path` with the SSH private key `key`; the signature's path."""
    _ssh_keygen(["-Y", "sign", "-f", str(key), "-n", NAMESPACE, str(path)], f"cannot sign {path} with {key}")
    return Path(f"{path}.sig")


def signer(path: Path, allowed_signers: Path) -> str | None:
    """The principal of `allowed_signers` whose key made the valid signature beside `path`, or None."""
    sig = Path(f"{path}.sig")
    if not sig.is_file():
        return None
    found = _ssh_keygen(["-Y", "find-principals", "-s", str(sig), "-f", str(allowed_signers)], None)
    for principal in (found or "").split():
        with open(path, "rb") as f:
            ok = subprocess.run(
                ["ssh-keygen", "-Y", "verify", "-f", str(allowed_signers), "-I", principal, "-n", NAMESPACE, "-s", str(sig)],
                stdin=f,
                capture_output=True,
                timeout=30,
            )
        if ok.returncode == 0:
            return principal
    return None


def _ssh_keygen(args: list[str], failure: str | None) -> str | None:
    """Run ssh-keygen; its stdout, or None on failure (a one-line LlitError where `failure` names it)."""
    try:
        res = subprocess.run(["ssh-keygen", *args], capture_output=True, text=True, timeout=30)
    except FileNotFoundError:
        raise LlitError(
            "signing and checking verification records needs ssh-keygen (OpenSSH 8.2 or later); install openssh-client"
        ) from None
    if res.returncode != 0:
        if failure is None:
            return None
        reason = (res.stderr.strip().splitlines() or ["ssh-keygen failed"])[-1]
        raise LlitError(f"{failure}: {reason}")
    return res.stdout
