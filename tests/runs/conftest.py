"""The agent fixtures that policy files are made of (tests/agents/conftest.py), for tests/runs/."""

from agents.conftest import gated_state, tiny_spec  # noqa: F401
