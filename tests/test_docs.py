"""The documentation works as written: its Python runs, its commands exist, its links resolve.

Pages: README.md, benchmarks/README.md and docs/*.md except the generated reports (those are
written by ``python -m scenarios.suite --report`` and ``python -m scenarios.ablation --out``
and checked by their own tests).

Every fenced ``python`` block of a page runs, in page order and sharing one namespace, in a
fresh interpreter whose working directory is an empty temporary folder, as a reader who
copies them into ``python`` there would. A fenced block of any language whose first line is
``# file: NAME`` is not run but written to ``NAME`` in that folder when the page reaches it
(a controller module, a terrain file), and the folder is on ``sys.path``, as a script's
folder is. A block opts out only by a first line ``# doctest: skip (why)``, reason given.

Running a page that trains an agent takes long, so those pages (:data:`SLOW_PAGES`) run in
the slow tier; the fast tier still parses every page's python and resolves its imports.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: Written by the suite and the ablation command, not by hand.
GENERATED = {ROOT / "docs" / "results.md", ROOT / "docs" / "ablations.md"}
PAGES = [README, ROOT / "benchmarks" / "README.md"] + sorted(
    page for page in (ROOT / "docs").glob("*.md") if page not in GENERATED
)
README_MAX_LINES = 250
#: Pages whose python blocks run in the slow tier, and why: measured 10.7 s on the idle
#: 2-core machine, over 20 s when it is shared.
SLOW_PAGES = {
    ROOT / "docs" / "adding_an_agent.md": "trains A2C and evaluates it",
    ROOT / "docs" / "deployment.md": "exports agents to ONNX and runs them (about 9 s)",
    ROOT / "docs" / "hybrids.md": "runs the residual agent's closed loop (about 4 s)",
    ROOT / "docs" / "robustness.md": "runs a robustness sweep (about 4 s)",
}

FENCE = re.compile(r"^```([\w+-]*)[^\n]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)
FILE_MARKER = re.compile(r"^#\s*file:\s*(\S+)\s*$")
SKIP_MARKER = re.compile(r"^#\s*doctest:\s*skip\b(.*)$")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
PYTHON_M = re.compile(r"\bpython3?\s+-m\s+([A-Za-z_][\w.]*)")
PYTHON_SCRIPT = re.compile(r"\bpython3?\s+([\w/.-]+\.py)\b")

#: Runs the steps of one page (JSON on stdin) in the current directory; on the first failing
#: block prints the page line it starts on and its traceback, and exits 1.
RUNNER = """
import json, os, sys, traceback
sys.path.insert(0, os.getcwd())
page, steps = json.load(sys.stdin)
namespace = {"__name__": "__main__"}
for step in steps:
    if step["kind"] == "file":
        with open(step["name"], "w", encoding="utf-8") as handle:
            handle.write(step["text"])
        continue
    try:
        exec(compile(step["text"], f"{page}:{step['line']}", "exec"), namespace)
    except BaseException:
        print(f"{page}, the python block at line {step['line']} failed:", file=sys.stderr)
        traceback.print_exc()
        sys.exit(1)
"""


def code_blocks(page: Path) -> list[tuple[str, int, str]]:
    """``(language, line of the opening fence, text)`` of every fenced block of ``page``."""
    text = page.read_text(encoding="utf-8")
    return [
        (match.group(1).lower(), text.count("\n", 0, match.start()) + 1, match.group(2))
        for match in FENCE.finditer(text)
    ]


def first_line(text: str) -> str:
    return text.split("\n", 1)[0].strip()


def page_steps(page: Path) -> list[dict]:
    """What running ``page`` does, in order: files to write and python blocks to run."""
    steps = []
    for language, line, text in code_blocks(page):
        file_name = FILE_MARKER.match(first_line(text))
        if file_name:
            steps.append({"kind": "file", "name": file_name.group(1), "text": text, "line": line})
        elif language == "python" and not SKIP_MARKER.match(first_line(text)):
            steps.append({"kind": "python", "text": text, "line": line})
    return steps


def name(page: Path) -> str:
    return page.relative_to(ROOT).as_posix()


RUNNABLE = [page for page in PAGES if any(s["kind"] == "python" for s in page_steps(page))]


def test_pages_exist_and_readme_has_runnable_code():
    missing = [name(page) for page in PAGES if not page.is_file()]
    assert not missing, f"documentation pages missing: {missing}"
    assert README in RUNNABLE, "README.md has no python block to run"


def tiered(pages: list[Path]) -> list:
    """``pages`` as parameters, those of :data:`SLOW_PAGES` marked slow."""
    return [pytest.param(p, marks=pytest.mark.slow) if p in SLOW_PAGES else p for p in pages]


@pytest.mark.parametrize("page", tiered(RUNNABLE), ids=name)
def test_python_blocks_run(page, tmp_path):
    path = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    env = {**os.environ, "PYTHONPATH": path, "MPLBACKEND": "Agg"}
    result = subprocess.run(
        [sys.executable, "-c", RUNNER],
        input=json.dumps([name(page), page_steps(page)]),
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
    )
    assert result.returncode == 0, result.stderr[-4000:]


def imports(text: str) -> list[tuple[str, str | None]]:
    """``(module, name)`` of every import in python ``text``: ``import a.b`` gives
    ``("a.b", None)``, ``from a import b`` gives ``("a", "b")``."""
    found = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            found += [(alias.name, None) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            found += [(node.module, alias.name) for alias in node.names]
    return found


def top_level_names(text: str) -> set[str]:
    """The names a module's source defines at its top level (functions, classes, assignments)."""
    names = set()
    for node in ast.parse(text).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {
                n.id for target in targets for n in ast.walk(target) if isinstance(n, ast.Name)
            }
    return names


