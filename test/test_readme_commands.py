"""The README's short commands run as written, from the repository root.

Every line of a ```bash block that is an executable of this package followed by `--help`,
and every `track-info config/...` line, is run with the venv's bin directory first on PATH;
each must exit 0. Commands that need a ROS graph or a long run (the node itself,
`postprocess` of a bag, `simulate` runs, `make`) are not run here.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
EXECUTABLES = (
    "localizer",
    "postprocess",
    "simulate",
    "track-info",
    "gnss-import",
    "compare-survey",
)


def bash_lines(text: str) -> list[str]:
    """Every command line inside ```bash blocks, trailing comments removed."""
    lines, inside = [], False
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("```"):
            inside = stripped == "```bash" if not inside else False
            continue
        if inside and stripped and not stripped.startswith("#"):
            if lines and lines[-1].endswith("\\"):  # a continued line
                lines[-1] = lines[-1][:-1] + " " + stripped
            else:
                lines.append(stripped)
    return [re.sub(r"\s+#.*$", "", line) for line in lines]


def short_commands(text: str) -> list[str]:
    """The README commands this test runs."""
    out = []
    for line in bash_lines(text):
        words = shlex.split(line)
        if not words or words[0] not in EXECUTABLES:
            continue
        if words[1:] == ["--help"] or (
            words[0] == "track-info" and len(words) > 1 and words[1].startswith("config/")
        ):
            out.append(line)
    return out


COMMANDS = short_commands(README.read_text())


def test_the_readme_has_short_commands_for_every_executable() -> None:
    helped = {shlex.split(c)[0] for c in COMMANDS if c.endswith("--help")}
    assert helped == set(EXECUTABLES)
    assert any(c.startswith("track-info config/") and "--lla" in c for c in COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.slow
def test_readme_command_exits_0(command: str) -> None:
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    proc = subprocess.run(
        shlex.split(command), cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, f"{command}: exit {proc.returncode}\n{proc.stderr[-2000:]}"
    assert "Traceback" not in proc.stderr
    if command.startswith("track-info") and "--lla" in command:
        assert re.search(r"s = \d+\.\d+ m", proc.stdout), proc.stdout


def test_where_each_thing_lives_names_every_module() -> None:
    text = README.read_text()
    section = text[text.index("## Where each thing lives") :]
    package = ROOT / "rail_localization"
    names = [p.stem for p in package.iterdir() if p.suffix == ".py" and p.stem != "__init__"]
    names += [p.name for p in package.iterdir() if p.is_dir() and (p / "__init__.py").exists()]
    names += [p.stem for p in (package / "nodes").glob("*.py") if p.stem != "__init__"]
    missing = [n for n in names if not re.search(rf"\b{re.escape(n)}\b", section)]
    assert not missing, f"README 'Where each thing lives' does not name: {missing}"


def _slug(heading: str) -> str:
    """GitHub's anchor of a markdown heading."""
    text = heading.strip().lower().replace("`", "")
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def test_readme_links_resolve() -> None:
    text = README.read_text()
    anchors = {_slug(h) for h in re.findall(r"^#+ (.+)$", text, flags=re.M)}
    for anchor in re.findall(r"\]\(#([^)]+)\)", text):
        assert anchor in anchors, anchor
    for target in re.findall(r"\]\((?!https?:|#)([^)]+)\)", text):
        assert (ROOT / target).exists(), target
    assert "../shared" not in text  # nothing outside the repository
