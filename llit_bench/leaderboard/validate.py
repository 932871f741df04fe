"""Validation of results and submissions: every problem found, one line each, naming the field.

Every check is against a source of truth, never against what the submission says about itself:
- the JSON parses, within `jsonfile`'s byte and depth caps, and follows the JSON Schema
  (`schemas/*.schema.json`, versioned);
- the protocol file (`protocol/files/<id>.json`): the id and version are known, the sequence is one
  it allows, the seed is one of its seeds, the recorded spec equals the file's, the step axis is
  exactly its evaluation schedule, and every success entry is finite, in [0, 1] and a multiple of
  1 / its episodes per evaluation;
- the task registry: the sequence is known and its task list is exactly the registry's;
- P, F and G recomputed from the matrix with the protocol file's δ, threshold and consecutive count;
- the dataset manifest of the sequence (`store.manifest_path`): one dataset per task, the id the
  protocol's quality gives, and its sha256;
- a submission holds one method, sequence and protocol, one configuration, and at least
  MIN_SEEDS distinct seeds.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from importlib import resources
from pathlib import Path

from ..envs import goal_stream
from ..errors import LlitError
from ..jsonfile import read_json as _read_json
from ..methods import METHODS, from_record, method_class
from ..protocol.metrics import compute_metrics, p_standard_error
from ..protocol.result import Result, canonical_name, setting_of
from ..protocol.schedule import schedule_of
from ..protocol.spec import Protocol, load_protocol
from ..store import accepted_sha256, dataset_id, manifest_entries, manifest_path
from ..tasks import get_sequence, get_task

MIN_SEEDS = 3
TOLERANCE = 1e-6  # recomputed metrics must match to rounding


def schema(name: str) -> dict:
    return json.loads(resources.files("llit_bench.leaderboard").joinpath("schemas", f"{name}-v1.schema.json").read_text())


def read_json(path: Path) -> dict:
    """A result, submission or record file: `jsonfile.read_json`'s caps, one-line errors."""
    return _read_json(path, "result or submission")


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
    r = Result.from_dict(result)
    out = _method_problems(r, where)
    try:
        proto = load_protocol(r.protocol.id)
    except LlitError as e:
        return [f"{where}protocol.id: {e}"]
    if r.protocol.version != proto.version:
        out.append(f"{where}protocol.version: {r.protocol.version}, but protocol {proto.id} is version {proto.version}")
    out += [f"{where}protocol.spec.{k}: {v}" for k, v in _spec_differences(r.protocol.spec, proto).items()]
    try:
        tasks = list(get_sequence(r.sequence.name))
    except LlitError as e:
        return out + [f"{where}sequence.name: {e}"]
    if not proto.allows(r.sequence.name):
        out.append(f"{where}sequence.name: protocol {proto.id} does not cover {r.sequence.name!r} (it covers {', '.join(proto.sequences)})")
    if r.sequence.tasks != tasks or r.success_matrix.tasks != tasks:
        return out + [f"{where}sequence.tasks: not the registry's tasks of {r.sequence.name} ({', '.join(tasks)})"]
    if r.seed not in proto.seeds:
        out.append(f"{where}seed: {r.seed} is not one of protocol {proto.id}'s seeds {list(proto.seeds)}")
    ran = (r.run_config or {}).get("seed")
    if ran is not None and ran != r.seed:  # the seed the run was configured with is the one it ran
        out.append(f"{where}seed: {r.seed}, but run_config.seed says the run ran seed {ran!r}")
    out += _backbone_problems(r, where)
    matrix = _matrix_problems(r, proto, tasks, where)
    if matrix:
        return out + matrix
    return (
        out
        + _metric_problems(r, proto, tasks, where)
        + _goal_problems(r, proto, tasks, where)
        + _dataset_problems(r, proto, tasks, manifest_dir, where)
    )


def _goal_problems(r: Result, proto: Protocol, tasks: list[str], where: str) -> list[str]:
    """A board run evaluates the test goals; under a protocol with `fresh_episodes` it records its
    final model on fresh goals with the eval seed its own seed gives (`envs.goal_stream`)."""
    goals = (r.run_config or {}).get("goals", "test")
    if goals != "test":
        return [f"{where}run_config.goals: {goals!r}: a run on the development goals is not a board result; rerun with --goals test"]
    fresh = r.fresh_goals
    if not proto.fresh_episodes:
        return [] if fresh is None else [f"{where}fresh_goals: protocol {proto.id} v{proto.version} evaluates no fresh goals"]
    if not isinstance(fresh, dict):
        return [f"{where}fresh_goals: missing; protocol {proto.id} v{proto.version} evaluates the final model on fresh goals"]
    _, seed = goal_stream("test", proto.eval_seed, r.seed)
    n, eval_tasks = proto.fresh_episodes, list(dict.fromkeys(tasks))
    if fresh.get("eval_seed") != seed or fresh.get("episodes") != n or fresh.get("tasks") != eval_tasks:
        return [f"{where}fresh_goals: not seed {r.seed}'s fresh goals (eval seed {seed}, {n} episodes of each of {len(eval_tasks)} tasks)"]
    success = fresh.get("success")
    if not (isinstance(success, list) and len(success) == len(eval_tasks)):
        return [f"{where}fresh_goals.success: not one success rate per task"]
    for i, x in enumerate(success):
        if not (isinstance(x, int | float) and math.isfinite(x) and 0 <= x <= 1 and abs(x * n - round(x * n)) < 1e-6):
            return [f"{where}fresh_goals.success[{i}]: {x!r} is not a success rate of {n} episodes"]
    p = sum(success) / len(success)
    if not isinstance(fresh.get("P"), int | float) or abs(fresh["P"] - p) > TOLERANCE:
        return [f"{where}fresh_goals.P: {fresh.get('P')!r} but its success rates give {p:.6g}"]
    return []


