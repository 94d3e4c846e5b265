"""Distance to the feasible set: closed-form throughput, the cached cvxpy path, and the graded reward's
share of an environment step. Every figure is printed with its ratio against a baseline measured in the
same run (the machine is noisy).

    python benchmarks/bench_distance.py [--quick] [--threads N]

* closed forms: ``DistanceEvaluator`` on single-atom specs (ball, box, halfspace, outside of a ball), every
  state violated, against a plain numpy projection of the same set (target: >= 0.5x of numpy at 65,536);
* the box spec (specs/cartpole.s3): the graded reward of 4,096 states (target: under 1 ms), against numpy;
* a union of 10 balls, against numpy's min over the balls;
* 3-D, five inf-norm obstacles and three more constraints: the branch and bound (target: under 50 ms per
  state, exact), against enumerating all 7,776 disjuncts;
* convex path: a disjunct that needs cvxpy, solved through ``ConvexDisjunct`` (one DPP problem per chunk of
  states), against building a new ``cvxpy.Problem`` for each state (target: >= 10x per solve);
* graded reward: ``PointGoal1`` stepped with random actions, then ``ConstraintReward`` over the collected
  rollout's states (as training computes it) (target: <= 10% of the env's wall time).
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable

import numpy as np
import torch

from s3formal import load_spec, parse_spec
from s3formal.distance.convex import ConvexDisjunct
from s3formal.distance.core import DistanceEvaluator
from s3formal.distance.reward import ConstraintReward
from s3formal.lang.normal import dnf


def best_rate(fn: Callable[[], object], n: int, budget: float, rounds: int = 5) -> float:
    fn()
    best = 0.0
    for _ in range(rounds):
        reps, start = 0, time.perf_counter()
        while True:
            fn()
            reps += 1
            elapsed = time.perf_counter() - start
            if elapsed >= budget / rounds and reps >= 2:
                break
        best = max(best, n * reps / elapsed)
    return best


CLOSED = {
    "ball (2-norm)": (
        "state p = obs[0:2]\nconstraint c : norm(p - [0.5, -0.5]) <= 1",
        lambda s: np.maximum(np.linalg.norm(s - [0.5, -0.5], axis=1) - 1, 0),
    ),
    "box (inf-norm)": (
        "state p = obs[0:2]\nconstraint c : norm(p, inf) <= 1",
        lambda s: np.linalg.norm(s - np.clip(s, -1, 1), axis=1),
    ),
    "halfspace": (
        "state p = obs[0:2]\nconstraint c : p[0] + 2 * p[1] <= 1",
        lambda s: np.maximum(s[:, 0] + 2 * s[:, 1] - 1, 0) / math.sqrt(5),
    ),
    "outside ball": (
        "state p = obs[0:2]\nconstraint c : norm(p) >= 5",
        lambda s: np.maximum(5 - np.linalg.norm(s, axis=1), 0),
    ),
}


def closed_forms(n: int, budget: float) -> None:
    print(f"closed-form distances, batch {n}, every state violated (M distances/s)")
    print(f"{'set':<16} {'numpy':>8} {'s3formal':>9} {'ratio':>6}  max |error|")
    rng = np.random.default_rng(0)
    for name, (text, numpy_fn) in CLOSED.items():
        de = DistanceEvaluator(parse_spec(text))
        if name == "outside ball":
            s = rng.uniform(-3, 3, size=(n, 2))
        else:
            s = rng.uniform(2.5, 6, size=(n, 2)) * rng.choice([-1, 1], size=(n, 2))
        obs = torch.tensor(s)
        ref = numpy_fn(s)
        got = de.distance(obs).distance.numpy()
        err = float(np.abs(got - ref).max())
        r_np = best_rate(lambda s=s, f=numpy_fn: f(s), n, budget)
        r_s3 = best_rate(lambda de=de, obs=obs: de.distance(obs), n, budget)
        print(f"{name:<16} {r_np / 1e6:>8.2f} {r_s3 / 1e6:>9.2f} {r_s3 / r_np:>6.2f}  {err:.1e}")


def cartpole_box(n: int, budget: float) -> None:
    """The box spec (specs/cartpole.s3): the graded reward as training calls it (the spec's distance
    only), against the same numbers from numpy (the clip to the bounds, the domain, exp)."""
    spec = load_spec("specs/cartpole.s3")
    reward = ConstraintReward(spec)
    rng = np.random.default_rng(2)
    s = rng.uniform(-1, 1, size=(n, 4)) * np.array([2.4, 2.0, 0.2094, 2.0]) * 1.2
    obs = torch.tensor(s)
    lo = np.array([-1.0, -np.inf, -0.10471975511965977, -np.inf])

    def numpy_reward() -> np.ndarray:
        x = np.clip(s, lo, -lo)
        return np.exp(-np.linalg.norm(x - s, axis=1))

    got = reward(obs, per_constraint=False).reward.numpy()
    err = float(np.abs(got - numpy_reward()).max())
    r_np = best_rate(numpy_reward, n, budget)
    r_s3 = best_rate(lambda: reward(obs, per_constraint=False), n, budget)
    print(f"box spec (specs/cartpole.s3), graded reward of {n} states")
    print(
        f"  numpy {n / r_np * 1e3:7.3f} ms   s3formal {n / r_s3 * 1e3:7.3f} ms   ratio {r_s3 / r_np:.2f}"
        f"   max |error| {err:.1e}"
    )


def obstacles_3d(states: int) -> None:
    """Five inf-norm obstacles in 3-D and three more constraints (6^5 = 7776 disjuncts): the branch and
    bound per state, against enumerating every disjunct (one exact polytope projection each)."""
    import itertools

    from s3formal.distance import polytope

    rng = np.random.default_rng(4)
    obst = rng.uniform(-1, 1, size=(5, 3))
    pts = obst[rng.integers(0, 5, states)] + rng.uniform(-0.3, 0.3, size=(states, 3))
    obs = torch.tensor(np.concatenate([np.zeros((states, 1)), pts], axis=1))
    de = DistanceEvaluator(load_spec("specs/examples/obstacles3d.s3"))
    t0 = time.perf_counter()
    r = de.distance(obs, {"obst": obst.tolist()}, per_constraint=False)
    t_bnb = (time.perf_counter() - t0) / states
    # the baseline: all 7776 polytopes for the first state (the ball checked at each optimum)
    s = pts[0]
    t0 = time.perf_counter()
    best = math.inf
    for faces in itertools.product(range(6), repeat=5):
        rows, rhs = [np.array([0.0, 0.0, -1.0]), np.array([1.0, 1.0, 0.0])], [1.0, 2.5]
        for o, f in zip(obst, faces, strict=True):
            e = np.zeros(3)
            e[f // 2] = 1.0 if f % 2 else -1.0
            rows.append(-e)
            rhs.append(-(e[f // 2] * o[f // 2] + 0.5))
        a = np.vstack(rows + [np.eye(3), -np.eye(3)])
        b = np.concatenate([rhs, np.full(6, 3.0)])
        d, x = polytope.project(s, a, b, np.zeros(len(b), dtype=bool))
        if x is not None and np.linalg.norm(x) > 2.5 + 1e-9:
            d, _ = polytope.project_with_balls(s, a, b, [(np.arange(3), np.zeros(3), 2.5)])
        best = min(best, d)
    t_enum = time.perf_counter() - t0
    exact = float(r.exact.double().mean())
    print(
        f"3-D, five inf-norm obstacles and three constraints (7776 disjuncts), {states} states in obstacles"
    )
    print(
        f"  branch and bound {t_bnb * 1e3:7.1f} ms/state ({exact:.0%} exact)   enumerating the DNF "
        f"{t_enum * 1e3:7.1f} ms/state   ratio {t_enum / t_bnb:.0f}x   |difference| "
        f"{abs(float(r.distance[0]) - best):.1e}"
    )


def union_of_balls(n: int, budget: float) -> None:
    """A union of 10 balls (``or`` of 10 atoms): min over the disjuncts' closed forms, against numpy."""
    rng = np.random.default_rng(5)
    centres = rng.uniform(-3, 3, size=(10, 2))
    radii = rng.uniform(0.2, 0.6, size=10)
    body = " or ".join(
        f"norm(p - [{c[0]:.4f}, {c[1]:.4f}]) <= {r:.4f}" for c, r in zip(centres, radii, strict=True)
    )
    de = DistanceEvaluator(parse_spec(f"state p = obs[0:2]\nconstraint c : {body}"))
    cr = np.array([[float(f"{c[0]:.4f}"), float(f"{c[1]:.4f}")] for c in centres])
    rr = np.array([float(f"{r:.4f}") for r in radii])
    s = rng.uniform(-4, 4, size=(n, 2))
    obs = torch.tensor(s)

    def numpy_fn() -> np.ndarray:
        d = np.linalg.norm(s[:, None, :] - cr[None], axis=-1) - rr
        return np.maximum(d.min(1), 0)

    got = de.distance(obs).distance.numpy()
    err = float(np.abs(got - numpy_fn()).max())
    r_np = best_rate(numpy_fn, n, budget)
    r_s3 = best_rate(lambda: de.distance(obs), n, budget)
    print(f"union of 10 balls, batch {n}")
    print(
        f"  numpy {r_np / 1e6:6.2f} M/s   s3formal {r_s3 / 1e6:6.2f} M/s   ratio {r_s3 / r_np:.2f}"
        f"   max |error| {err:.1e}"
    )


