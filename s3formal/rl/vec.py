"""Vectorised collection with gymnasium 1.x's ``SyncVectorEnv`` in ``NEXT_STEP`` autoreset mode.

In ``AutoresetMode.NEXT_STEP`` (gymnasium's default, requested explicitly here) a step that ends an episode
returns the real final observation with ``terminated`` or ``truncated`` set; the *next* call to ``step``
ignores that env's action, resets it and returns the reset observation with reward 0 and both flags false.
The collector marks that autoreset step ``valid = False`` so that no loss learns from the fake transition
``(final obs, ignored action) -> reset obs``; every real transition, the final one included, is kept.

Exact resume. A checkpoint holds the collector's state without pickling envs: for each env, how its
current episode began (the seed of the first reset, or the env's ``np_random`` state just before an
autoreset) and the actions taken since. :meth:`Collector.load_state_dict` rebuilds each env by resetting it
from that record and replaying the actions, then checks that it reaches the saved observation. This is
exact for envs whose only randomness is ``env.unwrapped.np_random`` (both classic envs); for others a
warning says the resumed run is not bit-identical.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from s3formal.errors import ConfigError
from s3formal.fmt import unknown_env
from s3formal.rl.buffer import RolloutBuffer
from s3formal.rl.motion import LayoutMotion, pack_array, unpack_array
from s3formal.rl.normalize import RunningNorm

__all__ = ["Collector", "PolicyFn", "make_vec_env"]

# (obs_norm (N, D), raw obs (N, D) or None, the layouts info["objects"] or None[, the moving objects'
# velocities, only when the collector tracks them]) -> actions (N, ...), log-probs (N,), values (N,), cost
# values (N,)
# actions, log-probs, values, cost values[, the actions the log-probs are of when not the executed ones]
PolicyFn = Callable[..., tuple[Any, ...]]


def make_vec_env(env_id: str, num_envs: int, env_kwargs: dict[str, Any] | None = None) -> SyncVectorEnv:
    import s3formal.envs  # noqa: F401  (registers the s3formal/ ids)

    kwargs = dict(env_kwargs or {})
    problem = unknown_env(env_id)
    if problem is not None:
        raise ConfigError(f"env_id: {problem}")
    try:
        gym.make(env_id, **kwargs).close()
    except TypeError as err:
        raise ConfigError(f"env_kwargs: {env_id} does not accept them: {err}") from None
    return SyncVectorEnv(
        [lambda: gym.make(env_id, **kwargs) for _ in range(num_envs)], autoreset_mode=AutoresetMode.NEXT_STEP
    )


def _objects(info: dict[str, Any]) -> dict[str, Any]:
    objs = info.get("objects", {})
    return {k: v for k, v in objs.items() if not k.startswith("_")} if isinstance(objs, dict) else {}


def _layout_lists(layout: dict[str, Any], n: int) -> dict[str, list[Any]]:
    """The layouts per env, packed (:func:`pack_array`; a checkpoint holds no numpy object arrays)."""
    return {k: [pack_array(v[i]) for i in range(n)] for k, v in layout.items()}


def _layout_arrays(lists: dict[str, list[Any]], like: dict[str, Any] | None = None) -> dict[str, Any]:
    """Inverse of :func:`_layout_lists`: ``(N, ...)`` arrays, or object arrays where sizes differ; ``like``:
    the live layouts, for checkpoints that did not record shapes."""
    out: dict[str, Any] = {}
    for k, per_env in lists.items():
        live = None if like is None or k not in like else like[k]
        arrays = [unpack_array(x, None if live is None else live[i]) for i, x in enumerate(per_env)]
        if len({a.shape for a in arrays}) == 1:
            out[k] = np.stack(arrays)
        else:
            obj = np.empty(len(arrays), dtype=object)
            obj[:] = arrays
            out[k] = obj
    return out


class Collector:
    """Steps ``N`` envs for ``T`` steps at a time; tracks the autoreset flags and the replay records."""

    def __init__(self, envs: SyncVectorEnv, seed: int, norm: RunningNorm) -> None:
        if envs.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP) != AutoresetMode.NEXT_STEP:
            raise ConfigError("env: the vector env must use gymnasium's NEXT_STEP autoreset mode")
        self.envs, self.norm = envs, norm
        self.n = envs.num_envs
        self.seeds = [seed + i for i in range(self.n)]
        raw, info = envs.reset(seed=list[int | None](self.seeds))
        self.reset_objects = _objects(info)  # the first layouts, to check the spec against the env
        self.layout = self.reset_objects  # the layouts of the current step (for a look-ahead filter)
        self.raw = torch.as_tensor(raw, dtype=torch.float32)
        self.norm.update(self.raw)
        self.obs = self.norm(self.raw)
        self.autoreset = np.zeros(self.n, dtype=bool)  # the previous step ended the episode
        self.starts: list[Any] = list(self.seeds)  # int seed, or an np_random state dict
        self.actions: list[list[Any]] = [[] for _ in range(self.n)]
        self.motion: LayoutMotion | None = None  # set by track_motion (a run with a look-ahead filter)

    def track_motion(self) -> None:
        """Estimate the moving objects' velocities from consecutive layouts (motion.py) and hand them to the
        policy with each step's layouts (its look-ahead filter extrapolates them over its horizon)."""
        self.motion = LayoutMotion()
        self.motion.observe(self.layout)

    def collect(
        self, policy: PolicyFn, to_env: Callable[[torch.Tensor], np.ndarray], steps: int
    ) -> RolloutBuffer:
        """One rollout of ``steps`` steps per env; ``to_env`` turns the policy's actions into the env's."""
        T, N = steps, self.n
        raw_obs, obs, acts, logps, vals, cvals, props = [self.raw], [], [], [], [], [], []
        rews, costs, terms, truncs, valid, objects = [], [], [], [], [], []
        for _ in range(T):
            with torch.no_grad():
                if self.motion is None:
                    out = policy(self.obs, self.raw, self.layout)
                else:
                    out = policy(self.obs, self.raw, self.layout, self.motion.velocity)
            a, logp, v, cv = out[:4]
            if len(out) > 4 and out[4] is not None:  # the policy's own sample (a filter's "proposal" credit)
                props.append(out[4])
            env_a = to_env(a)
            valid.append(torch.as_tensor(~self.autoreset))
            for i in range(N):  # the replay record of each env's current episode
                if not self.autoreset[i]:
                    self.actions[i].append(np.asarray(env_a[i]).tolist())
            raw, r, term, trunc, info = self.envs.step(env_a)
            done = np.logical_or(term, trunc)
            for i in np.flatnonzero(done).tolist():  # the env resets at the next step, from this RNG state
                self.starts[i] = self.envs.envs[i].unwrapped.np_random.bit_generator.state
                self.actions[i] = []
            self.autoreset = done
            obs.append(self.obs)
            acts.append(a)
            logps.append(logp)
            vals.append(v)
            cvals.append(cv)
            rews.append(torch.as_tensor(r, dtype=torch.float32))
            cost = info.get("cost", np.zeros(N))
            costs.append(torch.as_tensor(np.asarray(cost, dtype=np.float64), dtype=torch.float32))
            terms.append(torch.as_tensor(term))
            truncs.append(torch.as_tensor(trunc))
            self.layout = _objects(info)  # NEXT_STEP autoreset: a reset env's info is its reset info
            objects.append(self.layout)
            if self.motion is not None:  # a step that reset an env starts its motion afresh
                self.motion.observe(self.layout, fresh=~valid[-1].numpy())
            self.raw = torch.as_tensor(raw, dtype=torch.float32)
            raw_obs.append(self.raw)
            self.norm.update(self.raw)
            self.obs = self.norm(self.raw)
        with torch.no_grad():
            _, _, last_v, last_cv = policy(self.obs, None, None)[:4]
        valid_t = torch.stack(valid)
        return RolloutBuffer(
            raw_obs=torch.stack(raw_obs),
            obs=torch.stack(obs),
            actions=torch.stack(acts),
            logprobs=torch.stack(logps),
            env_rewards=torch.stack(rews) * valid_t,
            costs=torch.stack(costs) * valid_t,
            values=torch.stack(vals),
            cost_values=torch.stack(cvals),
            terminated=torch.stack(terms),
            truncated=torch.stack(truncs),
            valid=valid_t,
            last_value=last_v,
            last_cost_value=last_cv,
            objects=objects,
            proposals=torch.stack(props) if len(props) == T else None,
        )

    # -- exact resume ---------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "raw": self.raw.clone(),
            "autoreset": torch.as_tensor(self.autoreset),
            "starts": list(self.starts),
            "actions": [list(a) for a in self.actions],
            "layout": _layout_lists(self.layout, self.n),
            **({"motion": self.motion.state_dict()} if self.motion is not None else {}),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Rebuild every env's current episode by replaying it (see the module docstring)."""
        self.starts = list(state["starts"])
        self.actions = [list(a) for a in state["actions"]]
        self.autoreset = state["autoreset"].numpy().astype(bool)
        exact = True
        for i, env in enumerate(self.envs.envs):
            start = self.starts[i]
            if isinstance(start, int):
                raw, _ = env.reset(seed=start)
            else:
                rng = np.random.Generator(np.random.PCG64())
                rng.bit_generator.state = start
                env.unwrapped.np_random = rng
                if self.autoreset[i]:
                    continue  # the vector env resets it at the next step, from this RNG state
                raw, _ = env.reset()
            for a in self.actions[i]:
                raw, *_ = env.step(np.asarray(a, dtype=self.envs.single_action_space.dtype))
            exact = exact and np.array_equal(np.asarray(raw, dtype=np.float32), state["raw"][i].numpy())
        self.envs._autoreset_envs = self.autoreset.copy()  # gymnasium 1.x's own flag (private)
        self.raw = state["raw"].clone()
        self.obs = self.norm(self.raw)
        if "layout" in state:
            self.layout = _layout_arrays(state["layout"], self.layout)
        if self.motion is not None and "motion" in state:
            self.motion.load_state_dict(state["motion"])
        if not exact:
            warnings.warn(
                "resume: replaying the envs did not reproduce the saved observations; the resumed run "
                "continues from the saved ones but is not identical to an uninterrupted run",
                RuntimeWarning,
                stacklevel=2,
            )