def _method_problems(r: Result, where: str) -> list[str]:
    """The method must be registered, and its setting the registry's for its config, not the result's word."""
    name = canonical_name(r.method.name, r.method.uses_language)
    if name not in METHODS:  # a board ranks what it can rerun: `verify` rebuilds the method from the registry
        return [f"{where}method.name: {r.method.name!r} is not a registered method (llit-bench methods lists them)"]
    try:
        expected, rule = method_class(name).rule_of_record(from_record(name, r.method.config), r.method.config or {})
    except LlitError as e:
        return [f"{where}method.config: {e}"]
    if setting_of(r.method) != expected:
        return [f"{where}method.setting: {setting_of(r.method)!r}, but the registry's {name} with this config is {expected!r}"]
    if r.method.setting_rule is not None and r.method.setting_rule != rule:  # older results record none
        return [f"{where}method.setting_rule: {r.method.setting_rule!r}, but the rule for this config is {rule!r}"]
    return []


def _matrix_problems(r: Result, proto: Protocol, tasks: list[str], where: str) -> list[str]:
    """The first thing wrong with the success matrix's shape, schedule or entries (at most one line:
    nothing after it can be checked)."""
    sm = r.success_matrix
    steps, counts = schedule_of(proto, tasks)
    if sm.steps != steps:
        return [
            f"{where}success_matrix.steps: not protocol {proto.id} v{proto.version}'s schedule ({len(steps)} evaluations to step {steps[-1]})"
        ]
    if any(len(row) != len(tasks) for row in sm.success) or len(sm.success) != len(sm.steps):
        return [f"{where}success_matrix: shape does not match {len(sm.steps)} evaluations × {len(tasks)} tasks"]
    if sm.episodes is not None and sm.episodes != counts:
        return [f"{where}success_matrix.episodes: not protocol {proto.id} v{proto.version}'s episode counts"]
    for e, row in enumerate(sm.success):
        for i, x in enumerate(row):
            n = counts[e][i]
            if n == 0:
                if x is not None:
                    return [f"{where}success_matrix.success[{e}][{i}]: {x!r}, but the protocol does not evaluate this task here (null)"]
                continue
            if not (isinstance(x, (int, float)) and math.isfinite(x) and 0 <= x <= 1 and abs(x * n - round(x * n)) < 1e-6):
                return [
                    f"{where}success_matrix.success[{e}][{i}]: {x!r} is not a success rate of {n} episode{'' if n == 1 else 's'} (a multiple of 1/{n} in [0, 1])"
                ]
    return []


def _metric_problems(r: Result, proto: Protocol, tasks: list[str], where: str) -> list[str]:
    """P, F, G and P's standard error as the success matrix gives them under the protocol."""
    sm = r.success_matrix
    metrics = compute_metrics(sm.success, sm.steps, proto.steps_per_task, proto.threshold, proto.consecutive)
    metrics["P_se"] = p_standard_error(sm.success[-1], schedule_of(proto, tasks)[1][-1])
    return [
        f"{where}metrics.{k}: {r.metrics[k]} but the success matrix gives {v:.6g} under protocol {proto.id}"
        for k, v in metrics.items()
        if k in r.metrics and abs(r.metrics[k] - v) > TOLERANCE
    ]


def _dataset_problems(r: Result, proto: Protocol, tasks: list[str], manifest_dir: str | Path, where: str) -> list[str]:
    """Each dataset must be the protocol's for its task, and its bytes the manifest's."""
    try:
        manifest = manifest_path(r.sequence.name, manifest_dir)
        hashes = {k: accepted_sha256(e) for k, e in manifest_entries(manifest).items()}
    except LlitError as e:
        return [f"{where}sequence.name: {e}"]
    if len(r.datasets) != len(tasks):
        return [f"{where}datasets: {len(r.datasets)} entries for {len(tasks)} tasks"]
    out = []
    for i, (d, task) in enumerate(zip(r.datasets, tasks)):
        expected = dataset_id(get_task(task), proto.quality)
        if d["task"] != task or d["id"] != expected:
            out.append(
                f"{where}datasets[{i}]: {d['id']} for {d['task']}, but task {i} is {task} and protocol {proto.id} trains on {expected}"
            )
        elif d["id"] not in hashes:
            out.append(f"{where}datasets[{i}].id: {d['id']} is not in {manifest}")
        elif d["sha256"] not in hashes[d["id"]]:
            reference = next(iter(hashes[d["id"]]))
            also = " and its BLAS variants" if len(hashes[d["id"]]) > 1 else ""
            out.append(f"{where}datasets[{i}].sha256: {d['sha256'][:12]}… differs from {manifest}'s {reference[:12]}…{also} ({d['id']})")
    return out


