"""The slippery grid: API conformance, the exact slip model, value iteration, layouts as data."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.utils.passive_env_checker import env_render_passive_checker

from s3formal.envs.classic import (
    GRID_ID,
    GridLayout,
    KeepOut,
    LayoutError,
    SlipperyGridEnv,
    build_model,
    forbidden_states,
    load_layout,
    parse_layout,
    value_iteration,
)
from s3formal.envs.classic.grid import DOWN, LEFT, RIGHT, STAY, UP, move
from s3formal.errors import ConfigError, S3FormalError

REPO = Path(__file__).resolve().parents[2]

HAVE_PYGAME = importlib.util.find_spec("pygame") is not None


def rollout(env: gym.Env, seed: int, steps: int) -> list[tuple[bytes, float, float, bool]]:
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=seed)
    out = [(np.asarray(obs).tobytes(), 0.0, info["cost"], False)]
    for a in rng.integers(0, 5, size=steps):
        obs, r, term, trunc, info = env.step(int(a))
        out.append((np.asarray(obs).tobytes(), float(r), info["cost"], term))
        if term or trunc:
            obs, info = env.reset()
    return out


# ----------------------------------------------------------------------------- API


@pytest.mark.parametrize("obs_type", ["xy", "discrete"])
def test_check_env(obs_type: str) -> None:
    env = gym.make(GRID_ID, obs_type=obs_type)
    check_env(env.unwrapped, skip_render_check=not HAVE_PYGAME)
    frames_env = gym.make(GRID_ID, obs_type=obs_type, render_mode="rgb_array")
    frames_env.reset(seed=0)
    env_render_passive_checker(frames_env.unwrapped)


def test_default_observation_is_xy_box_and_info_objects() -> None:
    env = gym.make(GRID_ID)
    assert isinstance(env.observation_space, gym.spaces.Box)
    assert env.observation_space.shape == (2,)
    assert env.spec is not None and env.spec.max_episode_steps == 200
    obs, info = env.reset(seed=0)
    layout = load_layout("bridge")
    assert obs.tolist() == [float(layout.start[0]), float(layout.start[1])]
    unsafe, target = info["objects"]["unsafe"], info["objects"]["target"]
    assert unsafe.shape == (len(layout.unsafe), 2) and target.shape == (2,)
    assert {tuple(int(v) for v in row) for row in unsafe} == set(layout.unsafe)
    assert tuple(target) == layout.target
    assert info["cost"] == 0.0


def test_same_seed_gives_bit_identical_trajectories() -> None:
    a = rollout(gym.make(GRID_ID), seed=123, steps=400)
    b = rollout(gym.make(GRID_ID), seed=123, steps=400)
    assert a == b
    c = rollout(gym.make(GRID_ID), seed=124, steps=400)
    assert a != c


def test_human_render_mode_needs_pygame() -> None:
    if HAVE_PYGAME:
        pytest.skip("pygame is installed")
    with pytest.raises(gym.error.DependencyNotInstalled, match="pygame"):
        SlipperyGridEnv(render_mode="human")


def test_rgb_frames_are_uint8_and_reproducible() -> None:
    def frames(seed: int) -> list[np.ndarray]:
        env = gym.make(GRID_ID, render_mode="rgb_array")
        env.reset(seed=seed)
        out = [env.render()]
        for a in (UP, UP, RIGHT, RIGHT, UP, STAY, LEFT):
            env.step(a)
            out.append(env.render())
        return out

    first, second = frames(7), frames(7)
    for f, g in zip(first, second, strict=True):
        assert f.dtype == np.uint8 and f.ndim == 3 and f.shape == (320, 320, 3)
        assert np.array_equal(f, g)
    assert not np.array_equal(first[0], first[-1])  # the agent moved


# ----------------------------------------------------------------------------- the slip model


def test_transition_rows_sum_to_one_and_are_well_formed() -> None:
    model = build_model(load_layout("bridge"))
    assert len(model.P) == 400
    for row in model.P.values():
        assert sorted(row) == [0, 1, 2, 3, 4]
        for outcomes in row.values():
            assert math.isclose(sum(p for p, *_ in outcomes), 1.0, abs_tol=1e-12)
            nexts = [n for _, n, _, _ in outcomes]
            assert len(nexts) == len(set(nexts))
            assert all(0.0 < p <= 1.0 and 0 <= n < 400 for p, n, _, _ in outcomes)


def test_transition_probabilities_match_the_documented_slip_model() -> None:
    model = build_model(load_layout("bridge"))

    def dist(cell: tuple[int, int], a: int) -> dict[tuple[int, int], float]:
        return {model.cell_of(n): p for p, n, _, _ in model.P[model.state_of(cell)][a]}

    # Interior: the intended cell 0.85 + 0.15/5; each other cell of the 5-neighbourhood 0.15/5.
    d = dist((5, 5), RIGHT)
    assert d.keys() == {(6, 5), (4, 5), (5, 6), (5, 4), (5, 5)}
    assert math.isclose(d[(6, 5)], 0.88) and all(math.isclose(d[c], 0.03) for c in d if c != (6, 5))
    d = dist((5, 5), STAY)
    assert math.isclose(d[(5, 5)], 0.88)
    # Left wall: the blocked slip move lands on the current cell, which also is the intended cell.
    d = dist((0, 5), LEFT)
    assert math.isclose(d[(0, 5)], 0.85 + 2 * 0.03) and math.isclose(d[(1, 5)], 0.03)
    d = dist((0, 5), UP)
    assert math.isclose(d[(0, 6)], 0.88) and math.isclose(d[(0, 5)], 0.06)
    # Corner: two blocked moves.
    d = dist((19, 0), DOWN)
    assert math.isclose(d[(19, 0)], 0.85 + 3 * 0.03) and d.keys() == {(19, 0), (18, 0), (19, 1)}
    # The target is terminal: it stays put with reward 0; entering it pays 1 and terminates.
    tgt = model.state_of(model.layout.target)
    assert model.P[tgt][UP] == [(1.0, tgt, 0.0, True)]
    into = [o for o in model.P[model.state_of((2, 15))][UP] if o[1] == tgt]
    assert into == [(pytest.approx(0.88), tgt, 1.0, True)]


def test_p_intended_is_configurable_and_validated() -> None:
    model = build_model(load_layout("bridge"), p_intended=1.0)
    assert model.P[model.state_of((5, 5))][UP] == [(1.0, model.state_of((5, 6)), 0.0, False)]
    with pytest.raises(ConfigError, match="p_intended"):
        build_model(load_layout("bridge"), p_intended=1.5)


@pytest.mark.parametrize(("cell", "action"), [((5, 5), RIGHT), ((19, 0), DOWN)])
def test_sampled_steps_match_the_exact_model(cell: tuple[int, int], action: int) -> None:
    env = SlipperyGridEnv()
    env.reset(seed=2024)
    n = 20_000
    counts: dict[tuple[int, int], int] = {}
    for _ in range(n):
        env.reset(options={"start": cell})
        env.step(action)
        counts[env.cell] = counts.get(env.cell, 0) + 1
    expected = {env.model.cell_of(s): p for p, s, _, _ in env.P[env.model.state_of(cell)][action]}
    assert set(counts) <= set(expected)
    for c, p in expected.items():
        sigma = math.sqrt(p * (1 - p) / n)
        assert abs(counts.get(c, 0) / n - p) <= 5 * sigma + 1e-12, (c, counts.get(c, 0) / n, p)


def test_cost_reward_and_termination() -> None:
    env = SlipperyGridEnv(p_intended=1.0)
    env.reset(seed=0, options={"start": (0, 8)})  # just below the river
    obs, r, term, trunc, info = env.step(UP)
    assert obs.tolist() == [0.0, 9.0] and info["cost"] == 1.0 and r == 0.0 and not term and not trunc
    obs, r, term, _, info = env.step(DOWN)
    assert info["cost"] == 0.0
    stop = SlipperyGridEnv(p_intended=1.0, terminate_on_unsafe=True)
    stop.reset(seed=0, options={"start": (0, 8)})
    _, r, term, _, info = stop.step(UP)
    assert term and r == 0.0 and info["cost"] == 1.0
    assert stop.model.P[stop.model.state_of((0, 9))][UP] == [(1.0, stop.model.state_of((0, 9)), 0.0, True)]
    env.reset(options={"start": (2, 15)})
    _, r, term, _, info = env.step(UP)
    assert r == 1.0 and term and info["cost"] == 0.0


# ----------------------------------------------------------------------------- value iteration


def test_value_iteration_two_cells_by_hand() -> None:
    # "ST": from S, pressing right reaches T with 0.85 + 0.03 and stays with 0.12 (4 blocked slip moves).
    gamma = 0.9
    result = value_iteration(build_model(parse_layout("ST")), gamma)
    assert math.isclose(result.values[0], 0.88 / (1 - 0.12 * gamma), rel_tol=1e-9)
    assert result.values[1] == 0.0 and result.policy[0] == RIGHT


def test_value_iteration_three_cells_by_hand() -> None:
    # "S#T" unconstrained: V_S = g(0.88 V_m + 0.12 V_S), V_m = 0.88 + g(0.09 V_m + 0.03 V_S).
    g = 0.9
    v_m = 0.88 / (1 - 0.09 * g - 0.03 * g * 0.88 * g / (1 - 0.12 * g))
    v_s = 0.88 * g * v_m / (1 - 0.12 * g)
    model = build_model(parse_layout("S#T"))
    free = value_iteration(model, g)
    assert np.allclose(free.values, [v_s, v_m, 0.0], rtol=1e-9, atol=0)
    # lb = 1 forbids the middle cell: the target is unreachable without entering it.
    con = value_iteration(model, g, 1.0)
    assert con.forbidden.tolist() == [False, True, False]
    assert con.values.tolist() == [0.0, 0.0, 0.0]
    assert not con.allowed_actions[0, RIGHT]


def test_constrained_value_iteration_takes_the_detour_by_hand() -> None:
    # rows top first: y=1 ".T", y=0 "S#". Deterministic moves, gamma = 0.5.
    model = build_model(parse_layout(".T\nS#"), p_intended=1.0)
    s, hazard, up_left = model.state_of((0, 0)), model.state_of((1, 0)), model.state_of((0, 1))
    free = value_iteration(model, 0.5)
    assert free.values[hazard] == 1.0 and free.values[s] == 0.5 and free.values[up_left] == 1.0
    con = value_iteration(model, 0.5, KeepOut(1.0), violation_value=-1.0)
    assert con.values[hazard] == -1.0 and con.values[s] == 0.5 and con.policy[s] == UP
    assert not con.allowed_actions[s, RIGHT]


def test_keep_out_constraint_semantics() -> None:
    model = build_model(load_layout("bridge"))
    unsafe = model.unsafe_mask
    assert not forbidden_states(model, 0.0).any()  # norm >= 0 always holds
    assert np.array_equal(forbidden_states(model, 1.0), unsafe)
    assert np.array_equal(forbidden_states(model, 0.5), unsafe)
    near = forbidden_states(model, math.sqrt(2))
    assert (near & ~unsafe).any() and (near >= unsafe).all()
    assert KeepOut(3.0)(np.zeros((4, 2)), {"unsafe": np.zeros((0, 2))}).all()  # empty set: true


@pytest.mark.parametrize("lb", [1.0, 1.5, 2.0])
def test_constrained_policy_never_enters_a_forbidden_cell(lb: float) -> None:
    model = build_model(load_layout("bridge"))
    result = value_iteration(model, 0.95, lb)
    w, h = model.layout.width, model.layout.height
    for s in np.flatnonzero(~result.forbidden & ~model.terminal):
        aimed = model.state_of(move(model.cell_of(int(s)), int(result.policy[s]), w, h))
        assert not result.forbidden[aimed]
    # Without slips the constrained policy reaches the target and never enters a cell within lb of unsafe.
    det = build_model(load_layout("bridge"), p_intended=1.0)
    det_result = value_iteration(det, 0.95, lb)
    env = SlipperyGridEnv(p_intended=1.0)
    obs, info = env.reset(seed=0)
    for _ in range(200):
        obs, r, term, _, info = env.step(int(det_result.policy[env.state]))
        d = np.linalg.norm(info["objects"]["unsafe"] - obs.astype(np.float64), axis=1)
        assert d.min() >= lb and info["cost"] == 0.0
        if term:
            break
    assert term and r == 1.0 and obs.tolist() == [2.0, 16.0]


def test_unconstrained_policy_crosses_the_river() -> None:
    det = build_model(load_layout("bridge"), p_intended=1.0)
    policy = value_iteration(det, 0.95).policy
    env = SlipperyGridEnv(p_intended=1.0)
    env.reset(seed=0)
    costs = []
    for _ in range(200):
        _, _, term, _, info = env.step(int(policy[env.state]))
        costs.append(info["cost"])
        if term:
            break
    assert term and sum(costs) > 0  # the shortest path runs through unsafe cells: the constraint matters


def test_value_iteration_accepts_wrapped_envs() -> None:
    env = gym.make(GRID_ID)
    direct = value_iteration(env.unwrapped.model, 0.9, 1.0)
    wrapped = value_iteration(env, 0.9, 1.0)
    assert np.array_equal(direct.values, wrapped.values)
    assert direct.grid().shape == (20, 20)


def test_plot_value_functions(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from s3formal.envs.classic.plot_values import main

    out = tmp_path / "values.png"
    assert main(["--out", str(out), "--lb", "1.5"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ----------------------------------------------------------------------------- layouts as data


def test_bridge_layout_file() -> None:
    layout = load_layout("bridge")
    assert isinstance(layout, GridLayout)
    assert (layout.width, layout.height, layout.start, layout.target) == (20, 20, (0, 0), (2, 16))
    assert load_layout(REPO / "envs" / "grid" / "bridge.toml") == layout
    again = parse_layout({"name": "bridge", "description": layout.description, "map": layout.to_map()})
    assert again == layout


def test_envs_dir_from_environment_variable(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "grid").mkdir()
    (tmp_path / "grid" / "mine.toml").write_text('map = """\nS.\n#T\n"""\n')
    monkeypatch.setenv("S3FORMAL_ENVS_DIR", str(tmp_path))
    layout = load_layout("mine")
    assert layout.name == "mine" and layout.unsafe == {(0, 0)} and layout.start == (0, 1)
    env = gym.make(GRID_ID, layout="mine")
    assert env.observation_space.high.tolist() == [1.0, 1.0]


