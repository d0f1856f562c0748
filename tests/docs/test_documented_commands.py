"""Every command the pages show runs as written, at a tiny budget: README.md and every page under docs/.

The commands are read from the pages (fenced ``bash``/``sh``/``python`` blocks, and commands written inline in
prose), shrunk through one table (:data:`TINY`), and run from a copy of the repository in ``tmp_path``, as a user
runs them from its root: console scripts from this interpreter's ``bin``, outputs in the copy. A command the table
cannot shrink fails the accounting test unless :data:`NOT_RUN` lists it with the reason and its tiny form.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import shlex
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from experiments.reproduce import UPDATES_FIGURES

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def pages() -> list[Path]:
    """:return: the pages whose commands run here: README.md and every Markdown page under docs/, found anew"""
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("**/*.md"))]


# ---------------------------------------------------------------------------------------------------------------
# The one table: how a documented command is shrunk.
# ---------------------------------------------------------------------------------------------------------------

#: An option that sets no budget: run as the page writes it. Output folders (``--out``, ``-f``, ``-tb``, ``-o``)
#: are kept too: they are relative, and the commands run in a copy of the repository inside ``tmp_path``.
KEEP = object()
#: A flag the tiny run adds (``--quick``).
FLAG = object()
#: The port of the Ray head the test starts (a free one, found when the run begins).
FREE_PORT = object()
#: An output folder, kept unless it is under docs/: there the tiny run writes under runs/pages/ instead, so that
#: it leaves the kept runs alone that other blocks read (e.g. RESULTS' confidence intervals).
SCRATCH = object()

#: ``sb3-wp reproduce FIG``: a figure's quick run at the fewest seeds (or Monte Carlo samples per point) it takes;
#: the quick run's own are sized to resolve its claims, which this test does not read.
REPRODUCE = {
    "--quick": FLAG,
    "--seeds": "2",
    **dict.fromkeys(("--workers", "--out", "--resume", "--noise-std", "--evaluator", "--strict", "--cluster"), KEEP),
}

#: Command (its first words, after ``nice -n N`` and ``.venv/bin/``) -> option -> the value it runs with here
#: (added where the page leaves the option to its default), or KEEP. An option a page gives that its command's
#: entry does not list fails the accounting test: every budget is set here. ``"python"`` holds the parameters of
#: the library's functions that Python code on the pages calls (blocks, ``python -c``, ``python -``), capped
#: while it runs: counts at most the value (one update: training stops at the first update boundary), sequences
#: of ``seeds`` and ``amplitudes`` their first elements, ``quick`` forced.
TINY: dict[str, dict] = {
    "sb3-wp train": {
        "-n": "1000",
        "--eval-freq": "300",
        "--n-trials": "2",
        "--n-evaluations": "1",
        "--eval-episodes": "1",
        # One seed per trial: the multi-seed objective has its own tests; here the pages' commands only run.
        "--n-trial-seeds": "1",
        **dict.fromkeys(("--env", "--algo", "-tb", "-f", "--seed", "-params", "-optimize", "--no-optim-plots"), KEEP),
        # A study's journal and name: the trials are added to the copy's journal, at the budgets above.
        **dict.fromkeys(("--num-threads", "--eval-env-kwargs", "--storage", "--study-name"), KEEP),
    },
    "sb3-wp enjoy": {"-n": "100", "--env": KEEP, "--no-render": KEEP},
    # A rolling window of 2 training episodes: a tiny run has fewer than the default 10.
    "sb3-wp plot": {"-w": "2", **dict.fromkeys(("--env", "-y", "-o"), KEEP)},
    "sb3-wp compare": {
        "--seeds": "1",
        "--budget": "1000",
        "--n-evals": "1",
        "--eval-episodes": "1",
        "--out": SCRATCH,
        **dict.fromkeys(("--env", "--algos", "--workers", "--resume", "--evaluator", "--cluster"), KEEP),
    },
    "sb3-wp reproduce": REPRODUCE,
    # The figures that train WP on an env: one update per run.
    **{f"sb3-wp reproduce {figure}": {**REPRODUCE, "--updates": "1"} for figure in UPDATES_FIGURES},
    # Two updates: the demo's SNR panel plots the standard error of a window, which one update does not have.
    "sb3-wp demo": {"--timesteps": "6800", "--out": KEEP, "--n-threads": KEEP},
    "sb3-wp bench": {"--": KEEP},  # only the tiny form of NOT_RUN's, which names its benchmark
    "python -m benchmarks.throughput": {"--repeats": "1", "--steps": "800", "--cartpole-steps": "3400"},
    "python -m benchmarks.reshape": {
        "--repeats": "1",
        "--solver-repeats": "1",
        "--slsqp-max": "10",
        "--bowl-steps": "90",
        "--cartpole-steps": "3400",
    },
    "python -m benchmarks.envs": {"--repeats": "1", "--steps": "20"},
    "python -m benchmarks.batch": {"--repeats": "1", "--steps": "16000", "--cartpole-steps": "340"},
    "python -m benchmarks.barycentric": {"--repeats": "1", "--calls": "2"},
    "python -m benchmarks.plate": {"--repeats": "1", "--candidates": "2"},
    "python -m benchmarks.demo": {"--repeats": "1", "--timesteps": "3400"},
    "python -m benchmarks.snr_estimators": {"--seeds": "2", "--updates": "20"},
    # The page's two commands share the entry: the main run ignores the driver sweep's lists, the sweep the rest.
    "python -m benchmarks.ray": {
        "--repeats": "1",
        "--updates": "2",
        "--study-repeats": "1",
        "--study-runs": "1",
        "--study-updates": "1",
        "--driver-scaling": KEEP,
        "--workers-list": "1,2",
        "--candidates-list": "10,20",
    },
    # One env, one seed, one update of each variant (ARS's included), one evaluation episode.
    "python -m experiments.defaults": {
        "--envs": "Hopper-v5",
        "--seeds": "1",
        "--timesteps": "1",
        "--eval-episodes": "1",
        **dict.fromkeys(("--out", "--variants", "--resume"), KEEP),
    },
    # The dashboard's fixed port would collide with any other Ray on the machine.
    "ray start": {"--head": KEEP, "--port": FREE_PORT, "--num-cpus": "3", "--include-dashboard": "false"},
    "ray get-auth-token": {},
    "make lint": {"-o": [".venv/.installed", ".venv/.installed-dev"]},
    "make -n test": {},
    "make -n demo": {},
    "mkdir": {"-p": KEEP},
    "awk": {"-F,": KEEP},
    "tensorboard": {"--inspect": FLAG, "--logdir": KEEP},
    "python": {
        "total_timesteps": 1,
        "timesteps": 1,
        "n_updates": 1,
        "seeds": 2,
        "amplitudes": 2,
        "n_samples": 4000,
        "quick": True,
    },
}

#: Commands that cannot run here as written, with the reason, and the tiny form that runs in their place (None:
#: nothing runs, the reason says why).
NOT_RUN: dict[str, tuple[str, str | None]] = {
    "make test": ("the whole suite, this test included", "make -n test"),
    "make demo": ("1 M env steps, after building .venv", "sb3-wp demo --out runs/demo --timesteps 6800"),
    "make demo TORCH='torch<2.14'": ("installs another torch build into .venv", "make -n demo TORCH='torch<2.14'"),
    "make mutation": ("hours of mutation testing on 2 cores", None),
    "python3 -m venv .venv": ("the first step of installing torch by hand, which needs download.pytorch.org", None),
    ".venv/bin/pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu": (
        "downloads torch from download.pytorch.org",
        None,
    ),
    ".venv/bin/pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cu126": (
        "downloads a CUDA build of torch from download.pytorch.org",
        None,
    ),
    'pip install "sb3_wp[ray]"': ("installs from the package index; the suite runs with the extra installed", None),
    ".venv/bin/sb3-wp bench": (
        "every benchmark at its full budget; each one's own command on docs/BENCHMARKS.md runs here",
        "sb3-wp bench barycentric -- --repeats 1 --calls 2",
    ),
    "RAY_AUTH_TOKEN=TOKEN ray start --address=HEAD_IP:6379": (
        "a second machine joining the head: the cluster commands run on the head alone, started by this test",
        None,
    ),
    "ray stop": (
        "stops every Ray process of the machine, other users' too; the test stops the head it started by its "
        "processes' ids",
        None,
    ),
    "tensorboard --logdir runs/demo/tb": (
        "a server that runs until stopped",
        "tensorboard --inspect --logdir runs/demo/tb",
    ),
    (
        "python -m benchmarks.batch --repeats 5 --steps 32000 --cartpole-steps 34000 --demo-before dc62cd4"
        " --demo-repeats 3"
    ): (
        "times the whole demo three times at an older commit, which needs the repository's git history",
        "python -m benchmarks.batch --repeats 1 --steps 16000 --cartpole-steps 340",
    ),
    "python -m benchmarks.mutation --list-survivors": ("needs the mutation extra (mutmut) and a mutation run", None),
    "python -m benchmarks.mutation snr --recheck": ("a mutation run: 37 min for snr.py", None),
    "python -m benchmarks.mutation distributions": ("a mutation run: minutes for one module", None),
    "python -m benchmarks.mutation ray_workers": ("a mutation run: hours for the Ray back-end", None),
    "python bowl_core.py": ("the Python block below it, saved as a file; the block runs", None),
}

#: Reading the output of an earlier command: the consumer (a text it contains) waits for the producer's group.
READS = {
    "runs/demo/": "sb3-wp demo --out runs/demo",
    "runs/compare_plate10/": "--out runs/compare_plate10",
    "runs/reshape_grid/reshape-runs": "reshape-duel",
}

#: Commands that rewrite a file they share (the benchmarks rewrite their section of docs/BENCHMARKS.md): their
#: groups run one after another.
SHARED_WRITERS = ("python -m benchmarks.", "sb3-wp bench")

#: What a command says it writes: a pattern of its text -> the files it must leave (``{0}``: the pattern's group;
#: ``{env}``: the env id as it names files).
OUTPUTS = [
    (r"sb3-wp demo --out (\S+)", ["{0}/model.zip", "{0}/learning_curve.png", "{0}/tb/WeightPerturbation_1"]),
    # The zoo logs a run under a folder named after its env (its id with - for /).
    (r"sb3-wp train --env (?P<env>\S+) -tb (\S+) --seed 0\b", ["{1}/{env}/WeightPerturbation_1"]),
    (r"sb3-wp plot .* -o (\S+)", ["{0}"]),
    (
        r"sb3-wp compare --env (?P<env>\S+) .*--out (\S+)",
        ["{1}/compare_{env}.png", "{1}/compare_{env}.md", "{1}/compare_{env}.json"],
    ),
    (r"sb3-wp reproduce (\S+) .*--out (\S+)", ["{1}/{0}.png", "{1}/{0}.csv", "{1}/{0}.json"]),
    (r"open\('([^']+)', ?'w'\)", ["{0}"]),
    (r"plot_studies\(.*'([^']+\.png)'\)", ["{0}"]),
    (r"\.save\(\"([^\"]+)\"\)", ["{0}.zip"]),
    (r"python -m benchmarks\.(\w+)", ["benchmarks/results/{0}.json"]),
]


# ---------------------------------------------------------------------------------------------------------------
# Reading the pages
# ---------------------------------------------------------------------------------------------------------------

SHELL_LANGUAGES = ("bash", "sh")
#: Fenced blocks that hold data or output, not commands.
DATA_LANGUAGES = ("text", "yaml", "json", "toml", "console")
#: How a command written in prose starts.
INLINE_COMMAND = re.compile(r"^(sb3-wp|python3?|make|nice|awk|ray|tensorboard|pip|mkdir|\.venv/bin/)(\s|$)")


@dataclass(frozen=True)
class Command:
    """One command as a page writes it, and where."""

    page: str
    line: int
    text: str
    #: "shell" (a shell command line) or "python" (a Python block)
    kind: str
    #: the fenced block it belongs to (commands of one block run in order, in one group); None for prose
    block: int | None = None

    @property
    def where(self) -> str:
        return f"{self.page}:{self.line}"


def shell_commands(block: str) -> list[tuple[int, str]]:
    """:return: the commands of a shell block with their line offsets: continuations, quotes and heredocs joined"""
    commands, lines, index = [], block.splitlines(), 0
    while index < len(lines):
        start, text = index, lines[index]
        heredoc = re.search(r"<<-?'?(\w+)'?", text)
        while True:
            if heredoc:
                while lines[index].strip() != heredoc.group(1):
                    index += 1
                    text += "\n" + lines[index]
                break
            if text.endswith("\\"):
                index += 1
                text = text[:-1] + " " + lines[index].strip()
                continue
            try:
                shlex.split(text, comments=True)
                break
            except ValueError:  # an open quote: the command goes on
                index += 1
                text += "\n" + lines[index]
        index += 1
        if "\n" in text or shlex.split(text, comments=True):  # not a comment or a blank line
            commands.append((start, text))
    return commands


def commands_of(path: Path) -> list[Command]:
    """:return: every command of a page, in page order; raises on a fenced block of a language not known here"""
    text, page = path.read_text(), str(path.relative_to(ROOT))
    found = []
    fences = list(re.finditer(r"^```(\S*)\n(.*?)^```", text, re.M | re.S))
    for number, fence in enumerate(fences):
        line = text[: fence.start()].count("\n") + 2
        language, body = fence.group(1), fence.group(2)
        if language in SHELL_LANGUAGES:
            found += [
                Command(page, line + offset, command, "shell", number) for offset, command in shell_commands(body)
            ]
        elif language == "python":
            found.append(Command(page, line, body, "python", number))
        elif language not in DATA_LANGUAGES:
            raise ValueError(f"{page}:{line - 1}: a fenced block of language {language!r}; tag it bash, sh or python")
    prose = re.sub(r"^```.*?^```", lambda fence: "\n" * fence.group(0).count("\n"), text, flags=re.M | re.S)
    for span in re.finditer(r"`([^`\n]+)`", prose):
        if INLINE_COMMAND.match(span.group(1)):
            found.append(Command(page, prose[: span.start()].count("\n") + 1, span.group(1), "shell"))
    return found


def is_mention(command: Command) -> bool:
    """
    A command named in prose rather than given: a program, subcommand or target without options (``make``,
    ``ray start``, ``sb3-wp reproduce fig2``), one option of a subcommand that needs ``--env`` named without
    it (``sb3-wp train -optimize``), a synopsis with placeholders (``sb3-wp reproduce FIG [--quick]``), or a
    prefix (``nice -n 10``).
    """
    if command.block is not None:
        return False
    words = shlex.split(command.text)
    options = [word for word in words if word.startswith("-")]
    if not options or any(re.fullmatch(r"[A-Z][A-Z_]*|\[.*", word) for word in words):
        return True
    if words[0] == "nice":
        return len(words) <= 3
    return words[0] == "sb3-wp" and words[1] in ("train", "compare", "enjoy", "plot") and "--env" not in options


def uncommented(text: str) -> str:
    """:return: a one-line command without its trailing ``# comment`` (multi-line commands as they are)"""
    match = re.match(r"(.*?)\s+#\s.*$", text)
    if "\n" in text or not match:
        return text
    try:
        shlex.split(match.group(1))
    except ValueError:  # the ``#`` is inside quotes
        return text
    return match.group(1)