def _spec_differences(recorded: dict, proto: Protocol) -> dict[str, str]:
    """Rules of the recorded spec that differ from the protocol file's (a field the record lacks
    counts as the field's default; the description is not a rule)."""
    truth = json.loads(json.dumps(proto.to_dict()))
    out = {}
    for f in dataclasses.fields(Protocol):
        if f.name == "description":
            continue
        default = (
            f.default
            if f.default is not dataclasses.MISSING
            else f.default_factory()
            if f.default_factory is not dataclasses.MISSING
            else None
        )
        value = recorded.get(f.name, default)
        if value != truth[f.name]:
            out[f.name] = f"{value!r}, but protocol {proto.id} v{proto.version} says {truth[f.name]!r}"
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
        name = r["method"]["name"]
        for field, value in (("method.name", name), ("sequence.name", r["sequence"]["name"]), ("protocol.id", r["protocol"]["id"])):
            expected = sub[field.split(".")[0]]
            # a submission packed before a rename keeps the name its runs carry; one packed since, today's name
            if value != expected and not (field == "method.name" and canonical_name(name, r["method"].get("uses_language")) == expected):
                out.append(f"runs[{i}].{field}: {value!r}, but the submission is for {expected!r}")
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


def _backbone_problems(r: Result, where: str) -> list[str]:
    """A run that says it started from a shipped backbone must name its sequence's (the one pre-trained
    outside its tasks, `tasks.PRETRAINING_SETS`) and that backbone's pinned weights (`PINNED_SHA256`)."""
    from ..methods.backbones import PINNED_SHA256, SHIPPED
    from ..tasks import PRETRAINING_SETS

    pre = (r.method.config or {}).get("pretrained_on")
    if not isinstance(pre, dict) or pre.get("source") != "shipped":
        return []
    pinned = PINNED_SHA256.get(pre.get("name"))
    if pinned is None:
        return [f"{where}method.config.pretrained_on.name: {pre.get('name')!r} is not a shipped backbone ({', '.join(PINNED_SHA256)})"]
    own = SHIPPED.get(PRETRAINING_SETS.get(r.sequence.name, ""))
    if pre["name"] != own:  # the other draw's backbone was pre-trained on some of this draw's tasks
        return [f"{where}method.config.pretrained_on.name: {pre['name']!r} is not the backbone of {r.sequence.name} ({own!r})"]
    if pre.get("weights_sha256") != pinned:
        return [
            f"{where}method.config.pretrained_on.weights_sha256: {str(pre.get('weights_sha256'))[:16]}… is not the shipped "
            f"{pre['name']} backbone's pinned {pinned[:16]}… (llit_bench/methods/backbones.py)"
        ]
    return []


def _configuration(run: dict) -> dict:
    """What must be the same in every run of a submission: the method's settings and overrides, not
    what depends on the seed (the pre-trained backbone's cache key and weights depend on it)."""
    config = copy.deepcopy(run["method"].get("config", {}))
    if (
        isinstance(config.get("pretrained_on"), dict) and config["pretrained_on"].get("source") != "shipped"
    ):  # one shipped file serves every seed
        config["pretrained_on"].pop("key", None)
        config["pretrained_on"].pop("weights_sha256", None)
    # where a checkout kept the language cache is not a setting (results before `cache_location` hold
    # absolute paths, one per checkout): the texts, prompts and models are compared, not the path
    for task in ((config.get("language") or {}).get("tasks") or {}).values():
        for prov in (task.get("provenance") or {}).values() if isinstance(task, dict) else ():
            if isinstance(prov, dict) and isinstance(prov.get("cache"), str):
                prov["cache"] = prov["cache"].rpartition("llit_bench/")[2] if "llit_bench/" in prov["cache"] else prov["cache"]
    return {
        **{f"method.config.{k}": v for k, v in config.items()},
        "run_config.extra": run.get("run_config", {}).get("extra", {}),
        "protocol.version": run["protocol"].get("version"),
    }


def validate_file(path: Path, manifest_dir: str | Path = "datasets", min_seeds: int = MIN_SEEDS) -> list[str]:
    doc = read_json(path)
    if not isinstance(doc, dict):
        return ["(top level): not a JSON object"]
    return submission_problems(doc, manifest_dir, min_seeds) if "runs" in doc else result_problems(doc, manifest_dir)
