"""What the experiments/ scripts share for their arguments: the usage error and the parser that
raises it, count arguments and --set overrides (argparse alone; the files they write are
`vtjax.runs.files`').

A script catches `UsageError` (its own bad input) and `vtjax.config.ConfigError` (a config the
library refuses) in its main and prints it as one line ``<prog>: error: ...`` with exit status
2, so bad input never reaches a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from vtjax.config import AgentConfig, ConfigError, DistillConfig, TrainConfig, coerce, field_types
from vtjax.runs.errors import RunError

TRAIN_TYPES = field_types(TrainConfig)
AGENT_TYPES = field_types(AgentConfig)
DISTILL_TYPES = field_types(DistillConfig)  # --set distill.<field>: a student's DAgger settings
TRAIN_SETTABLE = tuple(k for k in TRAIN_TYPES if k != "agent")  # --set names of train fields


class UsageError(RunError):
    """A script's bad input: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse whose errors raise UsageError instead of printing usage and exiting."""

    def error(self, message):
        raise UsageError(message)


def script_main(prog: str, run: Callable[[list[str] | None], int], argv: list[str] | None = None,
                interrupted: str = "interrupted") -> int:
    """A script's exit status: run(argv)'s; --help's 0 (argparse's SystemExit); 2 after a
    RunError (a UsageError among them) or ConfigError, printed as one ``<prog>: error: ...`` line; 130 after Ctrl-C,
    printed as ``<prog>: <interrupted>``."""
    try:
        return run(argv)
    except SystemExit as e:
        return int(e.code or 0)
    except (RunError, ConfigError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return 130


def count(minimum: int):
    """An argparse type: an integer >= `minimum`, with the error naming what was expected."""
    what = {0: "a non-negative integer", 1: "a positive integer"}.get(minimum, f"an integer >= {minimum}")

    def parse(text: str) -> int:
        try:  # the config files' int parsing: "1e5" and "100_000" too
            value = coerce(text, int, "value")
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value
    return parse


def parse_set(items: list[str]) -> dict:
    """--set KEY=VALUE items as {"train": {...}, "agent": {...}, "distill": {...}}, each value typed
    by its field; distillation fields are named distill.<field>."""
    train, agent, distill = {}, {}, {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set {item!r}: expected KEY=VALUE")
        name = key[len("agent."):] if key.startswith("agent.") else key
        if name == "variant":
            raise UsageError("--set variant=...: pick a variant with --agent (it sets all the variant's fields)")
        if key.startswith("distill."):
            name = key[len("distill."):]
            if name not in DISTILL_TYPES:
                raise UsageError(f"--set {item!r}: unknown key {key!r}; valid distill keys: "
                                 f"{', '.join('distill.' + f for f in DISTILL_TYPES)}")
            types_, target = DISTILL_TYPES, distill
        elif name in AGENT_TYPES:
            types_, target = AGENT_TYPES, agent
        elif name in TRAIN_SETTABLE and not key.startswith("agent."):
            types_, target = TRAIN_TYPES, train
        else:
            raise UsageError(f"--set {item!r}: unknown key {key!r}; valid keys: agent fields "
                             f"{', '.join(f for f in AGENT_TYPES if f != 'variant')}; train fields "
                             f"{', '.join(TRAIN_SETTABLE)}; distill fields "
                             f"{', '.join('distill.' + f for f in DISTILL_TYPES)}")
        try:
            target[name] = coerce(value.strip(), types_[name], f"--set {key}")
        except ValueError as e:
            raise UsageError(str(e)) from None
    return {"train": train, "agent": agent, "distill": distill}