# ---------------------------------------------------------------------------------------------------------------
# Shrinking
# ---------------------------------------------------------------------------------------------------------------


class NotShrinkable(ValueError):
    """A command whose program or option :data:`TINY` has no entry for."""


def program_of(words: list[str]) -> tuple[list[str], str, list[str]]:
    """:return: the words before the program (``nice -n N``), the table's key of the program, and its arguments"""
    head = words[:3] if words[:1] == ["nice"] else []
    words = [word.removeprefix(".venv/bin/") for word in words[len(head) :]]
    for size in (3, 2, 1):
        key = " ".join(words[:size])
        if key in TINY:
            return head, key, words[size:]
    raise NotShrinkable(f"no entry in TINY for {' '.join(words[:3])!r}")


def options_of(arguments: list[str]) -> list[tuple[str, list[str]]]:
    """:return: (option, its values) in order; the words before the first option come as ("", words)"""
    parsed: list[tuple[str, list[str]]] = [("", [])]
    for word in arguments:
        if parsed[-1][0] == "--":  # the rest belongs to the command that "--" passes it on to
            parsed[-1][1].append(word)
        elif word.startswith("-") and not re.fullmatch(r"-[\d.]+", word):
            option, _, value = word.partition("=")
            parsed.append((option, [value] if value else []))
        else:
            parsed[-1][1].append(word)
    return parsed


