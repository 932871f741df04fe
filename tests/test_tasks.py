import json

import gymnasium as gym
import metaworld
import pytest

from llit_bench.errors import LlitError
from llit_bench.tasks import SEQUENCES, TASKS, TaskCard, domain_available, get_sequence, get_task, list_tasks, mixed_sequence
from llit_bench.tasks.metaworld_cards import CW10


def _dims(card: TaskCard) -> tuple[int, int]:
    """Observation dims and action dims (or number of discrete actions) of the real env."""
    if card.domain == "metaworld":  # the raw class is enough for the shapes and 5x cheaper than MT1
        env = metaworld.ALL_V3_ENVIRONMENTS[card.expert_kwargs["task_name"]]()
    else:
        env = gym.make(card.env_id)
    obs, act = env.observation_space, env.action_space
    env.close()
    return obs.shape[0], (act.n if isinstance(act, gym.spaces.Discrete) else act.shape[0])


def test_registry_covers_mt50_classic_and_mujoco():
    assert len(list_tasks("metaworld")) == 50
    assert {"classic/CartPole-v1", "classic/Acrobot-v1", "classic/MountainCarContinuous-v0", "classic/Pendulum-v1"} <= set(TASKS)
    assert {"mujoco/InvertedPendulum-v5", "mujoco/InvertedDoublePendulum-v5", "mujoco/Reacher-v5", "box2d/LunarLander-v3"} <= set(TASKS)


@pytest.mark.parametrize("task_id", sorted(TASKS))
def test_one_description_per_dimension_at_both_levels(task_id):
    card = TASKS[task_id]
    if not domain_available(card.domain):
        pytest.skip(f"{card.domain} not installed")
    n_obs, n_act = _dims(card)
    for level in ("space", "task"):
        des_o, des_a = card.descriptions(level)
        assert len(des_o) == n_obs, (level, len(des_o), n_obs)
        assert len(des_a) == n_act, (level, len(des_a), n_act)
        assert all(isinstance(d, str) and d.strip() for d in des_o + des_a)


def test_task_level_names_the_task_objects():
    hammer = get_task("metaworld/hammer-v3")
    assert "hammer" in hammer.obs_descriptions["task"][4] and "nail" in hammer.obs_descriptions["task"][11]
    assert "object 1" in hammer.obs_descriptions["space"][4]
    push = get_task("metaworld/push-v3")
    assert push.obs_descriptions["task"][11].startswith("unused")  # one-object task: second slot is padding
    assert push.obs_descriptions["task"][36:39] != push.obs_descriptions["space"][36:39]
    # the space level is the same for every Meta-World task: it describes the space, not the task
    assert len({get_task(f"metaworld/{n}-v3").obs_descriptions["space"] for n in CW10}) == 1


def test_card_round_trips_through_json():
    for card in TASKS.values():
        assert TaskCard.from_dict(json.loads(json.dumps(card.to_dict()))) == card


def test_unknown_task_names_the_fix():
    with pytest.raises(LlitError, match="unknown task 'hamer'.*llit-bench tasks"):
        get_task("hamer")
    with pytest.raises(LlitError, match="did you mean metaworld/hammer-v3"):
        get_task("hammer")
    assert get_task("hammer-v3").id == "metaworld/hammer-v3"


def test_sequences():
    assert [t.split("/")[1] for t in SEQUENCES["cw10"]] == [f"{n}-v3" for n in CW10]
    assert SEQUENCES["cw20"] == SEQUENCES["cw10"] * 2
    assert not set(SEQUENCES["mt40"]) & set(SEQUENCES["cw10"]) and len(SEQUENCES["mt40"]) == 40
    with pytest.raises(LlitError, match="valid: cw10, cw20, smoke"):
        get_sequence("cw11")


def test_mixed_sequences_are_deterministic_and_spread_over_domains():
    a, b = get_sequence("mixed-8-s3"), get_sequence("mixed-8-s3")
    assert a == b and len(a) == len(set(a)) == 8
    assert mixed_sequence(8, 4) != a
    domains = [get_task(t).domain for t in a]
    assert {"metaworld", "classic", "mujoco"} <= set(domains)
    # 8 slots round-robin over (metaworld, classic, box2d, mujoco); box2d has one task, its second slot moves on
    assert [domains.count(d) for d in ("metaworld", "classic", "box2d", "mujoco")] == [3, 2, 1, 2]
    with pytest.raises(LlitError, match="n must be between 1 and"):
        mixed_sequence(500, 0)
