"""Every documented command works: the docs' shell blocks checked against the real parsers,
and the blocks marked runnable run on a fresh home folder.

A fenced block is runnable when the line before it is ``<!-- runnable -->`` (run in a fresh
working folder and home) or ``<!-- runnable: isolated -->`` (also in network, process and
mount namespaces of its own, with a fresh /tmp/ray, as a machine that has never run Ray: Ray's
blocks, whose ``ray stop`` stops every Ray of the machine it can see). Every other command of
a shell block is checked without running: its subcommand, script or make target exists and
each ``--flag`` it passes is one its parser has, so a renamed option fails here rather than
for a reader.
"""

from __future__ import annotations

import argparse
import functools
import os
import re
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from test_cluster import need_ray

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
SHELL_INFO = {"", "sh", "bash", "shell", "console"}
FENCE = re.compile(r"^(?P<indent>\s*)(?P<fence>`{3,}|~{3,})\s*(?P<info>[\w+-]*)")
MARKER = re.compile(r"^\s*<!--\s*runnable(?::\s*(?P<mode>[\w-]+))?\s*-->\s*$")
RUN_TIMEOUT = 240.0


@dataclass(frozen=True)
class Block:
    """One fenced code block: where it is, its info string, its text, how it may run."""

    path: Path
    line: int  # 1-based line of the opening fence
    info: str
    text: str
    runnable: str | None  # None, "plain" or "isolated"

    @property
    def where(self) -> str:
        return f"{self.path.relative_to(REPO)}:{self.line}"


def blocks(path: Path) -> list[Block]:
    """The fenced blocks of a Markdown file (backtick or tilde fences, indented in lists too)."""
    out: list[Block] = []
    lines = path.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, indent = m["fence"], len(m["indent"])
        marker = MARKER.match(lines[i - 1]) if i else None
        body: list[str] = []
        j = i + 1
        while j < len(lines) and not lines[j].strip().startswith(fence):
            body.append(lines[j][indent:] if lines[j][:indent].isspace() else lines[j])
            j += 1
        out.append(Block(path, i + 1, m["info"].lower(), "\n".join(body),
                         (marker["mode"] or "plain") if marker else None))
        i = j + 1
    return out


def doc_files() -> list[Path]:
    return [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]


def all_blocks() -> list[Block]:
    return [b for p in doc_files() for b in blocks(p)]


def commands(text: str) -> list[list[str]]:
    """The simple commands of a shell block: continuations joined, comments, prompts and
    leading ``VAR=value``/``time`` dropped, split at ``&&``, ``||``, ``;`` and ``|``."""
    out: list[list[str]] = []
    for line in text.replace("\\\n", " ").splitlines():
        line = re.sub(r"^\s*\$\s+", "", line)
        try:
            words = shlex.split(line, comments=True)
        except ValueError:  # an unbalanced quote: prose in a block, not a command
            continue
        cmd: list[str] = []
        for w in [*words, ";"]:
            if w in {"&&", "||", ";", "|", "&"}:
                while cmd and (re.match(r"^[A-Za-z_][A-Za-z0-9_]*=", cmd[0])
                               or cmd[0] in {"time", "env", "sudo", "nohup", "exec"}):
                    cmd.pop(0)
                if cmd:
                    out.append(cmd)
                cmd = []
            else:
                cmd.append(w)
    return out


def _long_flags(words: list[str]) -> list[str]:
    return [w.split("=", 1)[0] for w in words if w.startswith("--") and len(w) > 2]


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return set(parser._option_string_actions)


@functools.cache
def bee_sitl_options(command: str) -> set[str] | None:
    """The options of ``bee-sitl COMMAND``, from the parser the command itself builds."""
    from bee_sitl.cli import COMMANDS, _parser

    if command not in COMMANDS:
        return None
    top = _parser(command)
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    return _options(sub.choices[command])


@functools.cache
def script_options(script: str) -> set[str] | None:
    """The options a script's ``--help`` lists (scripts/sitl.py from its parser in process)."""
    if script == "scripts/sitl.py":
        from bee_sitl.flight.launch import parser

        return _options(parser())
    if not (REPO / script).is_file():
        return None
    res = subprocess.run([sys.executable, script, "--help"], cwd=REPO, capture_output=True,
                         text=True, timeout=120, env={**os.environ, "MPLBACKEND": "Agg"})
    assert res.returncode == 0, f"{script} --help failed: {res.stderr.strip()[-300:]}"
    return set(re.findall(r"(?<![\w-])(--[a-zA-Z][\w-]*)", res.stdout)) | {"-h"}


@functools.cache
def make_targets() -> set[str]:
    text = (REPO / "Makefile").read_text()
    return set(re.findall(r"^([A-Za-z][\w.-]*)\s*:(?!=)", text, flags=re.M))


def problems(cmd: list[str]) -> list[str]:
    """What is wrong with one documented command ([] when it is right, or not ours)."""
    prog = Path(cmd[0]).name
    if prog == "bee-sitl":
        if len(cmd) < 2 or cmd[1].startswith("-"):
            return []
        opts = bee_sitl_options(cmd[1])
        if opts is None:
            return [f"bee-sitl has no subcommand {cmd[1]!r}"]
        return [f"bee-sitl {cmd[1]} has no option {f}" for f in _long_flags(cmd[2:])
                if f not in opts]
    if re.fullmatch(r"python3?(\.\d+)?", prog) and len(cmd) > 1 \
            and re.match(r"^(scripts|benchmarks)/\w+\.py$", cmd[1]):
        opts = script_options(cmd[1])
        if opts is None:
            return [f"{cmd[1]} does not exist"]
        return [f"{cmd[1]} has no option {f}" for f in _long_flags(cmd[2:]) if f not in opts]
    if prog == "make":
        return [f"the Makefile has no target {t!r}" for t in cmd[1:]
                if not t.startswith("-") and "=" not in t and t not in make_targets()]
    return []


