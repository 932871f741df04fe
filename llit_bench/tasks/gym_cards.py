"""Task cards for classic control, Box2D and MuJoCo tasks that have analytic experts.

Observation and action descriptions follow the tables in each gymnasium environment's docstring
(`gymnasium/envs/classic_control/*.py`, `box2d/lunar_lander.py`, `mujoco/*_v5.py`). Gymnasium
ships no experts for these tasks; llit-bench's controllers are in `llit_bench/experts/`, and each
is checked against the threshold below in `tests/test_experts.py`.
"""

from __future__ import annotations

from .card import SuccessRule, TaskCard

GYM_REQUIREMENTS = ("gymnasium>=1.1,<2",)
MUJOCO_REQUIREMENTS = ("gymnasium>=1.1,<2", "mujoco==3.3.0")
BOX2D_REQUIREMENTS = ("gymnasium[box2d]>=1.1,<2",)


def _card(
    domain,
    env_id,
    horizon,
    threshold,
    scale,
    expert,
    obs,
    act,
    summary,
    *,
    gym_threshold=None,
    discrete=False,
    reqs=GYM_REQUIREMENTS,
    notes="",
):
    return TaskCard(
        id=f"{domain}/{env_id}",
        domain=domain,
        env_id=env_id,
        horizon=horizon,
        success=SuccessRule(kind="return", threshold=threshold),
        reward_scale=scale,
        expert=expert,
        obs_descriptions={"space": tuple(o[0] for o in obs), "task": tuple(o[1] for o in obs)},
        action_descriptions={"space": tuple(a[0] for a in act), "task": tuple(a[1] for a in act)},
        summary=summary,
        reward_threshold=gym_threshold,
        discrete_actions=discrete,
        requirements=reqs,
        notes=notes,
    )


