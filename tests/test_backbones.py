"""Shipped backbones: written with their record, loaded only when the weights and the run match it."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
import torch

from llit_bench.cli import main
from llit_bench.data import StateNormalizer, load_task_data
from llit_bench.data.windows import SequenceDims
from llit_bench.errors import LlitError
from llit_bench.methods import build_method
from llit_bench.methods.backbones import SERVES, SHIPPED, check_shipped, has_shipped, load_backbone, shipped_path, write_backbone
from llit_bench.methods.context import RunContext
from llit_bench.methods.l2m import L2MConfig
from llit_bench.methods.pretrain import norm_sha256, train_backbone
from llit_bench.methods.train_config import TrainConfig
from llit_bench.models.dt import DTConfig
from llit_bench.protocol.spec import load_protocol
from llit_bench.provenance import state_sha256
from llit_bench.tasks import get_sequence, get_task

from .conftest import REPO


@pytest.fixture
def smoke(smoke_datasets, monkeypatch):
    root, _ = smoke_datasets
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    datas = [load_task_data(get_task(t), f"llit/metaworld/{t.split('/')[1]}/expert-v0") for t in get_sequence("smoke")]
    dims = SequenceDims(obs_dim=39, act_dim=4, max_timestep=200)
    norm = StateNormalizer.fit(datas[0].observations, 39)

    def ctx(n_layer=1):
        model = DTConfig(39, 4, n_layer=n_layer, max_timestep=200)
        return RunContext(TrainConfig(batch_size=8, amp="off"), model, dims, norm, seed=0, sequence="smoke", n_tasks=2)

    return datas, ctx


def _trained_state(ctx):
    m = build_method("finetune", {}, ctx)
    with torch.no_grad():
        for p in m.model.parameters():
            p.add_(0.01 * torch.randn_like(p))  # not the initialisation: loading must change the weights
    return m.model.state_dict()


def test_a_written_backbone_loads_frozen_and_is_recorded(smoke, tmp_path):
    datas, ctx = smoke
    state = _trained_state(ctx())
    record = write_backbone(tmp_path / "b.pt", state, ctx(), "smoke", datas, 7, seconds=1.0, command="test")
    assert json.loads((tmp_path / "b.json").read_text()) == record
    assert record["parameters"] == sum(v.numel() for v in state.values())
    assert record["inputs"]["pretrained_on"]["datasets"] == {d.dataset_id: d.sha256 for d in datas}
    m = build_method("l2m", {"pool_size": 4, "backbone_file": str(tmp_path / "b.pt")}, ctx())
    assert m.cfg.backbone == "shipped"
    m.begin_sequence(datas)
    assert all(torch.equal(m.model.state_dict()[k], v) for k, v in state.items())
    assert not any(p.requires_grad for p in m.model.parameters())
    assert m.pretrained_on["source"] == "file" and m.pretrained_on["weights_sha256"] == state_sha256(state)
    assert m.pretrained_on["steps"] == 7
    m.begin_task(0, datas[0], 3)  # only the pool trains on the first task too
    assert {id(p) for p in m.trainable_parameters()} == {id(p) for p in m.pool.parameters()}


def test_tampered_missing_or_foreign_backbones_are_refused(smoke, tmp_path):
    datas, ctx = smoke
    state = _trained_state(ctx())
    write_backbone(tmp_path / "b.pt", state, ctx(), "smoke", datas, 7, seconds=1.0, command="test")
    with pytest.raises(LlitError, match="pre-trained for another model than this run's .*n_layer: 1 there, 2 here"):
        load_backbone(tmp_path / "b.pt", ctx(n_layer=2))
    other = dict(state)
    k = next(iter(other))
    other[k] = other[k] + 1e-3
    torch.save(other, tmp_path / "b.pt")
    with pytest.raises(LlitError, match="weights do not match the sha256 in b.json"):
        load_backbone(tmp_path / "b.pt", ctx())
    (tmp_path / "b.pt").write_bytes(b"not a torch file")
    with pytest.raises(LlitError, match="unreadable"):
        load_backbone(tmp_path / "b.pt", ctx())
    (tmp_path / "b.json").unlink()
    with pytest.raises(LlitError, match="record b.json missing; build it with `llit-bench backbone build b`"):
        load_backbone(tmp_path / "b.pt", ctx())


def test_backbone_resolution():
    assert L2MConfig().resolve("cw10").backbone == "shipped"  # mt40 has a shipped backbone
    assert L2MConfig().resolve("smoke").backbone == "first-task"
    assert L2MConfig(backbone_file="x.pt").resolve("single-hammer-v3").backbone == "shipped"
    with pytest.raises(LlitError, match="declares no pre-training set"):
        L2MConfig(backbone="shipped").resolve("smoke")
    with pytest.raises(LlitError, match="no shipped backbone for pre-training set 'smoke'"):
        L2MConfig(backbone="shipped", pretrain_sequence="smoke").resolve("smoke")


@pytest.mark.parametrize("pre", sorted(SERVES))
def test_each_shipped_backbone_matches_its_record_the_manifests_and_a_run_it_serves(pre):
    """Against the sources of truth: the tensors against the record, the datasets against
    datasets/<set>.json, the model and statistics against what a run of the sequence it serves builds
    (as `runner.run.prepare` does), and none of that sequence's tasks among its pre-training data."""
    if not has_shipped(pre):
        pytest.skip(f"no shipped {pre} backbone in this checkout")
    lines = check_shipped(SHIPPED[pre])
    assert "matches the file" in lines[1]
    record = json.loads(shipped_path(SHIPPED[pre]).with_suffix(".json").read_text())
    sequence, protocol = SERVES[pre]
    proto = load_protocol(protocol, sequence)
    cards = [get_task(t) for t in get_sequence(sequence)]
    dims = SequenceDims.of(cards)
    # committed statistics files serve every domain of these protocols: the normaliser reads no dataset
    norm = StateNormalizer.for_sequence([SimpleNamespace(card=c) for c in cards], dims.obs_dim, proto.state_statistics)
    model = DTConfig(state_dim=dims.obs_dim, act_dim=dims.act_dim, context=proto.context, max_timestep=dims.max_timestep)
    ctx = RunContext(TrainConfig(batch_size=proto.batch_size), model, dims, norm, seed=0, sequence=sequence, n_tasks=len(cards))
    state, loaded = load_backbone(shipped_path(SHIPPED[pre]), ctx)
    assert loaded == record and record["inputs"]["norm"] == norm_sha256(ctx)
    assert record["inputs"]["pretrained_on"]["sequence"] == pre and record["steps"] == record["inputs"]["pretrained_on"]["steps"]
    served = set(get_sequence(sequence))  # "metaworld/hammer-v3"; a dataset is "llit/metaworld/hammer-v3/expert-v0"
    pretrained = {"/".join(d.split("/")[1:3]) for d in record["inputs"]["pretrained_on"]["datasets"]}
    assert pretrained and not pretrained & served


