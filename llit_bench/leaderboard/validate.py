"""Validation of results and submissions: every problem found, one line each, naming the field.

Checks: the JSON parses; the JSON Schema (`schemas/*.schema.json`, versioned); P, F and G
recomputed from the success matrix; dataset ids and sha256 against the manifest of the result's
sequence (`store.manifest_path`); the protocol id and version against the protocol files; seeds
against the protocol's seeds; a submission holds one method, sequence and protocol, and at least
MIN_SEEDS distinct seeds.
"""

from __future__ import annotations

import copy
import json
from importlib import resources
from pathlib import Path

from ..errors import LlitError
from ..protocol.metrics import compute_metrics
from ..protocol.result import Result
from ..protocol.spec import load_protocol
from ..store import manifest_entries, manifest_path

MIN_SEEDS = 3
TOLERANCE = 1e-6  # recomputed metrics must match to rounding


def schema(name: str) -> dict:
    return json.loads(resources.files("llit_bench.leaderboard").joinpath("schemas", f"{name}-v1.schema.json").read_text())


def read_json(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except OSError as e:
        raise LlitError(f"{path}: cannot read ({e.strerror})") from None
    except ValueError as e:
        raise LlitError(f"{path}: not valid JSON (truncated or edited?): {e}") from None


def _schema_problems(doc: dict, name: str) -> list[str]:
    import jsonschema
    from referencing import Registry, Resource

    result = schema("result")
    registry = Registry().with_resource(result["$id"], Resource.from_contents(result))
    validator = jsonschema.Draft202012Validator(schema(name), registry=registry)
    out = []
    for e in sorted(validator.iter_errors(doc), key=lambda e: list(e.absolute_path)):
        where = ".".join(str(p) for p in e.absolute_path) or "(top level)"
        out.append(f"{where}: {e.message}")
    return out


def result_problems(result: dict, manifest_dir: str | Path = "datasets", where: str = "") -> list[str]:
    """Everything wrong with one run's result (empty when valid)."""
    p = _schema_problems(result, "result")
    if p:
        return [f"{where}{x}" for x in p]
    out = []
    r = Result.from_dict(result)
    sm = r.success_matrix
    try:
        proto = load_protocol(r.protocol.id)
    except LlitError as e:
        return [f"{where}protocol.id: {e}"]
    if r.protocol.version != proto.version:
        out.append(f"{where}protocol.version: {r.protocol.version}, but protocol {proto.id} is version {proto.version}")
    if r.seed not in proto.seeds:
        out.append(f"{where}seed: {r.seed} is not one of protocol {proto.id}'s seeds {list(proto.seeds)}")
    n_tasks = len(r.sequence.tasks)
    if any(len(row) != n_tasks for row in sm.success) or len(sm.success) != len(sm.steps):
        return out + [f"{where}success_matrix: shape does not match {len(sm.steps)} evaluations × {n_tasks} tasks"]
    try:
        spec = r.protocol.spec
        metrics = compute_metrics(sm.success, sm.steps, spec["steps_per_task"], spec["threshold"], spec["consecutive"])
    except (KeyError, ValueError) as e:
        return out + [f"{where}success_matrix: metrics cannot be recomputed ({e})"]
    for k, v in metrics.items():
        if k in r.metrics and abs(r.metrics[k] - v) > TOLERANCE:
            out.append(f"{where}metrics.{k}: {r.metrics[k]} but the success matrix gives {v:.6g}")
    try:
        manifest = manifest_path(r.sequence.name, manifest_dir)
        hashes = {k: e["sha256"] for k, e in manifest_entries(manifest).items()}
    except LlitError as e:
        return out + [f"{where}sequence.name: {e}"]
    for i, d in enumerate(r.datasets):
        if d["id"] not in hashes:
            out.append(f"{where}datasets[{i}].id: {d['id']} is not in {manifest}")
        elif hashes[d["id"]] != d["sha256"]:
            out.append(f"{where}datasets[{i}].sha256: {d['sha256'][:12]}… differs from {manifest}'s {hashes[d['id']][:12]}… ({d['id']})")
    return out


def load_result(path: Path, manifest_dir: str | Path = "datasets") -> Result:
    """A validated result file; a one-line error naming its first problem."""
    doc = read_json(path)
    problems = result_problems(doc, manifest_dir) if isinstance(doc, dict) else ["(top level): not a JSON object"]
    if problems:
        raise LlitError(f"{path}: {problems[0]} (llit-bench leaderboard validate {path})")
    return Result.from_dict(doc)


def submission_problems(sub: dict, manifest_dir: str | Path = "datasets", min_seeds: int = MIN_SEEDS) -> list[str]:
    p = _schema_problems(sub, "submission")
    if p:
        return p
    out = []
    for i, r in enumerate(sub["runs"]):
        out += result_problems(r, manifest_dir, where=f"runs[{i}].")
        for field, value in (
            ("method.name", r["method"]["name"]),
            ("sequence.name", r["sequence"]["name"]),
            ("protocol.id", r["protocol"]["id"]),
        ):
            expected = sub[field.split(".")[0]]
            if value != expected:
                out.append(f"runs[{i}].{field}: {value}, but the submission is for {expected}")
    reference = _configuration(sub["runs"][0])
    for i, r in enumerate(sub["runs"][1:], start=1):
        config = _configuration(r)
        differ = sorted(k for k in reference.keys() | config.keys() if reference.get(k) != config.get(k))
        if differ:
            out.append(
                f"runs[{i}]: settings differ from runs[0]'s in {', '.join(differ)}; a submission holds one configuration "
                "(pack only runs made with the same method settings)"
            )
    seeds = [r["seed"] for r in sub["runs"]]
    if len(set(seeds)) != len(seeds):
        out.append(f"runs: seeds repeat ({seeds})")
    if len(set(seeds)) < min_seeds:
        out.append(f"runs: {len(set(seeds))} seed(s); a submission needs at least {min_seeds}")
    return out


def _configuration(run: dict) -> dict:
    """What must be the same in every run of a submission: the method's settings and overrides, not
    what depends on the seed (the pre-trained backbone's cache key and weights depend on it)."""
    config = copy.deepcopy(run["method"].get("config", {}))
    if isinstance(config.get("pretrained_on"), dict):
        config["pretrained_on"].pop("key", None)
        config["pretrained_on"].pop("weights_sha256", None)
    return {
        **{f"method.config.{k}": v for k, v in config.items()},
        "run_config.extra": run.get("run_config", {}).get("extra", {}),
        "protocol.version": run["protocol"].get("version"),
    }


def validate_file(path: Path, manifest_dir: str | Path = "datasets") -> list[str]:
    doc = read_json(path)
    if not isinstance(doc, dict):
        return ["(top level): not a JSON object"]
    return submission_problems(doc, manifest_dir) if "runs" in doc else result_problems(doc, manifest_dir)
