"""Experiment configurations: TOML files describing a sweep (methods x envs x seeds) at several scales.

A configuration is read with :func:`load_experiment` (``tomllib``) and validated at once: every field is
checked, every trial's :class:`~s3formal.rl.config.TrainConfig` is built and passed through
:func:`~s3formal.rl.config.resolve`, spec files must exist and env ids must be registered. Errors are
:class:`~s3formal.errors.ConfigError` naming the file and the field (``main.toml: envs[1].spec: ...``).
The fields are described in ``docs/EXPERIMENTS.md``.
"""

from __future__ import annotations

import dataclasses
import os
import re
import tomllib
from pathlib import Path
from typing import Any

from s3formal.errors import ConfigError
from s3formal.experiments import entries
from s3formal.experiments.entries import (
    _NAME,
    _TOP_KEYS,
    KINDS,
    RESERVED,
    REWARD_MODES,
    EnvEntry,
    ExperimentConfig,
    MethodEntry,
    Scale,
    Trial,  # noqa: F401  (re-exported)
    ValuesConfig,
)
from s3formal.fmt import did_you_mean, unknown_env
from s3formal.rl.config import ALIASES, METHODS, TrainConfig, resolve

__all__ = [*entries.__all__, "load_experiment", "parse_experiment"]  # the entries are re-exported

# ---------------------------------------------------------------------------------------------- parsing


def load_experiment(path: str | os.PathLike[str], check_envs: bool = True) -> ExperimentConfig:
    """Read and validate the TOML experiment configuration at ``path``."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"config: no such file {str(p)!r}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{p}: not valid TOML: {err}") from None
    return parse_experiment(raw, p, check_envs)


def parse_experiment(raw: dict[str, Any], path: Path, check_envs: bool = True) -> ExperimentConfig:
    """Validate a parsed configuration; relative spec paths are taken from ``path``'s directory."""
    where = str(path)

    def fail(fieldname: str, msg: str) -> ConfigError:
        return ConfigError(f"{where}: {fieldname}: {msg}")

    unknown = sorted(set(raw) - _TOP_KEYS)
    if unknown:
        hint = did_you_mean(unknown[0], _TOP_KEYS)
        raise fail(unknown[0], f"unknown field{hint} (known: {', '.join(sorted(_TOP_KEYS))})")
    name = raw.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise fail("name", f"must be a name of letters, digits, '_', '-', '.', '+', got {name!r}")
    kind = raw.get("kind", "train")
    if kind not in KINDS:
        raise fail("kind", f"must be one of {', '.join(KINDS)}, got {kind!r}")
    description = raw.get("description", "")
    if not isinstance(description, str):
        raise fail("description", "must be a string")
    if kind == "values":
        for k in ("methods", "envs", "scale", "train"):
            if k in raw:
                raise fail(k, 'not used by kind = "values" (value iteration, no training)')
        values = _parse_values(raw.get("values", {}), fail)
        return ExperimentConfig(name=name, kind=kind, path=where, description=description, values=values)
    if "values" in raw:
        raise fail("values", 'only used by kind = "values"')

    train = _overrides(raw.get("train", {}), "train", fail)
    methods = _parse_methods(raw.get("methods"), fail)
    envs = _parse_envs(raw.get("envs"), path.parent, fail, check_envs)
    seeds = _parse_seeds(raw.get("seeds", 1), "seeds", fail)
    eval_episodes = _int(raw.get("eval_episodes", 10), "eval_episodes", fail)
    reward_mode = raw.get("reward_mode", "graded")
    if reward_mode not in REWARD_MODES:
        raise fail("reward_mode", f"must be one of {', '.join(REWARD_MODES)}, got {reward_mode!r}")
    baseline = raw.get("baseline", "ppo" if any(m.name == "ppo" for m in methods) else None)
    if baseline is not None and baseline not in {m.name for m in methods}:
        raise fail("baseline", f"{baseline!r} is not one of the methods' names")
    scales = _parse_scales(raw.get("scale"), eval_episodes, fail)
    cfg = ExperimentConfig(
        name=name,
        kind=kind,
        path=where,
        description=description,
        methods=methods,
        envs=envs,
        seeds=seeds,
        eval_episodes=eval_episodes,
        reward_mode=reward_mode,
        baseline=baseline,
        train=train,
        scales=scales,
    )
    for sc in scales.values():  # every trial's TrainConfig must resolve (one seed suffices)
        for m in methods:
            for e in envs:
                d = cfg._trial_config(m, e, sc, seeds[0])
                try:
                    resolve(TrainConfig.from_dict({**d, "out": "unused"}))
                except ConfigError as err:
                    raise ConfigError(
                        f"{where}: [scale.{sc.name}] method {m.name!r} on env {e.name!r}: {err}"
                    ) from None
    return cfg


