"""The trained agents of ``experiments/motion.toml`` evaluated with the safety layer in both motion modes.

    python experiments/motion_same_agent.py [SWEEP]     # default: runs/motion-check

Each trial's agent is evaluated (5 deterministic test episodes, the trial's test seeds) once with the layer
extrapolating the gremlins at constant velocity and once taking them as standing still, so that the layer's
effect is measured apart from what each agent learned. Writes ``SWEEP/same_agent_eval.json``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import s3formal.rl.filters as filters
from s3formal.rl.evaluate import evaluate_run

MODES = ("constant-velocity", "static")


def main(sweep: Path) -> dict[str, Any]:
    make = filters.make_filter
    mode = {"now": MODES[0]}

    def with_mode(cfg: Any, *args: Any, **kwargs: Any) -> Any:
        return make(dataclasses.replace(cfg, lookahead_motion=mode["now"]), *args, **kwargs)

    filters.make_filter = with_mode  # evaluate_run builds the run's filter through it
    out: dict[str, Any] = {}
    try:
        for run in sorted((sweep / "trials").iterdir()):
            for m in MODES:
                mode["now"] = m
                r = evaluate_run(run, episodes=5)
                out[f"{run.name}|{m}"] = {k: r[k] for k in ("mean_return", "mean_cost", "satisfaction")}
                print(run.name, m, out[f"{run.name}|{m}"], flush=True)
    finally:
        filters.make_filter = make
    (sweep / "same_agent_eval.json").write_text(json.dumps(out, indent=1), encoding="utf-8")
    return out


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/motion-check"))