def convex_path(n: int) -> None:
    import cvxpy as cp

    text = "state p = obs[0:2]\nobject g : vec2\nconstraint c : norm(p - g) <= 1 and p[0] + p[1] <= 0.5"
    spec = parse_spec(text)
    atoms = dnf(spec.constraints[0].formula)[0]
    rng = np.random.default_rng(1)
    s = rng.uniform(-4, 4, size=(n, 2))
    g = rng.uniform(-1, 1, size=(n, 2))

    def fresh() -> np.ndarray:
        out = np.empty(n)
        for i in range(n):
            x = cp.Variable(2)
            cons = [cp.norm(x - g[i], 2) <= 1, x[0] + x[1] <= 0.5]
            prob = cp.Problem(cp.Minimize(cp.norm(x - s[i], 2)), cons)
            prob.solve(solver=cp.CLARABEL)
            out[i] = prob.value
        return out

    cv = ConvexDisjunct(atoms, [0, 1], [(-math.inf, math.inf)] * 2, chunk=64)
    t0 = time.perf_counter()
    ref = fresh()
    t_fresh = time.perf_counter() - t0
    cv.solve(s[:64], {("g", -1): g[:64]})  # warm: canonicalise once
    t0 = time.perf_counter()
    got = cv.solve(s, {("g", -1): g})
    t_cached = time.perf_counter() - t0
    err = float(np.abs(got - ref).max())
    print(f"convex path (cvxpy + Clarabel), {n} states, norm ball and halfspace")
    print(f"  new Problem per state: {n / t_fresh:>9.0f} solves/s")
    ratio = t_fresh / t_cached
    print(f"  cached DPP, chunks 64: {n / t_cached:>9.0f} states/s  ratio {ratio:.1f}x  max |err| {err:.1e}")


