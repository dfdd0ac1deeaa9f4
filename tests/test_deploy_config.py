"""docs/configuration.md cannot drift from the code: its tables of flags and environment
variables are rendered from the ``mrpca`` commands' own argparse parsers, and every
``MRPCA_*`` variable the code or the compose file reads is documented.

After changing a command's options, rewrite the tables with::

    python tests/test_deploy_config.py --write
"""

from __future__ import annotations

import argparse
import difflib
import re
import sys
from pathlib import Path

from mrpca.service.cli import build_parser

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "configuration.md"
REWRITE = "python tests/test_deploy_config.py --write"
BLOCKS = ("environment", "commands")
_BRACKET = re.compile(r"\s*\[([^\[\]]*)\]\s*$")
_ENV = re.compile(r"MRPCA_[A-Z0-9_]+")


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def describe(action: argparse.Action, prog: str) -> dict[str, str]:
    """One option as the doc shows it: invocation, variable, default and effect (the
    help text, whose trailing ``[ENV; symbol; default: X]`` gives the other three)."""
    fmt = argparse.HelpFormatter(prog)
    text = fmt._expand_help(action) if action.help else ""
    env = symbol = default = ""
    m = _BRACKET.search(text)
    if m:
        text = text[:m.start()]
        for part in (p.strip() for p in m.group(1).split(";")):
            if part.startswith("default:"):
                default = part[len("default:"):].strip()
            elif _ENV.fullmatch(part):
                env = part
            elif part:
                symbol = part
    if not default:
        if action.required or (not action.option_strings and action.nargs is None):
            default = "required"
        elif isinstance(action, argparse._StoreTrueAction):
            default = "off"
        elif action.default not in (None, False, argparse.SUPPRESS):
            default = str(action.default)
    if symbol:
        text += f" (symbol: {symbol})"
    invocation = (fmt._format_action_invocation(action) if action.option_strings
                  else action.metavar or action.dest)
    return {"option": invocation, "env": env, "default": default or "—", "effect": text}


def _options(p: argparse.ArgumentParser) -> list[tuple[str, list[argparse.Action]]]:
    """(group title, actions) of a command, less --help and the shared --debug."""
    out = []
    for group in p._action_groups:
        acts = [a for a in group._group_actions
                if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))
                and "--debug" not in a.option_strings]
        if acts:
            title = group.title or "options"
            out.append(("arguments" if title == "positional arguments" else title, acts))
    return out


def _usage(p: argparse.ArgumentParser) -> str:
    # a fixed width: the terminal's must not change the doc
    fmt = argparse.HelpFormatter(p.prog, width=92)
    fmt.add_usage(p.usage, p._actions, p._mutually_exclusive_groups, prefix="")
    return fmt.format_help().strip()


def render_commands(parser: argparse.ArgumentParser) -> str:
    """One section per command: its description and a table per option group."""
    top = next(a for a in parser._actions if a.option_strings == ["--debug"])
    lines = ["## mrpca (every command)", "",
             f"`mrpca [--debug] COMMAND ...`: `--debug` ({_cell(top.help)}) is accepted "
             "before or after the command; `mrpca --version` prints the installed version.",
             ""]
    for name, p in _subcommands(parser).items():
        lines += [f"## mrpca {name}", "", f"{' '.join(p.description.split())}.", "",
                  "```", _usage(p), "```", ""]
        groups = _options(p)
        with_env = any(describe(a, p.prog)["env"] for _, acts in groups for a in acts)
        for title, acts in groups:
            head = ["option", "environment", "default", "effect"] if with_env else \
                ["option", "default", "effect"]
            lines += [f"**{title}**", "", "| " + " | ".join(head) + " |",
                      "|" + " --- |" * len(head)]
            for a in acts:
                d = describe(a, p.prog)
                cells = [f"`{_cell(d['option'])}`"]
                cells += [f"`{d['env']}`" if d["env"] else "—"] if with_env else []
                cells += [_cell(d["default"]), _cell(d["effect"])]
                lines.append("| " + " | ".join(cells) + " |")
            lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def environment(parser: argparse.ArgumentParser) -> dict[str, dict]:
    """Every variable a command option falls back to: its option, default, effect and
    the commands that read it."""
    found: dict[str, dict] = {}
    for name, p in _subcommands(parser).items():
        for _, acts in _options(p):
            for a in acts:
                d = describe(a, p.prog)
                if d["env"]:
                    found.setdefault(d["env"], dict(d, commands=[]))["commands"].append(name)
    return found


