"""The README and docs/ as a new user meets them: every relative link leads to a file that is there, and every
`python TOOL.py ...` line they or the tools' own docstrings show parses with that tool's command line (a
renamed flag, a dropped subcommand or a value out of range fails here, not in a reader's terminal)."""

import argparse
import ast
import importlib
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
TOOLS = sorted(ROOT.glob("*.py"))
LINK = re.compile(r"\]\(([^)\s]+)\)")
BLOCK = re.compile(r"```(?:bash|sh|shell)\n(.*?)```", re.S)
PYTHONS = {"python", "python3", ".venv/bin/python", "$PYTHON"}


def relative_links(page: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)  # links inside code are not links
    return [m for m in LINK.findall(text) if not re.match(r"[a-z]+:", m) and not m.startswith("#")]


def shell_lines(page: Path) -> list[str]:
    """The lines of a page's shell blocks, continuations joined."""
    return [line for block in BLOCK.findall(page.read_text()) for line in block.replace("\\\n", " ").splitlines()]


def usage_lines(tool: Path) -> list[str]:
    """The `python ...` lines of a tool's docstring: its usage, which its --help shows."""
    doc = (ast.get_docstring(ast.parse(tool.read_text())) or "").replace("\\\n", " ")
    return [line.strip() for line in doc.splitlines() if line.strip().startswith("python ")]


def commands(lines: list[str]) -> list[list[str]]:
    """The `python TOOL.py ...` commands of shell lines, as argument lists (comments dropped, `&&` / `|` / `;`
    chains split)."""
    found = []
    for line in lines:
        # "[--fps 50]" is an optional flag and "h264|av1" a choice: the flag with its first choice must parse
        words = [w if w in ("||", "|") else w.strip("[]").split("|")[0] for w in shlex.split(line, comments=True)]
        segment: list[str] = []
        for word in [*words, ";"]:
            if word not in ("&&", "||", "|", ";"):
                segment.append(word)
                continue
            while segment and "=" in segment[0] and not segment[0].startswith("-"):  # VAR=value python ...
                segment.pop(0)
            shown = len(segment) >= 2 and segment[0] in PYTHONS and segment[1].endswith(".py")
            if shown and "..." not in segment:  # "python cotrain.py ... --resume" names a flag, not a command
                found.append(segment[1:])
            segment = []
    return found


class _Parsed(Exception):
    pass


def parses(tool: str, argv: list[str]) -> None:
    """Parse argv as `tool` would, doing nothing else: its parse_args where it has one (the checks after
    argparse's included), else its main() stopped right after argparse has parsed."""
    module = importlib.import_module(Path(tool).stem)
    if hasattr(module, "parse_args"):
        module.parse_args(argv)
        return
    original = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, args=None, namespace=None):
        original(self, args, namespace)
        raise _Parsed

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
        with pytest.raises(_Parsed):
            module.main(argv)


def test_every_relative_link_leads_to_a_file():
    broken = [f"{page.relative_to(ROOT)}: {link}" for page in PAGES for link in relative_links(page)
              if not (page.parent / link.split("#")[0]).exists()]
    assert not broken, broken


def test_the_pages_show_commands():  # so that a change to the parsing above cannot quietly find none
    readme = commands(shell_lines(ROOT / "README.md"))
    assert ["cotrain.py", "--mobile", "data/smoke", "--preset", "tiny", "--steps", "50", "--out",
            "runs/smoke"] in readme
    assert {c[0] for c in readme} >= {"teleop.py", "cotrain.py", "evaluate.py", "robot.py", "sim_env.py"}


@pytest.mark.parametrize("page", PAGES + TOOLS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_command_shown_parses(page, capsys):
    bad = []
    for argv in commands(shell_lines(page) if page.suffix == ".md" else usage_lines(page)):
        try:
            parses(argv[0], argv[1:])
        except (SystemExit, Exception) as e:  # argparse exits; a check after it raises
            err = capsys.readouterr().err.strip().splitlines()
            bad.append(f"python {shlex.join(argv)}: {err[-1] if err else repr(e)}")
    assert not bad, "\n".join(bad)


def test_a_wrong_flag_is_found():
    with pytest.raises(SystemExit):
        parses("cotrain.py", ["--mobile", "data/smoke", "--epochz", "3"])
    with pytest.raises(SystemExit):
        parses("evaluate.py", ["--ckpt", "runs/smoke/policy_last.ckpt", "--sim", "--trials", "0"])
    parses("evaluate.py", ["--ckpt", "runs/smoke/policy_last.ckpt", "--sim", "--trials", "1"])