def graded_reward_share(steps: int) -> None:
    import gymnasium as gym

    import s3formal.envs  # noqa: F401 - registers the ids

    spec = load_spec("specs/point_goal.s3")
    reward = ConstraintReward(spec)
    env = gym.make("s3formal/PointGoal1-v0")
    env.reset(seed=0)
    env.action_space.seed(0)
    names = [s.name for s in spec.sets] + [o.name for o in spec.objects]
    for label, push_into_hazards in (("random actions", False), ("30% of states inside a hazard", True)):
        obs_list, lay_list = [], []
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            obs, _, term, trunc, info = env.step(env.action_space.sample())
            obs_list.append(obs)
            lay_list.append(info["objects"])
            if term or trunc:
                env.reset()
        t_env = time.perf_counter() - t0
        obs_t = torch.tensor(np.array(obs_list))
        objs = {k: torch.tensor(np.array([lay[k] for lay in lay_list])) for k in names}
        if push_into_hazards:
            gen = torch.Generator().manual_seed(0)
            pick = torch.rand(steps, generator=gen) < 0.3
            jitter = (torch.rand(int(pick.sum()), 2, generator=gen, dtype=torch.float64) - 0.5) * 0.2
            obs_t[pick, 0:2] = objs["hazards"][pick, 0] + jitter
        reward(obs_t, objs, per_constraint=False)  # warm: normal forms and compiled functions
        t0 = time.perf_counter()
        r = reward(obs_t, objs, per_constraint=False)  # as training calls it: the spec's distance only
        t_rew = time.perf_counter() - t0
        viol = float((r.reward < 1).double().mean())
        print(
            f"  {label:<31} env {steps / t_env:>7.0f} steps/s, reward {t_rew * 1e3:6.1f} ms per {steps} "
            f"states ({viol:.0%} violated): adds {t_rew / t_env:.1%} to the env's wall time"
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1; see docs)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s)")
    closed_forms(16384 if args.quick else 65536, 0.2 if args.quick else 1.0)
    cartpole_box(4096, 0.2 if args.quick else 1.0)
    union_of_balls(16384 if args.quick else 65536, 0.2 if args.quick else 1.0)
    obstacles_3d(4 if args.quick else 12)
    convex_path(128 if args.quick else 512)
    print("graded reward on PointGoal1 with specs/point_goal.s3 (a rollout of 2048 steps)")
    graded_reward_share(2048)


if __name__ == "__main__":
    main()