def test_a_snapshot_on_the_way_equals_a_shorter_pre_training(smoke):
    """The sizing benchmark's snapshots are the backbones `pretrain_steps=n` trains: same weights."""
    datas, ctx = smoke
    snaps = {}
    train_backbone(ctx(), datas, 6, snapshot=lambda step, state: snaps.__setitem__(step, state), snapshot_every=3)
    short = train_backbone(ctx(), datas, 3)
    assert sorted(snaps) == [3, 6]
    assert state_sha256(snaps[3]) == state_sha256(short) != state_sha256(snaps[6])


@pytest.mark.skipif(not has_shipped("mt40"), reason="no shipped mt40 backbone in this checkout")
def test_backbone_check_command_reports_the_shipped_record(capsys):
    assert main(["backbone", "check", "mt40"]) == 0
    out = capsys.readouterr().out
    assert "steps on mt40 (40 datasets, all as in datasets/mt40.json: 40 reference bytes)" in out and "matches the file" in out
    assert main(["backbone", "check", "nope"]) == 2
    assert f"no shipped backbone 'nope' (shipped: {', '.join(sorted(SHIPPED.values()))})" in capsys.readouterr().err


def test_a_portable_build_checks_against_its_datasets_kernel_variant(smoke, smoke_datasets, tmp_path, monkeypatch):
    """A backbone pre-trained on the Haswell-kernel bytes (portable numerics) matches the manifest
    through the entries' `sha256_by_blas`; bytes the manifest does not accept at all are refused."""
    from llit_bench.methods import backbones

    datas, ctx = smoke
    monkeypatch.setattr(backbones, "SHIPPED_DIR", tmp_path)
    write_backbone(tmp_path / "smoke-bb.pt", _trained_state(ctx()), ctx(), "smoke", datas, 7, seconds=1.0, command="test")
    manifests = tmp_path / "manifests"
    manifests.mkdir()
    doc = json.loads(smoke_datasets[1].read_text())  # the manifest of the datasets it was trained on
    for e in doc["datasets"]:  # as if these bytes were a kernel's variant of other reference bytes
        e["sha256_by_blas"], e["sha256"] = {"Haswell": e["sha256"]}, "f" * 64
    (manifests / "smoke.json").write_text(json.dumps(doc))
    lines = check_shipped("smoke-bb", manifests)
    assert f"all as in {manifests / 'smoke.json'}: {len(doc['datasets'])} Haswell-kernel bytes)" in lines[0]
    for e in doc["datasets"]:
        e["sha256_by_blas"] = {"Haswell": "e" * 64}
    (manifests / "smoke.json").write_text(json.dumps(doc))
    with pytest.raises(LlitError, match="pre-trained on datasets that differ from"):
        check_shipped("smoke-bb", manifests)