def render_environment(parser: argparse.ArgumentParser) -> str:
    lines = ["| variable | read by | same as | default | effect |",
             "| --- | --- | --- | --- | --- |"]
    for env, d in sorted(environment(parser).items()):
        cmds = ", ".join(f"`mrpca {c}`" for c in d["commands"])
        flag = d["option"].split()[0].rstrip(",")
        lines.append(f"| `{env}` | {cmds} | `{flag}` | {_cell(d['default'])} | "
                     f"{_cell(d['effect'])} |")
    return "\n".join(lines) + "\n"


def rendered() -> dict[str, str]:
    parser = build_parser()
    return {"environment": render_environment(parser), "commands": render_commands(parser)}


def _markers(name: str) -> tuple[str, str]:
    return (f"<!-- BEGIN GENERATED {name}: {REWRITE} -->\n",
            f"<!-- END GENERATED {name} -->\n")


def blocks(text: str) -> dict[str, str]:
    """The generated blocks of the doc, by name."""
    out = {}
    for name in BLOCKS:
        begin, end = _markers(name)
        i, j = text.find(begin), text.find(end)
        assert 0 <= i < j, f"docs/configuration.md lacks the generated block {name!r}"
        out[name] = text[i + len(begin):j]
    return out


def rewrite(text: str, new: dict[str, str]) -> str:
    for name, body in new.items():
        begin, end = _markers(name)
        i, j = text.index(begin) + len(begin), text.index(end)
        text = text[:i] + body + text[j:]
    return text


def test_configuration_doc_lists_every_flag_of_every_command_as_the_parsers_say():
    have, want = blocks(DOC.read_text()), rendered()
    for name in BLOCKS:
        diff = "".join(difflib.unified_diff(have[name].splitlines(True),
                                            want[name].splitlines(True),
                                            "docs/configuration.md", "the parsers"))
        assert not diff, f"the {name} tables are stale; run `{REWRITE}`\n{diff}"


def test_every_command_and_flag_has_its_row():
    # the same contract as the rendered tables, said directly: a row per flag
    text = DOC.read_text()
    for name, p in _subcommands(build_parser()).items():
        section = text.split(f"\n## mrpca {name}\n", 1)
        assert len(section) == 2, f"no section for mrpca {name}"
        body = section[1].split("\n## ", 1)[0]
        for _, acts in _options(p):
            for a in acts:
                for flag in a.option_strings:
                    assert re.search(rf"\| `[^`]*{re.escape(flag)}\b", body), \
                        f"mrpca {name} {flag} is not in docs/configuration.md"


def _variables_read() -> dict[str, set[str]]:
    """``MRPCA_*`` names in the installed code, the compose file and the tests' fixtures,
    by file."""
    paths = [p for d in ("core", "worker", "service") for p in sorted((REPO / d).rglob("*.py"))]
    paths += [REPO / "docker" / "compose.yaml", REPO / "tests" / "conftest.py"]
    found: dict[str, set[str]] = {}
    for path in paths:
        for env in _ENV.findall(path.read_text()):
            found.setdefault(env, set()).add(str(path.relative_to(REPO)))
    return found


def test_every_environment_variable_the_code_reads_is_documented():
    documented = set(_ENV.findall(DOC.read_text()))
    read = _variables_read()
    missing = {env: sorted(files) for env, files in read.items() if env not in documented}
    assert not missing, f"undocumented in docs/configuration.md: {missing}"
    stale = documented - set(read)
    assert not stale, f"docs/configuration.md names variables nothing reads: {sorted(stale)}"


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit(f"usage: {REWRITE}")
    DOC.write_text(rewrite(DOC.read_text(), rendered()))
    print(f"rewrote the generated tables of {DOC.relative_to(REPO)}")
