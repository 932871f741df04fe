"""The cross-domain board's parts (issue 42): per-space state statistics, the lite-xd protocol, and
the mixed-8 draws' pre-training set, checked against the committed files they come from."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from llit_bench.data.windows import SequenceDims, StateNormalizer, read_state_statistics
from llit_bench.errors import LlitError
from llit_bench.methods.l2m import L2MConfig
from llit_bench.methods.pretrain import norm_sha256
from llit_bench.protocol import load_protocol
from llit_bench.store import accepted_sha256, manifest_entries, manifest_path
from llit_bench.tasks import PRETRAINING_SETS, XD_DRAWS, get_sequence, get_task, list_tasks

SPACED = {"classic": "classic-spaces", "box2d": "box2d-spaces", "mujoco": "mujoco-spaces"}


def _fake_datas(sequence: str, seed: int = 0) -> list:
    """What StateNormalizer reads of a task's data: its card, observations and id (random states)."""
    rng = np.random.default_rng(seed)
    out = []
    for t in get_sequence(sequence):
        card = get_task(t)
        size = len(card.obs_descriptions["space"])
        out.append(SimpleNamespace(card=card, observations=rng.normal(size=(50, size)).astype(np.float32) * (1 + size), dataset_id=t))
    return out


def _norm(sequence: str, protocol: str) -> StateNormalizer:
    proto = load_protocol(protocol, sequence)
    dims = SequenceDims.of([get_task(t) for t in get_sequence(sequence)])
    return StateNormalizer.for_sequence(_fake_datas(sequence), dims.obs_dim, proto.state_statistics)


@pytest.mark.parametrize("domain", sorted(SPACED))
def test_every_registered_space_has_its_own_tasks_statistics(domain):
    """Each *-spaces file holds one set per registered task of its domain, fitted on a dataset the
    reference manifest accepts for that task."""
    table = read_state_statistics(SPACED[domain], domain)
    manifest = manifest_entries(manifest_path("mujoco" if domain == "mujoco" else "classic"))
    sizes = {len(get_task(t).obs_descriptions["space"]): t for t in list_tasks(domain)}
    assert {int(k): v["task"] for k, v in table["by_space"].items()} == sizes
    for s in table["by_space"].values():
        assert len(s["mean"]) == len(s["std"]) == len(get_task(s["task"]).obs_descriptions["space"])
        assert min(s["std"]) > 0
        assert s["dataset"]["sha256"] in accepted_sha256(manifest[s["dataset"]["id"]])


def test_each_space_is_normalised_by_its_own_set_and_an_unknown_space_is_an_error():
    norm = _norm("mixed-8-s0", "lite-xd")
    pendulum = read_state_statistics("classic-spaces", "classic")["by_space"]["3"]
    obs = np.array([[0.5, -0.5, 2.0]], dtype=np.float32)
    want = (obs - np.float32(pendulum["mean"])) / np.float32(pendulum["std"])
    np.testing.assert_array_equal(norm(obs, "classic"), want)
    mt40 = read_state_statistics("metaworld-mt40", "metaworld")
    mw = np.ones((1, 39), dtype=np.float32)
    np.testing.assert_array_equal(norm(mw, "metaworld"), (mw - np.float32(mt40["mean"])) / np.float32(mt40["std"]))
    assert not norm.mean.any() and (norm.std == 1).all()  # no default set: no draw's first task decides it
    with pytest.raises(LlitError, match=r"state_stats/classic-spaces.json has no set for a 5-dim classic space; fit it again"):
        norm(np.zeros((1, 5), dtype=np.float32), "classic")
    assert "classic: state_stats/classic-spaces.json (one set per observation space" in norm.describe()


