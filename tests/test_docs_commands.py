"""Every ``flexcosim`` command the docs show is one the command line accepts, and the cheap ones run.

The commands are taken from the fenced code blocks of README.md and of every
page under docs/ (shell blocks: ``sh``, ``bash``, ``console``), and from the
tables whose first cell is a ``flexcosim`` command (the README's command
table); an inline ``flexcosim learn`` in prose names a command, it is no
command line.
Each is parsed by the real parser (:func:`cosim.tools.cli._parser`) and its
numbers checked as ``main`` checks them, so an option that was renamed or a
value that is refused fails here, not for a reader. A representative set
(:data:`RUN`) is run for real, with a short ``--stop-time`` where the
command's point is not its length.
"""
from __future__ import annotations

import functools
import re
import shlex
import shutil
from pathlib import Path
from typing import Iterator, List, Tuple

import pytest

from cosim.tools.arguments import UsageError, check_numbers
from cosim.tools.cli import _parser, main

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))

#: The fenced blocks whose lines are commands (a ``text`` block is output).
SHELL = {"sh", "bash", "shell", "console"}
FENCE = re.compile(r"^\s*(```+|~~~+)\s*([\w+-]*)")
#: A table row whose first cell is a command.
ROW = re.compile(r"^\|\s*`(flexcosim [^`]+)`\s*\|")


def _commands(argv: List[str]) -> Iterator[List[str]]:
    """The ``flexcosim`` invocations of one shell line (split at ``&&``, ``;`` and ``|``)."""
    part: List[str] = []
    for token in argv + [";"]:
        if token in ("&&", "||", ";", "|"):
            if part and Path(part[0]).name == "flexcosim":
                yield part[1:]
            part = []
        else:
            part.append(token)


def commands_of(text: str, name: str) -> List[Tuple[str, List[str]]]:
    """``(where, argv)`` of every ``flexcosim`` command of one page; ``where`` is ``name:line``."""
    found = []
    lang, pending, start = None, "", 0
    for number, line in enumerate(text.splitlines(), 1):
        fence = FENCE.match(line)
        if fence:
            lang = fence.group(2) if lang is None else None
            continue
        if lang is None:
            row = ROW.match(line)
            if row:
                found.append((f"{name}:{number}", shlex.split(row.group(1))[1:]))
            continue
        if lang not in SHELL:
            continue
        text = line.strip()
        if lang == "console":
            if not text.startswith("$ "):
                continue  # output
            text = text[2:]
        if not pending:
            start = number
        if text.endswith("\\"):
            pending += text[:-1] + " "
            continue
        text, pending = pending + text, ""
        found += [(f"{name}:{start}", argv) for argv in _commands(shlex.split(text, comments=True))]
    return found


def doc_commands() -> List[Tuple[str, List[str]]]:
    """Every ``flexcosim`` command of README.md and docs/**/*.md."""
    return [c for page in PAGES for c in commands_of(page.read_text(), page.relative_to(ROOT).as_posix())]


COMMANDS = doc_commands()


def test_the_docs_show_commands():
    # the extraction itself: the README's table and the guides' blocks are all found
    where = {w.split(":")[0] for w, _ in COMMANDS}
    assert {"README.md", "docs/guide/install.md", "docs/guide/running.md", "docs/guide/sweeps.md",
            "docs/guide/fmi3.md", "docs/guide/hosts.md"} <= where
    subcommands = {argv[0] for _, argv in COMMANDS if argv}
    assert {"build", "demo", "run", "report", "ssp", "simulate", "check", "sweep", "learn", "longrun",
            "container", "bench"} <= subcommands
    assert len(COMMANDS) >= 50


@functools.lru_cache(maxsize=None)
def _the_parser():
    # built once: parsing leaves a parser as it was, and building one imports every sub-command
    return _parser()


def _accepted(argv: List[str]) -> None:
    """Parse ``argv`` as ``main`` does before it runs anything (SystemExit or UsageError if refused)."""
    try:
        args = _the_parser().parse_args(argv)
    except SystemExit as exc:
        if argv == ["--version"] and exc.code == 0:
            return
        raise
    check_numbers(args)  # raises UsageError naming the option
    assert args.command == argv[0]


