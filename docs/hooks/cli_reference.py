"""MkDocs hook: the command-line reference, rendered from ``flexcosim``'s own parser.

The page ``reference/cli.md`` holds the placeholder :data:`PLACEHOLDER`; at
build time it is replaced by every sub-command's usage, help and options, so
the reference cannot drift from what ``flexcosim -h`` says.
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import os
import sys
from pathlib import Path
from typing import Iterator, List

PLACEHOLDER = "<!-- cli-reference -->"

#: Width the usage lines are wrapped at: fixed, so the page does not depend on
#: the terminal the site was built in.
WIDTH = 96


@contextlib.contextmanager
def _columns(width: int) -> Iterator[None]:
    # argparse sizes its output from COLUMNS (shutil.get_terminal_size)
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(width)
    try:
        yield
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


def _cell(text: str) -> str:
    """Plain text safe inside a Markdown table cell: shown as written, never as markup."""
    text = " ".join(str(text).split())
    for char in "\\`*_[]|":
        text = text.replace(char, "\\" + char)
    return text.replace("<", "&lt;")


def _code(text: str) -> str:
    """An inline code span; a table leaves the pipes inside one alone."""
    return "`" + " ".join(str(text).split()) + "`"


def expand_help(action: argparse.Action, prog: str) -> str:
    """``action.help`` with argparse's ``%(default)s``-style fields filled in, as ``-h`` shows it.

    Parameters
    ----------
    action : argparse.Action
        An option or positional argument.
    prog : str
        The program name of its parser (the ``%(prog)s`` field).

    Returns
    -------
    str
        The help text, empty when the action has none.
    """
    if not action.help or action.help == argparse.SUPPRESS:
        return ""
    fields = {k: v for k, v in vars(action).items() if v is not argparse.SUPPRESS}
    fields["prog"] = prog
    if action.choices is not None:
        fields["choices"] = ", ".join(map(str, action.choices))
    for key, value in list(fields.items()):
        if hasattr(value, "__name__"):
            fields[key] = value.__name__
    try:
        return action.help % fields
    except (KeyError, TypeError, ValueError):
        return action.help


def _default(action: argparse.Action) -> str:
    if isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
        return ""
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        return "off" if isinstance(action, argparse._StoreTrueAction) else "on"
    default = action.default
    if default is None or default is argparse.SUPPRESS:
        # a positional is required unless it may be left out (nargs "?" or "*")
        if not action.option_strings:
            return "" if action.nargs in ("?", "*", argparse.REMAINDER) else "required"
        return "required" if action.required else ""
    if isinstance(default, (list, tuple)):
        if not default:
            return ""
        return _code(" ".join(map(str, default)))
    return _code(default)


def _invocation(action: argparse.Action, formatter: argparse.HelpFormatter) -> str:
    # argparse's own rendering of "--k-range KMIN KMAX" or "--payload KG [KG ...]"; choices get a
    # name instead of "{a,b,...}", as they have a column of their own
    if action.choices is not None and action.metavar is None:
        action = copy.copy(action)
        action.metavar = action.dest.upper() if action.option_strings else action.dest
    return formatter._format_action_invocation(action)


def _choices(action: argparse.Action) -> str:
    if action.choices is None or isinstance(action, argparse._SubParsersAction):
        return ""
    return ", ".join(_code(c) for c in action.choices)


def _exclusive(parser: argparse.ArgumentParser) -> List[List[str]]:
    groups = []
    for group in parser._mutually_exclusive_groups:
        names = [a.option_strings[-1] if a.option_strings else a.dest for a in group._group_actions]
        groups.append(names)
    return groups


def _options_table(parser: argparse.ArgumentParser, actions: List[argparse.Action]) -> List[str]:
    formatter = parser._get_formatter()
    rows = ["| argument | default | choices | what it does |", "|---|---|---|---|"]
    for action in actions:
        if action.help == argparse.SUPPRESS or isinstance(action, argparse._HelpAction):
            continue
        rows.append(f"| {_code(_invocation(action, formatter))} | {_default(action)} | {_choices(action)} "
                    f"| {_cell(expand_help(action, parser.prog))} |")
    return rows


def render_parser(parser: argparse.ArgumentParser, level: int = 2, help_text: str = "") -> List[str]:
    """One sub-command (or the top-level command) as Markdown: heading, help, usage, options.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The (sub-)parser to render.
    level : int
        Heading level of its section.
    help_text : str
        The one-line help its parent lists it with.

    Returns
    -------
    list of str
        Markdown lines.
    """
    lines = [f"{'#' * level} `{parser.prog}`", ""]
    if help_text:
        lines += [help_text[0].upper() + help_text[1:] + ".", ""]
    if parser.description and parser.description != help_text:
        lines += [parser.description.replace("``", "`"), ""]
    lines += ["```text", parser.format_usage().strip(), "```", ""]
    for group in parser._action_groups:
        actions = [a for a in group._group_actions
                   if not isinstance(a, (argparse._SubParsersAction, argparse._HelpAction))]
        if not actions:
            continue
        lines += [f"**{group.title[0].upper() + group.title[1:]}**", ""]
        if group.description:
            lines += [group.description, ""]
        lines += _options_table(parser, actions) + [""]
    for names in _exclusive(parser):
        lines += [" and ".join(f"`{n}`" for n in names) + " exclude each other.", ""]
    if parser.epilog:
        lines += [parser.epilog, ""]
    return lines


def render(parser: argparse.ArgumentParser) -> str:
    """The whole reference: the top-level command, an index of sub-commands, then each one.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        ``flexcosim``'s parser (:func:`cosim.tools.cli._parser`).

    Returns
    -------
    str
        Markdown.
    """
    with _columns(WIDTH):
        lines = render_parser(parser)
        for action in parser._actions:
            if not isinstance(action, argparse._SubParsersAction):
                continue
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            lines += ["| sub-command | what it does |", "|---|---|"]
            lines += [f"| [`{name}`](#flexcosim-{name}) | {_cell(helps.get(name, ''))} |"
                      for name in action.choices]
            lines.append("")
            for name, sub in action.choices.items():
                lines += render_parser(sub, 2, helps.get(name, ""))
    return "\n".join(lines) + "\n"


def _flexcosim_parser(config) -> argparse.ArgumentParser:
    # the site is built from a checkout: import its cosim, not another installed one
    root = str(Path(config["config_file_path"]).resolve().parent)
    if root not in sys.path:
        sys.path.insert(0, root)
    from cosim.tools.cli import _parser

    return _parser()


def on_page_markdown(markdown: str, page, config, files) -> str:
    """Replace :data:`PLACEHOLDER` by the reference (MkDocs event)."""
    if PLACEHOLDER not in markdown:
        return markdown
    return markdown.replace(PLACEHOLDER, render(_flexcosim_parser(config)))