def test_build_pre_trains_again_and_says_whether_the_weights_match(smoke_datasets, tmp_path, monkeypatch, capsys):
    """`llit-bench backbone build` end to end on smoke (standing in for mt40): the first build has
    nothing to compare with, a second equals it bit for bit, and a record with other weights fails."""
    import llit_bench.backbone_build as build
    import llit_bench.methods.backbones as files

    root, manifest = smoke_datasets
    monkeypatch.setattr(files, "SHIPPED_DIR", tmp_path)  # where shipped_path looks
    monkeypatch.setattr(build, "SHIPPED", {"smoke": "smoke-bb"})
    monkeypatch.setattr(build, "SERVES", {"smoke": ("smoke", "lite")})
    args = ["backbone", "build", "smoke-bb", "--root", str(root), "--manifest-dir", str(manifest.parent), "--no-progress"]
    assert main([*args, "--steps", "3", "--out", str(tmp_path)]) == 0
    assert "3 steps in" in capsys.readouterr().out  # nothing shipped yet: no verdict
    record = json.loads((tmp_path / "smoke-bb.json").read_text())
    assert record["steps"] == 3 and record["command"] == "llit-bench backbone build smoke-bb"
    assert main(args) == 0  # steps from the record; built in a temporary folder
    assert "equal to the shipped weights; not kept" in capsys.readouterr().out
    (tmp_path / "smoke-bb.json").write_text(json.dumps(record | {"weights_sha256": "0" * 64}))
    assert main(args) == 1
    assert "DIFFERENT from the shipped weights (0000000000000000…)" in capsys.readouterr().out


def test_a_shipped_backbone_must_match_the_sha256_pinned_in_the_package(smoke, tmp_path, monkeypatch):
    """Editing the weights and their record together passes the record's check, not the pinned one."""
    from llit_bench.methods import backbones

    datas, ctx = smoke
    monkeypatch.setattr(backbones, "SHIPPED_DIR", tmp_path)
    write_backbone(tmp_path / "mt40.pt", _trained_state(ctx()), ctx(), "smoke", datas, 7, seconds=1.0, command="test")
    with pytest.raises(LlitError, match="do not match the sha256 pinned in llit_bench/methods/backbones.py"):
        load_backbone(tmp_path / "mt40.pt", ctx())
    monkeypatch.setitem(backbones.PINNED_SHA256, "mt40", json.loads((tmp_path / "mt40.json").read_text())["weights_sha256"])
    load_backbone(tmp_path / "mt40.pt", ctx())  # the same files, pinned: accepted


def test_validate_refuses_a_shipped_backbone_other_than_the_pinned_one():
    from llit_bench.leaderboard.validate import result_problems

    sub = json.loads((REPO / "leaderboards/archive/lite-v4/submissions/llit-descriptor-cw10-lite.json").read_text())
    run = sub["runs"][0]
    assert run["method"]["config"]["pretrained_on"]["source"] == "shipped"
    assert not [p for p in result_problems(run) if "pretrained_on" in p]
    run["method"]["config"]["pretrained_on"]["weights_sha256"] = "ab" * 32
    (problem,) = [p for p in result_problems(run) if "pretrained_on" in p]
    assert "is not the shipped mt40 backbone's pinned 573fc65726b7bd18" in problem


