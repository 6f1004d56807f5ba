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


POLICY_PREFIX = "--policy."


def add_policy_override_help(p: argparse.ArgumentParser) -> None:
    """Document `--policy.<field>=<value>` (parsed by `policy_overrides`) in `--help`."""
    p.epilog = (
        (p.epilog + "\n\n" if p.epilog else "")
        + "Any field of the policy's config can be overridden with --policy.<field>=<value>, the names "
        "lerobot-train and lerobot-eval take (e.g. --policy.cem_samples=64 --policy.planner_cost=naive)."
    )


def parse_bool(text: str) -> bool:
    """A boolean flag's value as LeRobot's command lines write it: true or false (any case)."""
    if text.lower() not in ("true", "false"):
        raise ValueError(f"expected true or false, got {text!r}")
    return text.lower() == "true"


def policy_overrides(extra: list[str], config) -> dict:
    """`--policy.<field>=<value>` arguments -> {field: value}, each value parsed to the type of
    the config's current value (JSON for lists; true / false for booleans). An unknown flag or
    field, or a value of the wrong type, raises ValueError naming it."""
    import dataclasses
    import json

    names = {f.name for f in dataclasses.fields(config)}
    out = {}
    for arg in extra:
        if not arg.startswith(POLICY_PREFIX) or "=" not in arg:
            raise ValueError(f"unrecognised argument {arg!r} (policy settings are --policy.<field>=<value>)")
        name, _, text = arg[len(POLICY_PREFIX) :].partition("=")
        if name not in names:
            raise ValueError(f"--policy.{name}: the policy's config has no field {name!r}")
        current = getattr(config, name)
        try:
            if isinstance(current, bool):
                value = parse_bool(text)
            elif isinstance(current, int | float) and not isinstance(current, bool):
                value = type(current)(text)
            elif isinstance(current, str) or (current is None and not text.startswith(("[", "{"))):
                value = None if text.lower() in ("none", "null") else text
            else:
                value = json.loads(text)
        except ValueError as err:
            raise ValueError(f"--policy.{name}={text}: {err} (current value {current!r})") from None
        out[name] = value
    return out