GYM_CARDS: tuple[TaskCard, ...] = (
    _card(
        "classic",
        "CartPole-v1",
        500,
        475.0,
        500.0,
        "llit_bench.experts.classic:CartPoleExpert",
        [
            ("position of body 1 along x", "cart position on the track (m; the episode ends beyond +-2.4)"),
            ("velocity of body 1 along x", "cart velocity"),
            ("angle of joint 1", "pole angle from upright (rad; the episode ends beyond +-0.21)"),
            ("angular velocity of joint 1", "pole angular velocity"),
        ],
        [
            ("apply a force along -x to body 1", "push the cart to the left"),
            ("apply a force along +x to body 1", "push the cart to the right"),
        ],
        "Balance a pole on a cart by pushing the cart left or right; +1 reward per step upright.",
        gym_threshold=475.0,
        discrete=True,
    ),
    _card(
        "classic",
        "Acrobot-v1",
        500,
        -100.0,
        100.0,
        "llit_bench.experts.classic:AcrobotExpert",
        [
            ("cosine of the angle of joint 1", "cosine of the first link's angle from hanging down"),
            ("sine of the angle of joint 1", "sine of the first link's angle from hanging down"),
            ("cosine of the angle of joint 2", "cosine of the second link's angle relative to the first"),
            ("sine of the angle of joint 2", "sine of the second link's angle relative to the first"),
            ("angular velocity of joint 1", "angular velocity of the first link"),
            ("angular velocity of joint 2", "angular velocity of the second link relative to the first"),
        ],
        [
            ("apply torque -1 to joint 2", "torque -1 on the joint between the two links"),
            ("apply torque 0 to joint 2", "no torque"),
            ("apply torque +1 to joint 2", "torque +1 on the joint between the two links"),
        ],
        "Swing the tip of a two-link chain above a line by torquing the middle joint; -1 reward per step.",
        gym_threshold=-100.0,
        discrete=True,
    ),
    _card(
        "classic",
        "MountainCarContinuous-v0",
        999,
        90.0,
        100.0,
        "llit_bench.experts.classic:MountainCarContinuousExpert",
        [("position of body 1 along x", "car position along the valley (goal at 0.45)"), ("velocity of body 1 along x", "car velocity")],
        [("force on body 1 along x, in [-1, 1]", "engine force pushing the car left (-1) or right (+1)")],
        "Drive an underpowered car up a hill by building momentum; +100 at the goal minus 0.1 x force^2 per step.",
        gym_threshold=90.0,
    ),
    _card(
        "classic",
        "Pendulum-v1",
        200,
        -400.0,
        400.0,
        "llit_bench.experts.classic:PendulumExpert",
        [
            ("cosine of the angle of joint 1", "cosine of the pendulum angle (1 when upright)"),
            ("sine of the angle of joint 1", "sine of the pendulum angle"),
            ("angular velocity of joint 1", "pendulum angular velocity"),
        ],
        [("torque on joint 1, in [-2, 2]", "torque applied at the pendulum's pivot")],
        "Swing a pendulum up and hold it upright; reward is minus angle^2, velocity and torque costs.",
        notes="gymnasium gives no reward_threshold; success is a return >= -400 (an upright swing-up "
        "from the bottom scores about -350, a good controller about -150 on average).",
    ),
    _card(
        "box2d",
        "LunarLander-v3",
        1000,
        200.0,
        250.0,
        "llit_bench.experts.classic:LunarLanderExpert",
        [
            ("position of body 1 along x", "lander horizontal position relative to the landing pad"),
            ("position of body 1 along y", "lander height above the landing pad"),
            ("velocity of body 1 along x", "lander horizontal velocity"),
            ("velocity of body 1 along y", "lander vertical velocity"),
            ("angle of body 1", "lander tilt angle"),
            ("angular velocity of body 1", "lander angular velocity"),
            ("contact flag of body 2", "1 if the left leg touches the ground"),
            ("contact flag of body 3", "1 if the right leg touches the ground"),
        ],
        [
            ("action 0: no force", "do nothing"),
            ("action 1: force on body 1 from the left", "fire the left orientation engine"),
            ("action 2: force on body 1 from below", "fire the main engine"),
            ("action 3: force on body 1 from the right", "fire the right orientation engine"),
        ],
        "Land a lander on the pad between the flags; +100 to +140 for landing, -100 for crashing, fuel costs.",
        gym_threshold=200.0,
        discrete=True,
        reqs=BOX2D_REQUIREMENTS,
        notes="expert is gymnasium's own `heuristic`; it crashes in a minority of episodes.",
    ),
    _card(
        "mujoco",
        "InvertedPendulum-v5",
        1000,
        950.0,
        1000.0,
        "llit_bench.experts.mujoco:InvertedPendulumLQR",
        [
            ("position of joint 1 (slider)", "cart position on the rail"),
            ("angle of joint 2 (hinge)", "pole angle from upright (rad; the episode ends beyond +-0.2)"),
            ("velocity of joint 1", "cart velocity"),
            ("angular velocity of joint 2", "pole angular velocity"),
        ],
        [("force on joint 1, in [-3, 3]", "force pushing the cart along the rail")],
        "Keep a pole upright on a cart (MuJoCo); +1 reward per step upright.",
        gym_threshold=950.0,
        reqs=MUJOCO_REQUIREMENTS,
    ),
    _card(
        "mujoco",
        "InvertedDoublePendulum-v5",
        1000,
        9100.0,
        10000.0,
        "llit_bench.experts.mujoco:InvertedDoublePendulumLQR",
        [
            ("position of joint 1 (slider)", "cart position on the rail"),
            ("sine of the angle of joint 2", "sine of the first pole's angle from upright"),
            ("sine of the angle of joint 3", "sine of the second pole's angle relative to the first"),
            ("cosine of the angle of joint 2", "cosine of the first pole's angle from upright"),
            ("cosine of the angle of joint 3", "cosine of the second pole's angle relative to the first"),
            ("velocity of joint 1", "cart velocity"),
            ("angular velocity of joint 2", "first pole angular velocity"),
            ("angular velocity of joint 3", "second pole angular velocity"),
            ("constraint force on joint 1", "constraint force on the cart"),
        ],
        [("force on joint 1, in [-1, 1]", "force pushing the cart along the rail")],
        "Keep two stacked poles upright on a cart (MuJoCo); about +9.3 reward per step while the tip is high.",
        gym_threshold=9100.0,
        reqs=MUJOCO_REQUIREMENTS,
    ),
    _card(
        "mujoco",
        "Reacher-v5",
        50,
        -5.0,
        10.0,
        "llit_bench.experts.mujoco:ReacherIK",
        [
            ("cosine of the angle of joint 1", "cosine of the first arm joint angle"),
            ("cosine of the angle of joint 2", "cosine of the second arm joint angle"),
            ("sine of the angle of joint 1", "sine of the first arm joint angle"),
            ("sine of the angle of joint 2", "sine of the second arm joint angle"),
            ("position of body 1 along x", "target x position"),
            ("position of body 1 along y", "target y position"),
            ("angular velocity of joint 1", "angular velocity of the first arm joint"),
            ("angular velocity of joint 2", "angular velocity of the second arm joint"),
            ("x offset between body 2 and body 1", "x distance from the target to the fingertip"),
            ("y offset between body 2 and body 1", "y distance from the target to the fingertip"),
        ],
        [
            ("torque on joint 1, in [-1, 1]", "torque at the shoulder joint of the arm"),
            ("torque on joint 2, in [-1, 1]", "torque at the elbow joint of the arm"),
        ],
        "Move a two-joint arm's fingertip to a random target; reward is minus distance minus torque^2.",
        gym_threshold=-3.75,
        reqs=MUJOCO_REQUIREMENTS,
        notes="gymnasium's -3.75 is a mean over episodes; no policy reaches it on every episode, since a far "
        "target costs distance for the steps it takes to get there, so one episode succeeds at a return >= -5.",
    ),
)