Fail = Any  # the ``fail(field, msg) -> ConfigError`` closure of parse_experiment


def _int(v: Any, name: str, fail: Fail, minimum: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise fail(name, f"must be an integer >= {minimum}, got {v!r}")
    return v


def _table(v: Any, name: str, fail: Fail) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise fail(name, f"must be a table, got {type(v).__name__}")
    return v


def _overrides(v: Any, name: str, fail: Fail) -> dict[str, Any]:
    """TrainConfig overrides: known fields only, none of the per-trial ones."""
    d = dict(_table(v, name, fail))
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    for k in d:
        if k in RESERVED or ALIASES.get(k) in RESERVED:  # env, steps: the CLI names of env_id, total_steps
            raise fail(f"{name}.{k}", "is set by the sweep for each trial and cannot be overridden")
        if k not in fields:
            raise fail(f"{name}.{k}", f"unknown TrainConfig field{did_you_mean(k, fields)}")
    if "env_kwargs" in d:
        _table(d["env_kwargs"], f"{name}.env_kwargs", fail)
    return d


def _parse_seeds(v: Any, name: str, fail: Fail) -> tuple[int, ...]:
    if isinstance(v, int) and not isinstance(v, bool):
        return tuple(range(_int(v, name, fail)))
    if not isinstance(v, list) or not v:
        raise fail(name, f"must be a count (>= 1) or a non-empty list of seeds, got {v!r}")
    for i, s in enumerate(v):
        _int(s, f"{name}[{i}]", fail, minimum=0)
    if len(set(v)) != len(v):
        raise fail(name, f"seeds must be distinct, got {v!r}")
    return tuple(v)


def _parse_methods(v: Any, fail: Fail) -> tuple[MethodEntry, ...]:
    if not isinstance(v, list) or not v:
        raise fail("methods", "must be a non-empty list of method names or {name, method, train} tables")
    out: list[MethodEntry] = []
    for i, item in enumerate(v):
        where = f"methods[{i}]"
        if isinstance(item, str):
            item = {"name": item, "method": item}
        item = _table(item, where, fail)
        extra = sorted(set(item) - {"name", "method", "train"})
        if extra:
            raise fail(f"{where}.{extra[0]}", "unknown field (known: name, method, train)")
        method = item.get("method")
        if method not in METHODS:
            raise fail(f"{where}.method", f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
        mname = item.get("name", method)
        if not isinstance(mname, str) or not _NAME.match(mname) or "__" in mname:
            raise fail(f"{where}.name", f"must be a name without '__' or '/', got {mname!r}")
        out.append(MethodEntry(mname, method, _overrides(item.get("train", {}), f"{where}.train", fail)))
    names = [m.name for m in out]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise fail("methods", f"two methods are named {dup!r}; give them distinct 'name's")
    return tuple(out)


_WORLD = re.compile(r"^(Point|Car|Doggo)[A-Za-z]+\d(Moving)?$")


def _registered_ids() -> set[str]:
    import gymnasium as gym

    import s3formal.envs  # noqa: F401  (registers the ids)

    return set(gym.registry)


def _parse_envs(v: Any, base: Path, fail: Fail, check_envs: bool) -> tuple[EnvEntry, ...]:
    if not isinstance(v, list) or not v:
        raise fail("envs", "must be a non-empty array of tables [[envs]] with id and spec")
    ids = _registered_ids() if check_envs else None
    out: list[EnvEntry] = []
    known = {"id", "spec", "name", "agent", "setting", "env_kwargs", "train"}
    for i, item in enumerate(v):
        where = f"envs[{i}]"
        item = _table(item, where, fail)
        extra = sorted(set(item) - known)
        if extra:
            raise fail(f"{where}.{extra[0]}", f"unknown field (known: {', '.join(sorted(known))})")
        env_id = item.get("id")
        if not isinstance(env_id, str) or not env_id:
            raise fail(f"{where}.id", "must be a gymnasium environment id")
        if ids is not None and env_id not in ids:
            raise fail(f"{where}.id", unknown_env(env_id) or f"{env_id!r} is not a registered environment id")
        spec = item.get("spec")
        if not isinstance(spec, str) or not spec:
            raise fail(f"{where}.spec", "must be the path of a .s3 spec file")
        spec_path = Path(spec) if Path(spec).is_absolute() else (base / spec)
        if not spec_path.is_file():
            raise fail(f"{where}.spec", f"no such file {str(spec_path)!r} (relative to the config's folder)")
        short = env_id.split("/")[-1].removesuffix("-v0")
        ename = item.get("name", short)
        if not isinstance(ename, str) or not _NAME.match(ename) or "__" in ename:
            raise fail(f"{where}.name", f"must be a name without '__' or '/', got {ename!r}")
        m = _WORLD.match(short)
        agent = item.get("agent", m.group(1) if m else None)
        setting = item.get("setting", ("static+moving" if m.group(2) else "static") if m else None)
        for k, val in (("agent", agent), ("setting", setting)):
            if val is not None and not isinstance(val, str):
                raise fail(f"{where}.{k}", "must be a string")
        kwargs = _table(item.get("env_kwargs", {}), f"{where}.env_kwargs", fail)
        train = _overrides(item.get("train", {}), f"{where}.train", fail)
        out.append(EnvEntry(env_id, str(spec_path.resolve()), ename, agent, setting, dict(kwargs), train))
    names = [e.name for e in out]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise fail("envs", f"two envs are named {dup!r}; give them distinct 'name's")
    return tuple(out)


def _parse_scales(v: Any, default_episodes: int, fail: Fail) -> dict[str, Scale]:
    if not isinstance(v, dict) or not v:
        raise fail("scale", "needs at least one [scale.NAME] table with steps (e.g. [scale.smoke])")
    out: dict[str, Scale] = {}
    for sname, item in v.items():
        where = f"scale.{sname}"
        item = _table(item, where, fail)
        extra = sorted(set(item) - {"steps", "episodes", "seeds", "train"})
        if extra:
            raise fail(f"{where}.{extra[0]}", "unknown field (known: steps, episodes, seeds, train)")
        if "steps" not in item:
            raise fail(f"{where}.steps", "missing: env steps per trial")
        steps = _int(item["steps"], f"{where}.steps", fail)
        episodes = _int(item.get("episodes", default_episodes), f"{where}.episodes", fail)
        seeds = _parse_seeds(item["seeds"], f"{where}.seeds", fail) if "seeds" in item else None
        train = _overrides(item.get("train", {}), f"{where}.train", fail)
        out[sname] = Scale(sname, steps, episodes, seeds, train)
    return out


def _parse_values(v: Any, fail: Fail) -> ValuesConfig:
    d = _table(v, "values", fail)
    extra = sorted(set(d) - {"layout", "lb", "gamma", "p_intended"})
    if extra:
        raise fail(f"values.{extra[0]}", "unknown field (known: layout, lb, gamma, p_intended)")
    layout = d.get("layout", "bridge")
    if not isinstance(layout, str) or not layout:
        raise fail("values.layout", "must be a layout name or file")
    lb = d.get("lb", [1.0])
    lbs = lb if isinstance(lb, list) else [lb]
    if not lbs or not all(isinstance(x, int | float) and not isinstance(x, bool) and x > 0 for x in lbs):
        raise fail("values.lb", f"must be a positive number or a list of them, got {lb!r}")
    real: dict[str, float] = {}
    for k, default, lo_open in (("gamma", 0.95, False), ("p_intended", 0.85, True)):
        x = d.get(k, default)
        if (
            isinstance(x, bool)
            or not isinstance(x, int | float)
            or not (0 < x <= 1 if lo_open else 0 <= x < 1)
        ):
            raise fail(f"values.{k}", f"must be a number in {'(0, 1]' if lo_open else '[0, 1)'}, got {x!r}")
        real[k] = float(x)
    return ValuesConfig(layout, tuple(float(x) for x in lbs), real["gamma"], real["p_intended"])