def shrink(text: str, port: int = 0) -> str:
    """:return: the command line of ``text`` at the table's budget; raises NotShrinkable if it cannot say how"""
    words = shlex.split(text, comments=True)
    if re.fullmatch(r"python3? -c|python3? -", " ".join(words[:2])):
        return text  # Python code: shrunk while it runs, by the parameters of TINY["python"]
    head, key, arguments = program_of(words)
    table, parsed = TINY[key], options_of(arguments)
    unknown = [option for option, _ in parsed[1:] if option not in table]
    if unknown:
        raise NotShrinkable(f"TINY[{key!r}] does not say what to do with {unknown}")
    if all(setting is KEEP for setting in table.values()):
        return uncommented(text)  # nothing to shrink: as written, globs and quotes untouched
    shrunk = list(parsed[0][1])
    for option, values in parsed[1:]:
        if table[option] is KEEP:
            shrunk += [option, *values]
        elif table[option] is SCRATCH:
            shrunk += [option, *(f"runs/pages/{value}" if value.startswith("docs/") else value for value in values)]
    for option, setting in table.items():
        if setting is FLAG:
            shrunk.append(option)
        elif setting is FREE_PORT:
            shrunk.append(f"{option}={port}")
        elif isinstance(setting, list):
            shrunk += [word for value in setting for word in (option, value)]
        elif setting is not KEEP and setting is not SCRATCH:
            shrunk += [option, setting]
    return shlex.join([*head, *key.split(), *shrunk])


