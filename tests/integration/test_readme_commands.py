"""README.md is the user's page: at most 300 lines, its links lead to files that exist, and every
command in its command blocks parses against the current command lines.

A `feelworld-*` argparse command (or `python -m <module>`) accepts a flag when its own `--help`
lists it (its `main(["--help"])`, run in process) or, for `--policy.<field>` overrides, when the
config the command overrides has that field. LeRobot's draccus commands (`lerobot-train`,
`lerobot-eval`, `lerobot-record`, `lerobot-rollout`, and `feelworld-record`, built the same way)
accept `--a.b.c` when the path walks their config dataclasses, choice fields (`--policy`,
`--env`, `--robot`, `--teleop`, `--strategy`) resolved by the command's own `--x.type=` (a
`--policy.path` checkpoint is a `feelworld` one)."""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import io
import re
import shlex
import tomllib
import types
import typing
from pathlib import Path

import draccus
import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
MAX_LINES = 300

# The config dataclass each draccus command parses (the annotation of its `parser.wrap()`ed main).
DRACCUS = {
    "lerobot-train": ("lerobot.configs.train", "TrainPipelineConfig"),
    "lerobot-eval": ("lerobot.configs.eval", "EvalPipelineConfig"),
    "lerobot-record": ("lerobot.scripts.lerobot_record", "RecordConfig"),
    "lerobot-rollout": ("lerobot.rollout.configs", "RolloutConfig"),
    "feelworld-record": ("dataset_tools.record", "FeelWorldRecordConfig"),
}
ALWAYS = {"--config_path", "--policy.path"}  # handled by LeRobot's parser before draccus
WRAPPERS = ("torchrun", "accelerate")


def command_blocks(text: str) -> list[str]:
    return re.findall(r"```(?:bash|sh|shell)\n(.*?)```", text, flags=re.S)


def commands(block: str) -> list[list[str]]:
    """The block's commands as token lists: comments dropped, continuation lines joined, split
    on `&&`, `;` and `|`, wrappers (`torchrun ... $(which lerobot-train)`) cut off."""
    joined = re.sub(r"\\\n", " ", block)
    out = []
    for line in joined.splitlines():
        line = re.sub(r"(^|\s)#.*$", "", line).replace("$(which lerobot-train)", "lerobot-train")
        for part in re.split(r"&&|;|\|", line):
            tokens = shlex.split(part)
            while tokens and re.fullmatch(r"[A-Z_][A-Z0-9_]*=\S*", tokens[0]):  # VAR=value prefixes
                tokens.pop(0)
            if tokens and tokens[0] in WRAPPERS:
                at = next((i for i, t in enumerate(tokens) if t.startswith(("lerobot-", "feelworld-"))), None)
                tokens = tokens[at:] if at is not None else []
            if tokens:
                out.append(tokens)
    return out


def flags(tokens: list[str]) -> list[str]:
    return [t.split("=", 1)[0] for t in tokens[1:] if t.startswith("--")]


def checked(tokens: list[str]) -> str | None:
    """The command's name where this test checks it, None for others (bash, pip, python -)."""
    head = tokens[0]
    if head.startswith(("feelworld-", "lerobot-")):
        return head
    if head in ("python", "python3") and len(tokens) > 2 and tokens[1] == "-m":
        return f"python -m {tokens[2]}"
    return None


def readme_commands() -> list[tuple[str, list[str]]]:
    found = []
    for block in command_blocks(README.read_text()):
        for tokens in commands(block):
            name = checked(tokens)
            if name is not None:
                found.append((name, tokens if not name.startswith("python -m") else [name, *tokens[3:]]))
    return found


# argparse commands: their --help, run in process
def entry_points() -> dict[str, str]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def help_text(name: str) -> str:
    if name.startswith("python -m "):
        module, func = name.removeprefix("python -m "), "main"
    else:
        module, _, func = entry_points()[name].partition(":")
    main = getattr(importlib.import_module(module), func)
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        with pytest.raises(SystemExit) as done:
            main(["--help"])
    assert done.value.code in (0, None), f"{name} --help exited with {done.value.code}"
    return out.getvalue()


def policy_fields(name: str) -> set[str]:
    """The fields `--policy.<field>` overrides of an argparse command set."""
    if name == "feelworld-oracle":
        from lerobot_feelworld.eval.protocol import Protocol

        return {f.name for f in dataclasses.fields(Protocol)}
    from lerobot_feelworld.configuration_feelworld import FeelWorldConfig

    return {f.name for f in dataclasses.fields(FeelWorldConfig)}


def argparse_problems(name: str, used: list[str]) -> list[str]:
    text = help_text(name)
    listed = set(re.findall(r"(?<![\w-])(--[A-Za-z][\w.-]*)", text))
    bad = []
    for flag in used:
        if flag in listed:
            continue
        field = flag.removeprefix("--policy.")
        if flag.startswith("--policy.") and "--policy." in text and field in policy_fields(name):
            continue
        bad.append(flag)
    return bad