def unresolved_imports(page: Path) -> list[str]:
    """The imports of ``page``'s python (blocks and ``.py`` file blocks) that name no module
    or no attribute of one; a module the page writes as a file block resolves to it."""
    steps = [s for s in page_steps(page) if s["kind"] == "python" or s["name"].endswith(".py")]
    local = {Path(s["name"]).stem: top_level_names(s["text"]) for s in steps if s["kind"] == "file"}
    label = name(page) if page.is_relative_to(ROOT) else page.name
    missing = []
    for step in steps:
        for module_name, attr in imports(step["text"]):
            where = f"{label}:{step['line']}: {module_name}"
            if module_name in local:
                if attr is not None and attr not in local[module_name]:
                    missing.append(f"{where}.{attr}")
            elif importlib.util.find_spec(module_name) is None:
                missing.append(where)
            elif attr is not None:
                module = importlib.import_module(module_name)
                if not hasattr(module, attr) and not (
                    hasattr(module, "__path__")
                    and importlib.util.find_spec(f"{module_name}.{attr}") is not None
                ):
                    missing.append(f"{where}.{attr}")
    return missing


@pytest.mark.parametrize("page", RUNNABLE, ids=name)
def test_python_blocks_parse_and_their_imports_resolve(page):
    """The fast tier's check of every runnable page, the slow ones included: a renamed
    module or function fails here without running the page."""
    assert not unresolved_imports(page), unresolved_imports(page)


def test_import_check_sees_a_missing_name(tmp_path):
    """The import check is only as good as its finder: a page with one good and two bad
    imports, one of them from a module the page writes itself."""
    page = tmp_path / "page.md"
    page.write_text(
        "```python\n# file: helper.py\nVALUE = 3\n```\n\n"
        "```python\nimport json\nfrom helper import VALUE, OTHER\n"
        "from controllers.registry import no_such_function\n```\n",
        encoding="utf-8",
    )
    found = unresolved_imports(page)
    assert [entry.rsplit(": ", 1)[1] for entry in found] == [
        "helper.OTHER",
        "controllers.registry.no_such_function",
    ]


@pytest.mark.parametrize("page", PAGES, ids=name)
def test_skip_markers_give_a_reason(page):
    for _, line, text in code_blocks(page):
        skip = SKIP_MARKER.match(first_line(text))
        if skip:
            reason = skip.group(1).strip(" ():-")
            assert reason, f"{name(page)}:{line}: skip marker without a reason"


def test_readme_length_and_quickstart():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines"
    start = lines.index("## Quickstart")
    section = "\n".join(lines[start:])
    _, block = FENCE.search(section).groups()
    assert block.split() == ["make", "demo", "make", "test"], block


def python_m_modules(page: Path) -> set[str]:
    """The X of every ``python -m X`` in the code blocks of ``page``."""
    return {module for _, _, text in code_blocks(page) for module in PYTHON_M.findall(text)}


def test_readme_names_commands():
    assert {"scenarios.suite", "learning.train", "learning.export"} <= python_m_modules(README)


@pytest.mark.parametrize("page", PAGES, ids=name)
def test_python_m_commands_have_main(page):
    """``python -m X`` runs X's ``main``; for a package (pytest, venv) its ``__main__``."""
    for module_name in sorted(python_m_modules(page)):
        module = importlib.import_module(module_name)
        if hasattr(module, "__path__"):
            runnable = importlib.util.find_spec(f"{module_name}.__main__") is not None
        else:
            runnable = callable(getattr(module, "main", None))
        assert runnable, f"{name(page)}: python -m {module_name} has nothing to run"


@pytest.mark.parametrize("page", PAGES, ids=name)
def test_python_scripts_exist(page):
    scripts = {s for _, _, text in code_blocks(page) for s in PYTHON_SCRIPT.findall(text)}
    missing = [script for script in sorted(scripts) if not (ROOT / script).is_file()]
    assert not missing, f"{name(page)}: scripts not in the repository: {missing}"


def relative_links(text: str) -> list[str]:
    """Link targets in Markdown ``text`` (outside code blocks) that are neither web addresses
    nor anchors on the same page."""
    return [
        target
        for target in LINK.findall(FENCE.sub("", text))
        if not re.match(r"^[a-z][a-z0-9+.-]*:", target) and not target.startswith("#")
    ]