#: Loaded through PYTHONPATH by the Python code of the pages: caps the parameters of TINY["python"] in the
#: library's functions, by name, as their modules load (callers that import the names get the capped ones).
SHIM = r"""
import functools, importlib.abc, importlib.util, inspect, json, os, sys

CAPS = json.loads(os.environ["DOCUMENTED_COMMANDS_CAPS"])
MODULES = {
    "sb3_wp.algorithm": ["WeightPerturbation.learn"],
    "stable_baselines3.common.on_policy_algorithm": ["OnPolicyAlgorithm.learn"],
    "sb3_contrib.ars.ars": ["ARS.learn"],
    "experiments.swingup": None,
    "experiments.plate": None,
    "experiments.fig4": None,
    "experiments.figures": ["RunOptions.__init__"],
}


def cap(name, value):
    limit = CAPS[name]
    if isinstance(limit, bool):
        return limit
    if value is None or isinstance(value, int):
        return value if value is None else min(value, limit)
    return value[:limit] if hasattr(value, "__getitem__") else list(value)[:limit]


def capped(function):
    signature = inspect.signature(function)
    names = [name for name in signature.parameters if name in CAPS]
    if not names:
        return function

    @functools.wraps(function)
    def call(*args, **kwargs):
        try:
            bound = signature.bind(*args, **kwargs)
        except TypeError:
            return function(*args, **kwargs)  # the function's own error
        bound.apply_defaults()
        for name in names:
            bound.arguments[name] = cap(name, bound.arguments[name])
        return function(*bound.args, **bound.kwargs)

    return call


def patch(module):
    names = MODULES[module.__name__]
    if names is None:
        names = [n for n, v in vars(module).items() if inspect.isfunction(v) and v.__module__ == module.__name__]
    for name in names:
        owner, _, attribute = name.rpartition(".")
        target = getattr(module, owner) if owner else module
        setattr(target, attribute, capped(getattr(target, attribute)))


class Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name not in MODULES:
            return None
        sys.meta_path.remove(self)
        try:
            spec = importlib.util.find_spec(name)
        finally:
            sys.meta_path.insert(0, self)
        execute = spec.loader.exec_module

        def exec_module(module):
            execute(module)
            patch(module)

        spec.loader.exec_module = exec_module
        return spec


sys.meta_path.insert(0, Finder())
"""