def test_the_extraction_and_the_parse_catch_a_wrong_command(capsys):
    page = """A page.

```sh
flexcosim run nominal --stop-tme 5          # a misspelt option
flexcosim build && flexcosim sweep stiffness \\
    --samples 0
```

```text
flexcosim run: error: ...
```

```console
$ .venv/bin/flexcosim ssp --out a.ssp
ssp written
```

| command | what |
|---|---|
| `flexcosim check x.fmu` | checks |
"""
    assert commands_of(page, "p.md") == [
        ("p.md:4", ["run", "nominal", "--stop-tme", "5"]),
        ("p.md:5", ["build"]),
        ("p.md:5", ["sweep", "stiffness", "--samples", "0"]),
        ("p.md:14", ["ssp", "--out", "a.ssp"]),
        ("p.md:20", ["check", "x.fmu"]),
    ]
    with pytest.raises(SystemExit) as exc:
        _accepted(["run", "nominal", "--stop-tme", "5"])
    assert exc.value.code == 2
    assert "unrecognized arguments: --stop-tme" in capsys.readouterr().err
    with pytest.raises(UsageError, match="--samples"):
        _accepted(["sweep", "stiffness", "--samples", "0"])
    _accepted(["check", "x.fmu"])


@pytest.mark.parametrize("where, argv", COMMANDS, ids=[f"{w} {' '.join(a)[:60]}" for w, a in COMMANDS])
def test_the_parser_accepts_every_command_of_the_docs(where, argv, capsys):
    try:
        _accepted(argv)
    except SystemExit as exc:
        err = capsys.readouterr().err.strip().splitlines()
        pytest.fail(f"{where}: flexcosim {' '.join(argv)}: exit {exc.code}: {err[-1] if err else ''}")
    except UsageError as exc:
        pytest.fail(f"{where}: flexcosim {' '.join(argv)}: {exc}")


def _shown(command: str) -> Tuple[str, List[str]]:
    """The docs' place of ``command`` (as a reader copies it), asserting it is still shown."""
    for where, argv in COMMANDS:
        if argv == shlex.split(command):
            return where, argv
    raise AssertionError(f"the docs no longer show `flexcosim {command}`: update RUN")


def _short(argv: List[str], stop: str) -> List[str]:
    """``argv`` with ``--stop-time`` set to ``stop`` (replaced, or added)."""
    out = list(argv)
    if "--stop-time" in out:
        out[out.index("--stop-time") + 1] = stop
    else:
        out += ["--stop-time", stop]
    return out


#: Commands of the docs run for real, in this order (the SSP written by one is simulated by the
#: next), each with the short stop time it gets (None: as shown), the files it must write and a
#: line it must print.
RUN = [
    ("--version", None, (), "flexcosim "),
    ("build --out my/fmus", None, ("my/fmus/FlexibleJointRobot.fmu", "my/fmus/CompositeNNController.fmu",
                                   "my/fmus/AdaptiveManifoldController.fmu"), "my/fmus/FlexibleJointRobot.fmu\n"),
    ("run nominal --controller pd --stop-time 40 --step 1e-3 --master jacobi --out results/pd", "0.2",
     ("results/pd/results.csv", "results/pd/metrics.json"), "status: ok"),
    ("run nominal --set 'plant.tau_load[2]=5'", "0.2", (), "status: ok"),
    ("run nominal --reference 'multisine:omega=0.314,0.942;A1=1,0.3;A2=1.5,0.2;phase2=0,0.5'", "0.2", (),
     "status: ok"),
    ("report --scenario stiff --scenario soft --controller composite --controller pd", "0.2",
     ("results/report/report.md", "results/report/stiff_tracking_error.png"), "| soft | pd |"),
    ("ssp --scenario stiff --controller composite --out loop.ssp", None, ("loop.ssp",), "loop.ssp"),
    ("simulate loop.ssp --stop-time 40 --step 1e-3 --master jacobi --out results/simulate", "0.2",
     ("results/simulate",), "results/simulate"),
]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory, fmu_dir):
    """A folder to run the docs' commands in, its ``build/fmus`` the session's FMUs."""
    work = tmp_path_factory.mktemp("docs-commands")
    shutil.copytree(fmu_dir, work / "build" / "fmus")
    return work


@pytest.mark.parametrize("command, stop, writes, says", RUN, ids=[c for c, *_ in RUN])
def test_the_cheap_commands_of_the_docs_run(command, stop, writes, says, workdir, monkeypatch, capsys):
    where, argv = _shown(command)
    monkeypatch.chdir(workdir)
    if stop is not None:
        argv = _short(argv, stop)
    if argv[0] in ("run", "report"):
        argv = argv + ["--no-progress"]
    if argv == ["--version"]:
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 0
        assert re.fullmatch(r"flexcosim \d\S*\n", capsys.readouterr().out)
        return
    status = main(argv)
    out, err = capsys.readouterr()
    assert status == 0, f"{where}: flexcosim {' '.join(argv)}: exit {status}: {err.strip()}"
    for path in writes:
        assert (workdir / path).exists(), f"{where}: flexcosim {' '.join(argv)} wrote no {path}"
    assert says in out, f"{where}: flexcosim {' '.join(argv)} printed no {says!r}:\n{out}"
