"""experiments/tools/benchmark.py's sections, one module each, and their registry: a section's
`run(runner, args)` appends its rows to the runner."""

from __future__ import annotations

from bench import agent, distill, envs, robosuite, rounds, train

# In the order a run prints them; distill, robosuite and rounds (which need robosuite's venv) only on request.
SECTIONS = {"physics": envs.run_physics, "render": envs.run_render, "env": envs.run_env, "agent": agent.run,
            "train": train.run, "distill": distill.run, "robosuite": robosuite.run, "rounds": rounds.run}
DEFAULT_SECTIONS = ("physics", "render", "env", "agent", "train")
