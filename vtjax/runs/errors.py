"""The library's own error for runs it cannot start or continue, apart from the scripts' errors.

    try:
        loop.run(cfg, out)
    except RunError as e:      # a folder that holds files, a resume that does not fit, no memory
        print(e)

`vtjax.config.ConfigError` is for configs and arguments; `vtjax.cli.UsageError`, a RunError,
for a script's bad flags. The scripts print either as one line and exit with status 2.
"""


class RunError(Exception):
    """A run that cannot start or continue as asked: the message says why and what would work."""


__all__ = ["RunError"]
