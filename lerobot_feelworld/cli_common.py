"""What the package's command lines share: the dataset flags, console logging and one-line errors.

Bad input on the command line ends in one line naming the tool and the problem, not a traceback
(`one_line_errors`); everything else still raises as usual.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterator
from contextlib import contextmanager


def add_dataset_args(p: argparse.ArgumentParser) -> None:
    """`--dataset-root` and `--repo-id`, the two ways to name a LeRobot dataset."""
    p.add_argument("--dataset-root", help="local LeRobot dataset folder")
    p.add_argument("--repo-id", help="dataset repo id (with --dataset-root, the id recorded for it)")


def check_dataset_args(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """At least one of `--dataset-root` and `--repo-id` (an argparse error otherwise)."""
    if args.dataset_root is None and args.repo_id is None:
        p.error("give --dataset-root or --repo-id")


def log_to_console(level: int = logging.INFO) -> None:
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


@contextmanager
def one_line_errors(prefix: str, *errors: type[BaseException]) -> Iterator[None]:
    """Turn the listed exceptions into `SystemExit("<prefix>: <message>")`: one line, no traceback."""
    try:
        yield
    except errors as e:
        raise SystemExit(f"{prefix}: {e}") from None