# ---------------------------------------------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------------------------------------------


@dataclass
class Group:
    """Commands that run in order, in one process after another (the commands of one fenced block)."""

    commands: list[tuple[Command, str]] = field(default_factory=list)
    after: set[int] = field(default_factory=set)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def plan(port: int) -> tuple[list[Group], list[str]]:
    """:return: the groups to run (identical shrunk commands once), and the problems of commands not accounted for"""
    groups: dict[object, Group] = {}
    seen: dict[str, int] = {}
    problems = []
    for path in pages():
        for command in commands_of(path):
            text = uncommented(command.text) if command.kind == "shell" else command.text
            if command.kind == "shell" and text in NOT_RUN:
                tiny = NOT_RUN[text][1]
                if tiny is None:
                    continue
                text = tiny
            elif command.kind == "shell" and is_mention(command):
                continue
            try:
                runs = shrink(text, port) if command.kind == "shell" else text
            except NotShrinkable as error:
                problems.append(f"{command.where}: {command.text!r}: {error}")
                continue
            if runs in seen:
                continue
            key = (command.page, command.block) if command.block is not None else (command.page, command.line)
            group = groups.setdefault(key, Group())
            seen[runs] = len(groups) - 1
            group.commands.append((command, runs))
    ordered = list(groups.values())
    for index, group in enumerate(ordered):
        for consumer, producer in READS.items():
            if any(consumer in runs and producer not in runs for _, runs in group.commands):
                group.after |= {
                    other
                    for other, candidate in enumerate(ordered[:index])
                    if any(producer in runs for _, runs in candidate.commands)
                }
    writers = [
        index
        for index, group in enumerate(ordered)
        if any(writer in runs for _, runs in group.commands for writer in SHARED_WRITERS)
    ]
    for earlier, later in itertools.pairwise(writers):
        ordered[later].after.add(earlier)
    return ordered, problems