# draccus commands: their config dataclasses
def _unwrap(t):
    """Optional[X] / X | None -> X (the first argument that is a class)."""
    if typing.get_origin(t) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(t) if a is not type(None)]
        classes = [a for a in args if isinstance(a, type)]
        return (classes or args)[0]
    return t


def _is_choice(t) -> bool:
    return isinstance(t, type) and issubclass(t, draccus.ChoiceRegistry)


def walk(cls, path: list[str], types_given: dict[str, str]) -> str | None:
    """None when `--<path>` is a field of `cls`, else why not."""
    t, seen = cls, []
    for part in path:
        t = _unwrap(t)
        if _is_choice(t):
            if part == "type":
                return None
            kind = types_given.get(".".join(seen))
            if kind is None:
                return f"--{'.'.join(seen)} needs --{'.'.join(seen)}.type=... in the same command"
            try:
                t = t.get_choice_class(kind)
            except (KeyError, ValueError) as e:
                return f"--{'.'.join(seen)}.type={kind} is not registered ({e})"
        if not dataclasses.is_dataclass(t):
            return f"--{'.'.join(seen)} is not a config group (it is {t})"
        hints = typing.get_type_hints(t)
        if part not in hints or part not in {f.name for f in dataclasses.fields(t)}:
            return f"{t.__name__} has no field {part!r}"
        t, seen = hints[part], [*seen, part]
    return None


def draccus_problems(name: str, tokens: list[str]) -> list[str]:
    import lerobot_policy_feelworld  # noqa: F401  (registers the policies, env, robot, teleoperators)

    module, cls_name = DRACCUS[name]
    cls = getattr(importlib.import_module(module), cls_name)
    given = {}
    for t in tokens[1:]:
        key, _, value = t.partition("=")
        if key.endswith(".type") and key.startswith("--"):
            given[key[2:].removesuffix(".type")] = value
    if any(t.startswith("--policy.path") for t in tokens) and "policy" not in given:
        given["policy"] = "feelworld"
    bad = []
    for flag in flags(tokens):
        if flag in ALWAYS:
            continue
        why = walk(cls, flag[2:].split("."), given)
        if why is not None:
            bad.append(f"{flag}: {why}")
    return bad


def problems(name: str, tokens: list[str]) -> list[str]:
    if name in DRACCUS:
        return draccus_problems(name, tokens)
    if name.startswith("feelworld-") and name not in entry_points():
        return [f"{name} is not a command of this project (pyproject's [project.scripts])"]
    if name.startswith("lerobot-"):
        return [f"{name}: this test does not know its config (add it to DRACCUS)"]
    return argparse_problems(name, flags(tokens))


COMMANDS = readme_commands()


def test_the_readme_is_a_users_page():
    lines = README.read_text().splitlines()
    assert len(lines) <= MAX_LINES, (
        f"README.md has {len(lines)} lines (at most {MAX_LINES}: move detail to docs/)"
    )
    assert "bash scripts/demo.sh" in lines[5] or any(
        line.startswith("bash scripts/demo.sh") for line in lines[:12]
    )
    assert any(line.startswith("bash scripts/test.sh") for line in lines[:12])
    names = {name for name, _ in COMMANDS}
    for path in (
        "lerobot-train",
        "lerobot-eval",
        "feelworld-convert",
        "feelworld-plan",
        "feelworld-closed-loop",
    ):
        assert path in names, f"the README shows no {path} command"


def test_the_readmes_links_lead_to_files():
    text = README.read_text()
    targets = [t for t in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text) if "://" not in t]
    inside = [
        t for t in targets if (README.parent / t).resolve().is_relative_to(ROOT)
    ]  # the paper is outside
    assert len(inside) >= 10
    missing = [t for t in inside if not (README.parent / t).exists()]
    assert missing == []


@pytest.mark.parametrize(("name", "tokens"), COMMANDS, ids=[f"{n}-{i}" for i, (n, _) in enumerate(COMMANDS)])
def test_every_readme_command_parses(name, tokens):
    assert problems(name, tokens) == [], " ".join(tokens)


def test_the_check_finds_a_wrong_flag():
    """The checks themselves: a misspelt or misplaced flag of each kind is reported."""
    assert draccus_problems(
        "lerobot-train", ["lerobot-train", "--policy.type=feelworld", "--policy.cem_sample=3"]
    )
    assert draccus_problems(
        "lerobot-eval", ["lerobot-eval", "--policy.path=X", "--env.type=imeta_y1_sim", "--env.tsk=chip"]
    )
    assert draccus_problems("lerobot-eval", ["lerobot-eval", "--env.task=chip"])  # no --env.type
    assert not draccus_problems("lerobot-eval", ["lerobot-eval", "--policy.path=X", "--policy.cem_samples=3"])
    assert argparse_problems("feelworld-convert", ["--raw-dirs"]) == ["--raw-dirs"]
    assert argparse_problems("feelworld-plan", ["--policy.cem_samples", "--policy.no_such_field"]) == [
        "--policy.no_such_field"
    ]
    assert commands("a --x=1 \\\n  --y 2  # note\nb | c && d") == [
        ["a", "--x=1", "--y", "2"],
        ["b"],
        ["c"],
        ["d"],
    ]