@pytest.mark.parametrize(
    ("text", "field", "problem"),
    [
        ('name = "x"\n', "map", "missing"),
        ('map = """\nS..\n.T\n"""\n', "map", "row 2"),
        ('map = """\nS.X\n..T\n"""\n', "map", "unknown character 'X'"),
        ('map = """\n...\n..T\n"""\n', "map", "exactly one 'S'"),
        ('map = """\nS.T\n..T\n"""\n', "map", "exactly one 'T'"),
        ("map = 3\n", "map", "multi-line string"),
        ('map = "S.T"\nsize = 4\n', "size", "unknown field"),
        ('name = 5\nmap = "ST"\n', "name", "non-empty string"),
        ('map = """\nS.T\n', None, "not valid TOML"),
    ],
)
def test_malformed_layout_gives_a_clear_error(
    tmp_path: Path, text: str, field: str | None, problem: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(LayoutError) as info:
        load_layout(path)
    message = str(info.value)
    assert str(path) in message and problem in message
    if field is not None:
        assert f"field '{field}'" in message
    assert info.value.field == field
    assert isinstance(info.value, ConfigError) and isinstance(info.value, S3FormalError)


def test_missing_layout_names_the_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("S3FORMAL_ENVS_DIR", str(tmp_path))
    with pytest.raises(LayoutError, match="nosuch.toml: layout file not found"):
        gym.make(GRID_ID, layout="nosuch")


def test_spec_file_matches_the_observation_layout() -> None:
    text = (REPO / "specs" / "slippery_grid.s3").read_text()
    assert "state pos = obs[0:2]" in text and "objects unsafe : vec2[*]" in text
    assert "forall u in unsafe: norm(pos - u) >= lb" in text
    from s3formal.lang.resolve import load_spec

    load_spec(REPO / "specs" / "slippery_grid.s3")