def expected_outputs(runs: str) -> list[str]:
    files = []
    for pattern, templates in OUTPUTS:
        for match in re.finditer(pattern, runs):
            # An env id names its files with "-" for "/" (compare_sb3_wp-CartPoleSwingUp-v0.json).
            named = {name: value.replace("/", "-") for name, value in match.groupdict().items()}
            files += [template.format(*match.groups(), **named) for template in templates]
    return files


def make_work_dir(work: Path) -> None:
    """A copy of the repository to run the commands in: its pages and benchmarks, and nothing they would overwrite."""
    work.mkdir()
    shutil.copytree(ROOT / "benchmarks", work / "benchmarks", ignore=shutil.ignore_patterns("results", "__pycache__"))
    (work / "docs" / "figures").mkdir(parents=True)
    for page in (ROOT / "docs").glob("*.md"):
        shutil.copy(page, work / "docs" / page.name)
    for name in ("README.md", "Makefile", "pyproject.toml"):
        shutil.copy(ROOT / name, work / name)
    for name in ("sb3_wp", "experiments", "zoo_configs", "tests"):
        (work / name).symlink_to(ROOT / name)
    # The Makefile's venv is the one running this suite; its install targets are up to date by then.
    (work / ".venv").symlink_to(BIN.parent)


def run_environment(tmp: Path, ray_dir: Path) -> dict[str, str]:
    shim = tmp / "shim"
    shim.mkdir()
    (shim / "sitecustomize.py").write_text(SHIM)
    return {
        **os.environ,
        "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}",
        "MPLBACKEND": "Agg",
        "RAY_TMPDIR": str(ray_dir),
        "DOCUMENTED_COMMANDS_CAPS": json.dumps(TINY["python"]),
        "DOCUMENTED_COMMANDS_SHIM": str(shim),
    }


def run_one(command: Command, runs: str, work: Path, environment: dict[str, str]) -> str | None:
    """:return: why the command failed, or None"""
    python = command.kind == "python" or re.match(r"python3? (-c|-\s)", runs)
    env = dict(environment)
    if python:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [env["DOCUMENTED_COMMANDS_SHIM"], env.get("PYTHONPATH")]))
    argv = [sys.executable, "-c", runs] if command.kind == "python" else ["bash", "-c", runs]
    started = time.perf_counter()
    result = subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - started
    print(f"{seconds:6.1f} s  rc={result.returncode}  {command.where}  {runs[:150]!r}", flush=True)
    if result.returncode != 0:
        tail = "\n".join((result.stderr or result.stdout).strip().splitlines()[-6:])
        return f"{command.where}: exit {result.returncode}: {runs[:300]}\n{tail}"
    missing = [name for name in expected_outputs(runs) if not (work / name).exists()]
    if missing:
        return f"{command.where}: exit 0 but wrote no {missing}: {runs[:300]}"
    return None


