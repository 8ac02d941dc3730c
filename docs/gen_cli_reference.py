"""Writes reference/cli.md at build time (mkdocs-gen-files) from the argparse parsers themselves.

Options, help, defaults and choices are read from the parsers the commands run, never restated,
so the page cannot drift from `--help`. `python docs/gen_cli_reference.py` prints the page.
"""

from __future__ import annotations

import argparse
import html
import importlib
import re
import runpy
from collections.abc import Callable
from pathlib import Path

from bee_sitl.cli import COMMANDS, _parser

PAGE = "reference/cli.md"
ROOT = Path(__file__).resolve().parents[1]
WIDTH = 88  # usage lines wrap here, whatever the terminal (argparse reads $COLUMNS)
# bee-sitl's options append their dataclass default to the help (bee_sitl.config.add_options)
DEFAULT_IN_HELP = re.compile(r"\s*\(default: (.*)\)$", re.DOTALL)
CODE_SPAN = re.compile(r"(``.+?``|`[^`]+`)")


def _script(name: str) -> Callable[[], argparse.ArgumentParser]:
    """A script's build_parser(), its main() not run."""
    return lambda: runpy.run_path(str(ROOT / "scripts" / name), run_name="docs")["build_parser"]()


# scripts/: a parser of its own, or the name of the bee-sitl subcommand it runs
SCRIPTS: dict[str, Callable[[], argparse.ArgumentParser] | str] = {
    "sitl.py": lambda: importlib.import_module("bee_sitl.flight.launch").parser(),
    "train.py": "train",
    "analyse.py": "analyse",
    "ship_agents.py": _script("ship_agents.py"),
    "tune_laws.py": _script("tune_laws.py"),
}


def subcommand(name: str) -> argparse.ArgumentParser:
    """`bee-sitl NAME`'s parser, as `bee-sitl NAME --help` builds it."""
    sub = next(a for a in _parser(name)._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def escape(text: str) -> str:
    """Help text as Markdown that shows it literally: `code` kept, `<x>`, `*`, `_`, `|` (a
    table's cell separator) and brackets escaped, lines indented as a code block left alone."""
    def plain(s: str) -> str:
        return re.sub(r"([\\*_\[\]|])", r"\\\1", html.escape(s, quote=False))

    return "\n".join(line if line.startswith("    ") else "".join(
        part if CODE_SPAN.fullmatch(part) else plain(part) for part in CODE_SPAN.split(line))
        for line in text.splitlines())


def usage(parser: argparse.ArgumentParser) -> str:
    """The usage line --help prints, at a fixed width so the page is the same on every build."""
    formatter = parser.formatter_class(prog=parser.prog, width=WIDTH)
    formatter.add_usage(parser.usage, parser._actions, parser._mutually_exclusive_groups,
                        prefix="")
    return formatter.format_help().strip()


def option_row(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    """One table row: the option as --help writes it, its help, default and choices."""
    formatter = parser._get_formatter()
    invocation = formatter._format_action_invocation(action)
    help_text = formatter._expand_help(action) if action.help else ""
    shown = DEFAULT_IN_HELP.search(help_text)
    if shown:
        help_text, default = help_text[:shown.start()], shown.group(1)
    elif action.required:
        default = "required"
    elif action.nargs == 0 or action.default in (None, argparse.SUPPRESS):
        default = ""  # a flag, or no default
    else:
        default = str(action.default)
    if default != "required":  # a value as code, prose ("one per core") as text
        default = escape(default) if " " in default or not default else f"`{default}`"
    choices = ", ".join(f"`{c}`" for c in action.choices or ())
    cells = (f"`{invocation}`", escape(" ".join(help_text.split())), default, choices)
    return "| " + " | ".join(cells) + " |"


def section(parser: argparse.ArgumentParser, title: str, anchor: str) -> list[str]:
    """A parser's usage, description and options table."""
    lines = [f"## `{title}` {{ #{anchor} }}", "", "```text", usage(parser), "```", ""]
    if parser.description:
        lines += [escape(parser.description.strip()), ""]
    actions = [a for a in parser._actions if not isinstance(a, argparse._HelpAction)]
    if actions:
        lines += ["| Option | Description | Default | Choices |", "| --- | --- | --- | --- |"]
        lines += [option_row(parser, a) for a in actions]
        lines.append("")
    for group in parser._mutually_exclusive_groups:
        lines += ["At most one of " + ", ".join(
            f"`{a.option_strings[0]}`" for a in group._group_actions) + ".", ""]
    return lines


def anchor(title: str) -> str:
    """A section's id, set explicitly so links to it (`cli.md#bee-sitl-train`) stay put."""
    return re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-")


def reference() -> str:
    """The whole page: `bee-sitl` and each subcommand, then the scripts."""
    top = _parser(None)
    lines = ["# Command-line reference", "",
             "Generated from the argparse parsers at build time (`docs/gen_cli_reference.py`):",
             "what `--help` prints, as tables. `bee-sitl` is installed with the package; the",
             "scripts run from a checkout (`python scripts/NAME.py`).", "",
             "## `bee-sitl` { #bee-sitl }", "", "```text", usage(top), "```", "",
             escape(top.description or ""), "", "| Subcommand | What it does |", "| --- | --- |"]
    lines += [f"| [`{name}`](#{anchor('bee-sitl ' + name)}) | {escape(cmd.help)} |"
              for name, cmd in COMMANDS.items()]
    lines.append("")
    for name in COMMANDS:
        lines += section(subcommand(name), f"bee-sitl {name}", anchor(f"bee-sitl {name}"))
    for script, source in SCRIPTS.items():
        title = f"scripts/{script}"
        if isinstance(source, str):
            doc = runpy.run_path(str(ROOT / "scripts" / script), run_name="docs")["__doc__"]
            lines += [f"## `{title}` {{ #{anchor(title)} }}", "", escape(doc.strip()), "",
                      f"Its options are [`bee-sitl {source}`'s](#{anchor('bee-sitl ' + source)}).",
                      ""]
        else:
            lines += section(source(), title, anchor(title))
    return "\n".join(lines)


if __name__ == "<run_path>":  # run by mkdocs-gen-files (runpy.run_path's default name)
    import mkdocs_gen_files

    with mkdocs_gen_files.open(PAGE, "w") as f:
        f.write(reference())
elif __name__ == "__main__":
    print(reference())