def anchors(page: Path) -> set[str]:
    """The anchors GitHub gives the headings of ``page``: lower case, punctuation dropped,
    spaces as hyphens."""
    headings = re.findall(r"^#+\s+(.*?)\s*$", FENCE.sub("", page.read_text(encoding="utf-8")), re.M)
    return {re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in headings}


@pytest.mark.parametrize("page", PAGES + sorted(GENERATED), ids=name)
def test_relative_links_resolve(page):
    broken = []
    for target in relative_links(page.read_text(encoding="utf-8")):
        path, _, anchor = target.partition("#")
        linked = page.parent / path
        if not linked.exists() or (
            anchor and linked.suffix == ".md" and anchor not in anchors(linked)
        ):
            broken.append(target)
    assert not broken, f"{name(page)}: links to missing files or headings: {broken}"


def test_link_finder_sees_links_and_skips_addresses():
    """The link check is only as good as its link finder: a cross-check on known text."""
    text = (
        "See [a](docs/a.md#x), ![f](fig.png), [web](https://x.org) and [top](#top).\n"
        "```bash\necho [not](a-link.md)\n```\n"
    )
    assert relative_links(text) == ["docs/a.md#x", "fig.png"]
    assert {"quickstart", "what-is-where", "how-to-cite"} <= anchors(README)


def test_runner_reports_the_failing_block(tmp_path):
    """A block that raises fails the page, naming its line; a file block is written first."""
    steps = [
        {"kind": "file", "name": "helper.py", "text": "VALUE = 3\n", "line": 1},
        {"kind": "python", "text": "from helper import VALUE\nx = VALUE\n", "line": 5},
        {"kind": "python", "text": "assert x == 4, 'x is 3'\n", "line": 9},
    ]
    result = subprocess.run(
        [sys.executable, "-c", RUNNER],
        input=json.dumps(["page.md", steps]),
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert result.returncode == 1
    assert "page.md, the python block at line 9 failed" in result.stderr
    assert "x is 3" in result.stderr


def test_citation_file_is_valid_and_agrees_with_the_project():
    """CITATION.cff has the keys CFF 1.2.0 requires, the package's version and license, and
    the paper's DOI that the README cites."""
    import yaml

    citation = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")  # tomllib needs 3.11
    assert citation["cff-version"] == "1.2.0"
    assert {"message", "title", "authors"} <= set(citation)
    assert f'version = "{citation["version"]}"' in pyproject
    assert citation["license"] == "MIT" and 'license = { text = "MIT" }' in pyproject
    paper = citation["preferred-citation"]
    assert paper["type"] == "article" and paper["journal"] == "Robotics"
    assert (paper["year"], paper["volume"], paper["issue"], paper["start"]) == (2025, 14, 6, 74)
    assert all({"given-names", "family-names"} <= set(a) for a in paper["authors"])
    assert f"doi:{paper['doi']}" in README.read_text(encoding="utf-8")
    license_text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert license_text.startswith("MIT License")
    assert "Copyright (c) 2026 The ssmr-tracking authors" in license_text


#: The commands docs/cli.md documents, each with every option its ``--help`` lists.
COMMANDS = [
    *(f"scenarios.{name}" for name in ("lemniscate", "square", "mine", "suite", "ablation")),
    *(f"learning.{name}" for name in ("train", "export", "tune", "sweep", "curves")),
    *(f"learning.{name}" for name in ("evaluation", "integrity", "distill")),
]


@pytest.mark.parametrize("command", COMMANDS)
def test_cli_page_documents_every_option(command, capsys):
    """Each option and each choice ({ekf,oracle}) that a command's ``--help`` prints is named
    on docs/cli.md, so an option added to a command fails here until it is documented."""
    module = importlib.import_module(command)
    with pytest.raises(SystemExit) as exit_info:
        module.main(["--help"])
    assert exit_info.value.code == 0
    help_text = capsys.readouterr().out
    options = set(re.findall(r"(?<![\w-])(--[a-z][a-z-]*)", help_text)) - {"--help"}
    choices = {c for group in re.findall(r"\{([\w,]+)\}", help_text) for c in group.split(",")}
    assert options | choices, f"python -m {command} --help lists no options"
    page = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    assert f"`{command}`" in page or f"python -m {command}" in page, f"{command} not on cli.md"
    undocumented = sorted(
        word for word in options | choices if not re.search(rf"(?<![\w-]){word}(?![\w-])", page)
    )
    assert not undocumented, f"docs/cli.md does not name {command}'s {undocumented}"


def test_readme_folder_map_names_every_package():
    """The folder map has a row for every top-level folder of Python code and every room of
    learning/, so a new package shows up here until it is on the map."""
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## What is where") : text.index("## Four example commands")]
    mapped = set(re.findall(r"^\| `([\w/]+)/` \|", section, re.M))
    packages = {p.name for p in ROOT.iterdir() if p.is_dir() and any(p.glob("*.py"))}
    rooms = {f"learning/{p.parent.name}" for p in (ROOT / "learning").glob("*/__init__.py")}
    assert packages | rooms | {"docs"} <= mapped, sorted(packages | rooms | {"docs"} - mapped)