def stop_head(ray_dir: Path) -> None:
    """Stop the Ray processes this test started: those whose command line names their temporary folder."""

    def mine() -> list[int]:
        pids = []
        for entry in Path("/proc").iterdir():
            try:
                if entry.name.isdigit() and str(ray_dir).encode() in (entry / "cmdline").read_bytes():
                    pids.append(int(entry.name))
            except OSError:  # the process ended meanwhile
                continue
        return pids

    for signal in (15, 15, 9):
        pids = mine()
        for pid in pids:
            try:
                os.kill(pid, signal)
            except ProcessLookupError:
                continue
        deadline = time.monotonic() + 10
        while mine() and time.monotonic() < deadline:
            time.sleep(0.5)


def waiting_for(groups: list[Group], index: int) -> set[int]:
    """:return: the groups that wait for group ``index``, directly or through others"""
    found: set[int] = set()
    frontier = {index}
    while frontier:
        frontier = {other for other, group in enumerate(groups) if group.after & frontier} - found
        found |= frontier
    return found


def run_groups(groups: list[Group], work: Path, environment: dict[str, str], cluster: Path, port: int) -> list[str]:
    """
    Run the groups, two at a time, each after the groups whose outputs it reads. Of the groups ready to run,
    those that more groups wait for start first, then those of more commands: a chain (the benchmarks, one after
    another) or a long block then runs beside the other groups instead of alone after them.

    :param cluster: Ray's temporary folder for the group that starts a Ray head (the others use their own)
    :param port: the head's port: the commands after ``ray start`` in its group join it there
    :return: why each failed command failed
    """
    failures: list[str] = []
    done: set[int] = set()
    running: dict[int, threading.Thread] = {}
    lock = threading.Lock()

    def run_group(index: int) -> None:
        env = dict(environment)
        for command, runs in groups[index].commands:
            if runs.startswith("ray start"):
                env["RAY_TMPDIR"] = str(cluster)
            problem = run_one(command, runs, work, env)
            if runs.startswith("ray start") and not problem:
                env["RAY_ADDRESS"] = f"127.0.0.1:{port}"
            if problem:
                with lock:
                    failures.append(problem)
        if "RAY_ADDRESS" in env:  # the page's ``ray stop``, on the head of this group only (see NOT_RUN)
            stop_head(cluster)

    pending = sorted(
        range(len(groups)), key=lambda index: (-len(waiting_for(groups, index)), -len(groups[index].commands))
    )
    while pending or running:
        for index, thread in list(running.items()):
            if not thread.is_alive():
                done.add(index)
                del running[index]
        for index in list(pending):
            if len(running) < 2 and groups[index].after <= done:
                pending.remove(index)
                running[index] = threading.Thread(target=run_group, args=(index,))
                running[index].start()
        time.sleep(0.2)
    return failures


# ---------------------------------------------------------------------------------------------------------------
# Tests
# ---------------------------------------------------------------------------------------------------------------


def test_every_command_on_the_pages_is_accounted_for():
    groups, problems = plan(port=1)
    assert not problems, "commands the table cannot shrink and NOT_RUN does not list:\n" + "\n".join(problems)
    listed = {uncommented(command.text) for path in pages() for command in commands_of(path)}
    stale = sorted(set(NOT_RUN) - listed)
    assert not stale, f"NOT_RUN lists commands no page has any more: {stale}"
    assert sum(len(group.commands) for group in groups) > 40


