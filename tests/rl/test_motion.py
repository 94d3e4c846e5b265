"""Moving objects: constant-velocity extrapolation of consecutive layouts for the look-ahead filters
(s3formal/rl/motion.py)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from s3formal.errors import ConfigError
from s3formal.eval.evaluator import CompiledSpec
from s3formal.lang.resolve import parse_spec
from s3formal.rl.lookahead import ModelLookahead
from s3formal.rl.motion import LayoutMotion, extrapolate
from s3formal.rl.safety_layer import SafetyLayer

ROOT = Path(__file__).resolve().parents[2]

# a point on a line that must stay 0.5 behind each of a set of moving points
SPEC = CompiledSpec(
    parse_spec(
        "spec line\nstate x = obs[0] in [-10, 10]\nobjects g : real[*] in [-10, 10]\n"
        "constraint behind : forall p in g: x <= p - 0.5\n",
        "<motion>",
    )
)


def test_velocity_is_the_difference_of_consecutive_layouts() -> None:
    m = LayoutMotion()
    m.observe({"g": np.array([[[0.0]], [[5.0]]]), "goal": np.zeros((2, 2))})
    assert m.velocity is None  # one layout: no velocity yet
    m.observe({"g": np.array([[[0.3]], [[5.0]]]), "goal": np.zeros((2, 2))})
    assert m.velocity is not None and set(m.velocity) == {"g"}  # the goal stands still: left out
    assert np.allclose(m.velocity["g"], [[[0.3]], [[0.0]]])
    # env 0 starts a new episode: its jump is no velocity; env 1's object moves
    m.observe({"g": np.array([[[-4.0]], [[5.5]]]), "goal": np.zeros((2, 2))}, fresh=np.array([True, False]))
    assert np.allclose(m.velocity["g"], [[[0.0]], [[0.5]]])
    # a set whose size changed has no velocity; ragged sets (object arrays) neither
    m.observe({"g": np.zeros((2, 2, 1))})
    assert m.velocity is None
    ragged = np.empty(2, dtype=object)
    ragged[0], ragged[1] = np.zeros((1, 1)), np.zeros((2, 1))
    m.observe({"g": ragged})
    assert m.velocity is None
    assert extrapolate({"g": np.array([[[1.0]]]), "k": 3}, {"g": np.array([[[0.5]]])}, 4)["g"].item() == 3.0


def test_static_mode_and_checkpoint_state() -> None:
    s = LayoutMotion("static")
    s.observe({"g": np.zeros((1, 1, 1))})
    s.observe({"g": np.ones((1, 1, 1))})
    assert s.velocity is None
    m = LayoutMotion()
    m.observe({"g": np.zeros((1, 1, 1))})
    m.observe({"g": np.full((1, 1, 1), 0.25)})
    copy = LayoutMotion()
    copy.load_state_dict(m.state_dict())
    copy.observe({"g": np.full((1, 1, 1), 0.75)})
    assert np.allclose(copy.velocity["g"], 0.5)  # type: ignore[index]
    with pytest.raises(ValueError):
        LayoutMotion("linear")


def _oncoming() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """One env: the point at 0, an object at 2 moving towards it at 0.5 per step."""
    return {"g": np.array([[2.0]])}, {"g": np.array([[-0.5]])}


def test_model_lookahead_sees_an_oncoming_object() -> None:
    """Standing still (a = 0) is safe against the object where it is now, but the object comes within 0.5
    in three steps at constant velocity (2 - 3 * 0.5 = 0.5): only the extrapolation refuses it; backing off
    (a = -0.5 per step) keeps 2.5 behind and is safe either way."""
    layout, velocity = _oncoming()
    raw = torch.zeros(2, 1)
    actions = torch.tensor([[0.0], [-0.5]])
    env = torch.zeros(2, dtype=torch.long)
    for motion, ok_still in (("constant-velocity", False), ("static", True)):
        look = ModelLookahead(SPEC, lambda s, n, a: s + a, 4, motion=motion)
        ok, score = look.assess(env, raw, raw, actions, layout, velocity)
        assert ok.tolist() == [ok_still, True], motion
    look = ModelLookahead(SPEC, lambda s, n, a: s + a, 4)
    ok, score = look.assess(env, raw, raw, actions, layout, None)  # no velocity known: standing still
    assert ok.tolist() == [True, True]
    # margins of a = 0 under extrapolation: (2 - 0.5 h) - 0.5 - 0 for h = 1..4: 1, 0.5, 0, -0.5
    look = ModelLookahead(SPEC, lambda s, n, a: s + a, 4)
    ok, score = look.assess(env, raw, raw, actions, layout, velocity)
    assert float(score[0]) == pytest.approx(-0.5 / 4)


def test_safety_layer_corrects_against_the_predicted_position() -> None:
    """The layer moves the action so that every predicted state keeps 0.5 from where the object will be:
    held for two steps against an object at 2 moving -0.5 per step (1.5, then 1.0), the action must be at
    most 0.25 (2 * 0.25 + 0.5 = 1.0); against the object standing at 2 it may be up to 0.75."""
    layout, velocity = _oncoming()
    box = gym.spaces.Box(-1.0, 1.0, (1,))
    raw = torch.zeros(1, 1)
    a = torch.tensor([[0.9]])
    moving = SafetyLayer(SPEC, lambda s, n, x: s + x, box, horizon=2, iters=20)
    out, corrected, still = moving.correct(raw, raw, a, layout, velocity)
    assert bool(corrected[0]) and not bool(still[0])
    assert float(out[0, 0]) <= 0.25 + 1e-6 and float(out[0, 0]) > 0.2
    static = SafetyLayer(SPEC, lambda s, n, x: s + x, box, horizon=2, iters=20, motion="static")
    out_s, *_ = static.correct(raw, raw, a, layout, velocity)
    assert 0.7 < float(out_s[0, 0]) <= 0.75 + 1e-6


def test_the_collector_hands_the_gremlins_velocity_to_the_policy() -> None:
    """On a Moving world the collector's velocities are the gremlins' last displacement, zero after a
    reset; the policy gets them with each step's layouts."""
    import s3formal.envs  # noqa: F401
    from s3formal.rl.normalize import RunningNorm
    from s3formal.rl.vec import Collector, make_vec_env

    envs = make_vec_env("s3formal/PointGoal1Moving-v0", 2)
    try:
        c = Collector(envs, 0, RunningNorm(int(envs.single_observation_space.shape[0])))
        c.track_motion()
        seen: list[tuple[dict[str, np.ndarray], dict[str, np.ndarray] | None]] = []

        def policy(obs: torch.Tensor, raw: object, layout: dict, velocity: object = None) -> tuple:
            if raw is not None:
                seen.append(({k: np.asarray(v).copy() for k, v in layout.items()}, velocity))  # type: ignore[arg-type]
            n = obs.shape[0]
            return torch.zeros(n, 2), torch.zeros(n), torch.zeros(n), torch.zeros(n)

        c.collect(policy, lambda a: a.numpy(), 4)
    finally:
        envs.close()
    assert seen[0][1] is None  # the first step: no previous layout
    for (before, _), (now, vel) in zip(seen, seen[1:], strict=False):
        assert vel is not None and "gremlins" in vel
        assert np.allclose(vel["gremlins"], now["gremlins"] - before["gremlins"])
        assert float(np.abs(vel["gremlins"]).max()) > 0