def test_validate_refuses_another_sequences_shipped_backbone(monkeypatch):
    """Pinned weights are not enough: a cw10 run must have started from mt40's (another set's, such as
    a cross-domain draw's, saw other tasks)."""
    from llit_bench.leaderboard.validate import result_problems
    from llit_bench.methods import backbones

    monkeypatch.setitem(backbones.PINNED_SHA256, "other-bb", "cd" * 32)
    run = json.loads((REPO / "leaderboards/archive/lite-v4/submissions/llit-descriptor-cw10-lite.json").read_text())["runs"][0]
    run["method"]["config"]["pretrained_on"] |= {"name": "other-bb", "weights_sha256": "cd" * 32}
    (problem,) = [p for p in result_problems(run) if "pretrained_on" in p]
    assert problem.endswith("pretrained_on.name: 'other-bb' is not the backbone of cw10 ('mt40')")


def _cw10_ctx(seed: int = 0) -> RunContext:
    proto = load_protocol("lite", "cw10")
    cards = [get_task(t) for t in get_sequence("cw10")]
    dims = SequenceDims.of(cards)
    norm = StateNormalizer.for_sequence([SimpleNamespace(card=c) for c in cards], dims.obs_dim, proto.state_statistics)
    model = DTConfig(state_dim=dims.obs_dim, act_dim=dims.act_dim, context=proto.context, max_timestep=dims.max_timestep)
    return RunContext(TrainConfig(batch_size=proto.batch_size), model, dims, norm, seed=seed, sequence="cw10", n_tasks=10)


WHOLE_DT = ["finetune", "l2", "ewc", "mas", "agem", "er", "er-clone", "vcl", "packnet", "hat", "multitask", "cotasp"]


def test_init_resolves_to_the_shipped_backbone_only_where_the_sequence_has_one():
    from llit_bench.methods import method_config
    from llit_bench.methods.config import WholeDTConfig

    assert all(isinstance(method_config(m, {}), WholeDTConfig) for m in WHOLE_DT)
    assert not isinstance(method_config("l2m", {}), WholeDTConfig)  # the pool methods say `backbone`
    assert method_config("er", {}).resolve("cw10").init == "shipped"
    assert method_config("er", {}).resolve("smoke").init == "scratch"
    assert method_config("er", {"init": "scratch"}).resolve("cw10").init == "scratch"
    with pytest.raises(LlitError, match="init=shipped: sequence 'smoke' has no shipped backbone .*pass --set init=scratch"):
        method_config("finetune", {"init": "shipped"}).resolve("smoke")


@pytest.mark.skipif(not has_shipped("mt40"), reason="no shipped mt40 backbone in this checkout")
@pytest.mark.parametrize("name", WHOLE_DT)
def test_init_shipped_starts_every_whole_dt_method_from_the_backbone_and_trains_all_of_it(name):
    """shipped: the backbone's every weight in the DT (VCL's means, PackNet's matrices, multitask's
    DT beside its task embedding), recorded with its pinned sha256, every weight trainable;
    scratch: the seed's initialisation, which shipped draws too, so the streams after it agree."""
    state, _ = load_backbone(shipped_path("mt40"), _cw10_ctx())
    m = build_method(name, {}, _cw10_ctx())
    after_shipped = torch.get_rng_state()
    assert m.cfg.init == "shipped" and m.config()["pretrained_on"]["weights_sha256"] == state_sha256(state)
    here = m.model.state_dict()
    assert all(torch.equal(here[k], v) for k, v in state.items())
    assert all(p.requires_grad for k, p in m.model.named_parameters() if k in state)
    scratch = build_method(name, {"init": "scratch"}, _cw10_ctx())
    assert torch.equal(torch.get_rng_state(), after_shipped)
    assert "pretrained_on" not in scratch.config() and scratch.cfg.to_dict()["init"] == "scratch"
    assert not torch.equal(scratch.model.state_dict()["predict_action.weight"], state["predict_action.weight"])