def shell_blocks() -> list[Block]:
    return [b for b in all_blocks() if b.info in SHELL_INFO]


# -- the parsing itself, on blocks whose answers are written out by hand ----------------------


def test_commands_split_a_block_as_a_shell_would() -> None:
    text = ("$ FOO=1 time bee-sitl eval --policy a.zip \\\n    --episodes 4  # tunnels 1-6\n"
            "make demo && bee-sitl plot --run runs/x | tee log\n# only a comment\n")
    assert commands(text) == [["bee-sitl", "eval", "--policy", "a.zip", "--episodes", "4"],
                              ["make", "demo"], ["bee-sitl", "plot", "--run", "runs/x"],
                              ["tee", "log"]]


def test_a_wrong_flag_a_missing_subcommand_script_or_target_is_caught() -> None:
    assert problems(["bee-sitl", "eval", "--policy=a.zip", "--episodes", "2"]) == []
    assert problems(["bee-sitl", "eval", "--no-such-flag"]) == [
        "bee-sitl eval has no option --no-such-flag"]
    assert problems(["bee-sitl", "fly-away"]) == ["bee-sitl has no subcommand 'fly-away'"]
    assert problems(["python", "scripts/sitl.py", "--tunnel", "three", "--bogus"]) == [
        "scripts/sitl.py has no option --bogus"]
    assert problems(["python", "benchmarks/nothing_here.py"]) == [
        "benchmarks/nothing_here.py does not exist"]
    assert problems(["make", "test", "docs", "dmeo"]) == ["the Makefile has no target 'dmeo'"]


def test_blocks_and_their_markers_are_read_from_markdown(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text("text\n\n<!-- runnable -->\n```sh\necho hi\n```\n\n- item\n\n"
                    "    ~~~bash\n    make test\n    ~~~\n\n<!-- runnable: isolated -->\n"
                    "```\nray stop\n```\n")
    got = [(b.line, b.info, b.text, b.runnable) for b in blocks(page)]
    assert got == [(4, "sh", "echo hi", "plain"), (10, "bash", "make test", None),
                   (15, "", "ray stop", "isolated")]


# -- the docs themselves -----------------------------------------------------------------------


def test_the_docs_hold_shell_blocks_and_the_ray_head_block_is_runnable() -> None:
    """Guards the collection itself: a marker typo or a moved page would otherwise make the
    checks below pass on nothing."""
    shell = shell_blocks()
    assert len(shell) >= 20
    ray = [b for b in shell if b.runnable == "isolated" and "ray start --head" in b.text]
    assert [b.path.name for b in ray] == ["cluster.md"]


@pytest.mark.parametrize("block", shell_blocks(), ids=lambda b: b.where)
def test_each_documented_command_names_real_options(block: Block) -> None:
    wrong = [f"{block.where}: {p}" for cmd in commands(block.text) for p in problems(cmd)]
    assert not wrong, "\n".join(wrong)


def _fresh_prelude(base: str) -> str:
    """A working folder that sees the checkout's files (scripts/, tunnels/, ...) but writes
    its own runs/ and figures/, and a home folder of its own, both under ``base``."""
    links = " ".join(shlex.quote(str(p)) for p in sorted(REPO.iterdir())
                     if p.name not in {".git", ".venv", "runs", "figures", "build"})
    return (f"mkdir -p {base}/home {base}/work && cd {base}/work && "
            f"for p in {links}; do ln -s \"$p\" .; done && export HOME={base}/home\n")


def runnable_blocks() -> list[Block]:
    return [b for b in all_blocks() if b.runnable]


@pytest.mark.slow
@pytest.mark.parametrize("block", runnable_blocks(), ids=lambda b: b.where)
def test_runnable_block_runs_on_a_fresh_machine(block: Block, tmp_path: Path) -> None:
    if "ray " in block.text:
        need_ray()
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", "MPLBACKEND": "Agg"}
    env.pop("RAY_ADDRESS", None)
    if block.runnable == "isolated":
        if os.geteuid() != 0 or shutil.which("unshare") is None:
            pytest.skip("an isolated block needs root's unshare (as CI has)")
        # Ray's own temp folder fresh too (its sessions, the last cluster started here); not
        # all of /tmp, where the checkout and its .venv may be
        script = ("set -euo pipefail\nmkdir -p /tmp/ray\nmount -t tmpfs tmpfs /tmp/ray\n"
                  "ip link set lo up\n" + _fresh_prelude(str(tmp_path)) + block.text)
        argv = ["unshare", "--net", "--pid", "--fork", "--mount", "--mount-proc",
                "bash", "-c", script]
    else:
        script = "set -euo pipefail\n" + _fresh_prelude(str(tmp_path)) + block.text
        argv = ["bash", "-c", script]
    res = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT,
                         stdin=subprocess.DEVNULL)
    assert res.returncode == 0, (f"{block.where} exited {res.returncode}:\n"
                                 f"{res.stdout[-1500:]}\n{res.stderr[-1500:]}")