def test_a_page_command_the_table_cannot_shrink_is_reported(tmp_path, monkeypatch):
    page = tmp_path / "docs" / "NEW.md"
    page.parent.mkdir()
    page.write_text("Run `sb3-wp compare --env Hopper-v5 --n-envs 64` and\n\n```bash\nfly --high\n```\n")
    monkeypatch.setattr(sys.modules[__name__], "pages", lambda: [page])
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    _, problems = plan(port=1)
    assert problems == [
        "docs/NEW.md:4: 'fly --high': no entry in TINY for 'fly --high'",
        "docs/NEW.md:1: 'sb3-wp compare --env Hopper-v5 --n-envs 64': TINY['sb3-wp compare'] does not say what to "
        "do with ['--n-envs']",
    ]


def test_shell_blocks_join_continuations_quotes_and_heredocs():
    block = (
        "a --x \\\n    --y\npython -c \"\nprint(1)\n\" 1 3  # odd seeds\n\n# a comment\npython - <<'PY'\nx = 1\nPY\n"
    )
    assert shell_commands(block) == [
        (0, "a --x  --y"),
        (2, 'python -c "\nprint(1)\n" 1 3  # odd seeds'),
        (7, "python - <<'PY'\nx = 1\nPY"),
    ]


def test_shrinking_sets_every_budget_and_keeps_the_rest():
    assert shrink("sb3-wp compare --env sb3_wp/FlappingPlate-v0 --seeds 10 --workers 1 --out runs/x") == (
        "sb3-wp compare --env sb3_wp/FlappingPlate-v0 --workers 1 --out runs/x --seeds 1 --budget 1000 "
        "--n-evals 1 --eval-episodes 1"
    )
    assert shrink("nice -n 10 .venv/bin/sb3-wp reproduce fig4 --workers 2 --out runs/p") == (
        "nice -n 10 sb3-wp reproduce fig4 --workers 2 --out runs/p --quick --seeds 2 --updates 1"
    )
    assert shrink("sb3-wp reproduce fig3 --seeds 500 --out runs/f") == (
        "sb3-wp reproduce fig3 --out runs/f --quick --seeds 2"
    )
    assert shrink("sb3-wp compare --env Hopper-v5 --out docs/figures/standard/Hopper-v5/ppo") == (
        "sb3-wp compare --env Hopper-v5 --out runs/pages/docs/figures/standard/Hopper-v5/ppo --seeds 1 --budget 1000 "
        "--n-evals 1 --eval-episodes 1"
    )
    assert shrink("ray start --head --port=6379", port=4321) == (
        "ray start --head --port=4321 --num-cpus 3 --include-dashboard false"
    )


def test_every_documented_command_runs(tmp_path):
    work = tmp_path / "repository"
    make_work_dir(work)
    # Ray's sockets live under its temporary folders, whose paths must stay short; one for the head this test
    # starts, one for the local Rays of the other commands (so that none joins a cluster running elsewhere).
    local_ray, cluster = (Path(tempfile.mkdtemp(prefix=prefix, dir="/tmp")) for prefix in ("ray-local", "ray-head"))
    port = free_port()
    groups, problems = plan(port)
    assert not problems
    environment = run_environment(tmp_path, local_ray)
    try:
        failures = run_groups(groups, work, environment, cluster, port)
    finally:
        for folder in (cluster, local_ray):
            stop_head(folder)
            shutil.rmtree(folder, ignore_errors=True)
    assert not failures, f"{len(failures)} documented commands failed:\n\n" + "\n\n".join(failures)


def test_the_shim_caps_the_budgets_of_python_code(tmp_path):
    environment = run_environment(tmp_path, tmp_path)
    environment["PYTHONPATH"] = environment["DOCUMENTED_COMMANDS_SHIM"]
    code = (
        "from sb3_wp import WeightPerturbation\n"
        "from experiments.plate import learning_curves\n"
        "model = WeightPerturbation('LinearPolicy', 'sb3_wp/QuadraticBowl-v0', n_perturbations=2, seed=0)\n"
        "model.learn(1_000_000)\n"
        "curves = learning_curves(('gaussian',), range(20), n_updates=20)\n"
        "print(model.num_timesteps, curves['gaussian'].shape)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], env=environment, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    # One update of 4 one-step episodes (the defaults' 2 antithetic pairs, no value rollout); 2 seeds of the
    # plate's curve, before and after its one update.
    assert result.stdout.split() == ["4", "(2,", "2)"]
