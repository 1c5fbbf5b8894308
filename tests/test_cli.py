"""vtjax.cli's script helpers: exit statuses and the one-line messages of bad input."""

import pytest

from vtjax.cli import Parser, UsageError, count, script_main


def _script(argv):
    p = Parser(prog="toy.py")
    p.add_argument("--n", type=count(1), required=True)
    args = p.parse_args(argv)
    if args.n == 13:
        raise KeyboardInterrupt
    if args.n > 100:
        raise UsageError(f"--n {args.n}: at most 100")
    return 0


@pytest.mark.parametrize("argv, status, message", [
    (["--n", "3"], 0, ""),
    (["--help"], 0, None),
    (["--n", "0"], 2, "toy.py: error: argument --n: must be a positive integer"),
    (["--n", "500"], 2, "toy.py: error: --n 500: at most 100"),
    (["--n", "13"], 130, "toy.py: stopped"),
])
def test_script_main_exit_statuses_and_messages(argv, status, message, capsys):
    assert script_main("toy.py", _script, argv, interrupted="stopped") == status
    err = capsys.readouterr().err
    if message is not None:
        assert err.strip().startswith(message) if message else err == ""
        assert "Traceback" not in err and len(err.strip().splitlines()) <= 1


def test_a_config_the_library_refuses_is_one_line_and_exit_2(capsys):
    from vtjax.config import TrainConfig, validate

    def script(argv):
        validate(TrainConfig(task=argv[0]))
        return 0

    assert script_main("toy.py", script, ["kitchen"]) == 2
    err = capsys.readouterr().err
    assert err == "toy.py: error: unknown task 'kitchen'; valid tasks: tactile_reach, door, tactile_lift\n"
