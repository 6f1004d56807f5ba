"""The command lines' shared pieces: the dataset flags and one-line errors, and that each
feelworld command line uses them."""

import argparse

import pytest

from lerobot_feelworld import plan_cli
from lerobot_feelworld.cli_common import add_dataset_args, check_dataset_args, one_line_errors
from lerobot_feelworld.eval import cli, pretrain_tactile, train_decoder


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tool")
    add_dataset_args(p)
    return p


@pytest.mark.parametrize(
    "argv", [["--dataset-root", "d"], ["--repo-id", "me/d"], ["--repo-id", "r", "--dataset-root", "d"]]
)
def test_either_dataset_flag_is_enough(argv):
    p = _parser()
    args = p.parse_args(argv)
    check_dataset_args(p, args)
    assert (args.dataset_root, args.repo_id) != (None, None)


def test_no_dataset_flag_is_an_argparse_error(capsys):
    p = _parser()
    with pytest.raises(SystemExit) as e:
        check_dataset_args(p, p.parse_args([]))
    assert e.value.code == 2 and "tool: error: give --dataset-root or --repo-id" in capsys.readouterr().err


def test_listed_errors_become_one_line_and_others_pass():
    with pytest.raises(SystemExit) as e:
        with one_line_errors("feelworld-x", ValueError, KeyError):
            raise ValueError("bad --frame 7")
    assert e.value.code == "feelworld-x: bad --frame 7" and e.value.__cause__ is None
    assert e.value.__suppress_context__  # no traceback of the original error
    with pytest.raises(RuntimeError, match="a bug"):
        with one_line_errors("feelworld-x", ValueError):
            raise RuntimeError("a bug")


@pytest.mark.parametrize(
    "parse, required",
    [
        (cli.parse_args, ["--policy-path", "p", "--out", "o"]),
        (plan_cli.parse_args, ["--policy-path", "p", "--out", "o"]),
        (pretrain_tactile.parse_args, ["--out", "o"]),
        (train_decoder.parse_args, ["--policy-path", "p", "--out", "o"]),
    ],
)
def test_every_command_line_takes_the_dataset_flags(parse, required, capsys):
    args = parse([*required, "--dataset-root", "d", "--repo-id", "me/d"])
    assert (args.dataset_root, args.repo_id) == ("d", "me/d")
    with pytest.raises(SystemExit):
        parse(required)
    assert "give --dataset-root or --repo-id" in capsys.readouterr().err