def test_under_lite_xd_every_draw_sees_the_same_statistics_and_dims():
    """A task is normalised alike in every draw under lite-xd (and what a backbone is checked
    against, `backbones.CHECKED`, is the same); under lite the draw's first task of a domain decides."""
    xd = [_norm(s, "lite-xd") for s in XD_DRAWS]
    assert norm_sha256(SimpleNamespace(norm=xd[0])) == norm_sha256(SimpleNamespace(norm=xd[1]))
    assert len({SequenceDims.of([get_task(t) for t in get_sequence(s)]) for s in XD_DRAWS}) == 1
    lite = [_norm(s, "lite") for s in XD_DRAWS]
    assert norm_sha256(SimpleNamespace(norm=lite[0])) != norm_sha256(SimpleNamespace(norm=lite[1]))


def test_cw10_statistics_are_unchanged_by_the_per_space_rule():
    """lite names no per-space file: one set per domain and the first task's domain as the default,
    as before (the shipped mt40 backbone's recorded statistics hash still matches)."""
    from llit_bench.methods.backbones import shipped_path

    norm = _norm("cw10", "lite")
    assert list(norm.by_domain) == ["metaworld"] and np.array_equal(norm.mean, norm.by_domain["metaworld"][0])
    record = json.loads(shipped_path("mt40").with_suffix(".json").read_text())
    assert norm_sha256(SimpleNamespace(norm=norm)) == record["inputs"]["norm"]


def test_lite_xd_is_lite_but_for_its_statistics_and_sequences():
    lite, xd = load_protocol("lite").to_dict(), load_protocol("lite-xd", "mixed-8-s2").to_dict()
    differ = {k for k in lite if lite[k] != xd[k]}
    assert differ == {"id", "version", "description", "sequences", "state_statistics"}
    assert xd["state_statistics"] == {"metaworld": "metaworld-mt40", **SPACED}
    with pytest.raises(LlitError, match="protocol 'lite-xd' is not defined for sequence 'cw10'"):
        load_protocol("lite-xd", "cw10")


@pytest.mark.parametrize("sequence", sorted(PRETRAINING_SETS))
def test_a_pre_training_set_holds_no_task_of_the_sequence_it_serves(sequence):
    assert not set(get_sequence(PRETRAINING_SETS[sequence])) & set(get_sequence(sequence))


def test_the_draws_differ_in_every_domain_but_box2d():
    """Which tasks each draw holds (docs/data.md): the classic tasks of one are the other's held-out ones."""
    held = {d: {t for t in get_sequence(d) if get_task(t).domain != "metaworld"} for d in XD_DRAWS}
    assert held["mixed-8-s0"] & held["mixed-8-s2"] == {"box2d/LunarLander-v3", "mujoco/InvertedDoublePendulum-v5"}
    assert {get_task(t).domain for d in XD_DRAWS for t in get_sequence(d)} == {"metaworld", "classic", "box2d", "mujoco"}


@pytest.mark.parametrize("draw", XD_DRAWS)
def test_a_draws_pre_training_set_is_mt40_and_its_held_out_tasks_and_its_manifest_the_references(draw):
    pre = PRETRAINING_SETS[draw]
    others = [t for d in ("classic", "mujoco") for t in list_tasks(d) if t not in get_sequence(draw)]
    assert sorted(get_sequence(pre)) == sorted(get_sequence("mt40") + tuple(others))  # LunarLander is in every draw
    source = {
        **manifest_entries(manifest_path("mt40")),
        **manifest_entries(manifest_path("cw10")),
        **manifest_entries(manifest_path("classic")),
        **manifest_entries(manifest_path("mujoco")),
    }
    for name in (pre, draw):
        entries = manifest_entries(manifest_path(name))
        assert sorted(e["task"] for e in entries.values()) == sorted(get_sequence(name))
        assert all(entries[k] == source[k] for k in entries)
    # its backbone is shipped: l2m starts from it, pre-trained on this set
    cfg = L2MConfig().resolve(draw)
    assert (cfg.backbone, cfg.pretrain_sequence) == ("shipped", pre)