def test_lookahead_motion_is_validated(tmp_path: Path) -> None:
    from s3formal.rl.config import TrainConfig, resolve

    base = {"env_id": "s3formal/Point1D-v0", "spec": "specs/point1d.s3", "out": str(tmp_path)}
    with pytest.raises(ConfigError, match="^lookahead_motion: must be 'constant-velocity' or 'static'"):
        resolve(TrainConfig(method="system3", lookahead="project", lookahead_motion="linear", **base))
    with pytest.raises(ConfigError, match="^lookahead_motion: acts on the model look-ahead"):
        resolve(TrainConfig(method="system3", lookahead="off", lookahead_motion="static", **base))
    cfg = resolve(TrainConfig(method="system3", lookahead="model", lookahead_motion="static", **base))
    assert cfg.lookahead_motion == "static"


def test_checkpointed_layouts_keep_the_shape_of_empty_sets() -> None:
    """An empty set of vec2 objects is ``(0, 2)``; ``tolist`` alone made it ``[]``, and a resumed layer run
    failed on its first step (``object set 'gremlins' of vec2 has the wrong shape``). Packed arrays keep
    their shape; checkpoints of the old plain lists take it from the live layout."""
    from s3formal.rl.motion import pack_array, unpack_array
    from s3formal.rl.vec import _layout_arrays, _layout_lists

    empty = np.zeros((0, 2))
    assert unpack_array(pack_array(empty)).shape == (0, 2)
    assert unpack_array(pack_array(np.arange(6.0).reshape(3, 2))).tolist() == [[0, 1], [2, 3], [4, 5]]
    assert unpack_array([], like=empty).shape == (0, 2)  # a legacy checkpoint
    layout = {"gremlins": np.zeros((4, 0, 2)), "hazards": np.ones((4, 8, 2))}
    back = _layout_arrays(_layout_lists(layout, 4))
    assert back["gremlins"].shape == (4, 0, 2) and np.array_equal(back["hazards"], layout["hazards"])
    legacy = {k: [np.asarray(v[i]).tolist() for i in range(4)] for k, v in layout.items()}
    assert _layout_arrays(legacy, layout)["gremlins"].shape == (4, 0, 2)


def test_layer_run_on_a_world_resumes(tmp_path: Path) -> None:
    """PointGoal1 (no gremlins: an empty set) with the safety layer, stopped after one update and resumed."""
    from s3formal.rl.config import TrainConfig
    from s3formal.rl.train import train

    cfg = TrainConfig(
        env_id="s3formal/PointGoal1-v0",
        spec=str(ROOT / "specs" / "point_goal.s3"),
        method="system3",
        lookahead="project",
        num_envs=2,
        num_steps=16,
        total_steps=64,
        checkpoint_every=1,
        out=str(tmp_path / "r"),
    )
    train(cfg, stop_after=1)
    r = train(cfg, resume=True)
    assert r.updates == 2
