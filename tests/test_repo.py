"""The repository's promises: CI runs the README's test command; every config key is documented; layers stay apart."""
import ast
import dataclasses
import re
from pathlib import Path

from legnet.config import Config, SlaveParams

ROOT = Path(__file__).parent.parent


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    commands = re.findall(r"```sh\n(.+?)\n```", readme)
    assert "pytest" in commands[1]
    assert commands[1] in (ROOT / ".ci" / "run").read_text()
    assert "legnet run" in commands[0]
    # the firmware toolchain: CI installs what the README tells a developer to; the firmware's make targets run inside
    # the suite (tests/test_avr_firmware.py), so .ci/run stays the README's test command
    readme_apt = re.search(r"sudo apt-get install (.+)", readme).group(1).split()
    ci = (ROOT / ".ci" / "run").read_text()
    ci_apt = re.search(r"--no-install-recommends \\\n\s+(.+)", ci).group(1).split()
    assert readme_apt == ci_apt
    for target in ("test", "check"):
        assert f"make -C firmware_sim/avr {target}" in readme


def test_every_config_key_is_documented():
    doc = (ROOT / "docs" / "config.md").read_text()
    cfg = Config()
    for section in ("protocol", "link", "adc", "robot", "run", "physics"):
        assert f"[{section}]" in doc
        for f in dataclasses.fields(getattr(cfg, section)):
            assert re.search(rf"^{f.name} =", doc, re.M), f"{section}.{f.name} not in docs/config.md"
    for f in dataclasses.fields(SlaveParams):
        assert re.search(rf"^{f.name} =", doc, re.M), f"slaves.{f.name}"


def _imports(package: str) -> set[str]:
    names = set()
    for path in (ROOT / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names


def test_layers():
    """docs/decisions.md#layering: protocol/ imports nothing of ours and no I/O; firmware_sim/ only protocol/; host/ nothing of legnet/."""
    ours = {"legnet", "firmware_sim", "host", "protocol"}
    io = {"asyncio", "socket", "serial", "can", "selectors", "subprocess"}
    assert not _imports("protocol") & (ours | io)
    assert not _imports("firmware_sim") & ((ours - {"protocol", "firmware_sim"}) | io)
    assert not _imports("host") & ({"legnet", "firmware_sim"} | io)


def test_every_cli_verb_is_documented():
    from legnet.cli import build_parser

    parser = build_parser()
    verbs = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction").choices
    docs = (ROOT / "docs" / "cli.md").read_text() + (ROOT / "docs" / "hil.md").read_text()
    for verb in verbs:
        assert f"legnet {verb}" in docs, verb


def _module_graph() -> dict[str, set[str]]:
    """Every module of ours and the modules of ours it imports (top level or inside functions)."""
    graph: dict[str, set[str]] = {}
    packages = ("legnet", "firmware_sim", "host", "protocol")
    for package in packages:
        for path in (ROOT / package).rglob("*.py"):
            rel = path.relative_to(ROOT).with_suffix("")
            name = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
            deps = set()
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom):
                    if node.level:
                        base = name.split(".")[: len(name.split(".")) - node.level + (rel.name == "__init__")]
                        mod = ".".join(base + ([node.module] if node.module else []))
                    else:
                        mod = node.module or ""
                    candidates = [mod] + [f"{mod}.{a.name}" for a in node.names]
                elif isinstance(node, ast.Import):
                    candidates = [a.name for a in node.names]
                else:
                    continue
                deps |= {c for c in candidates if c.split(".")[0] in packages}
            graph[name] = deps
    # resolve names to modules that exist (``from legnet.cli import run`` names the module legnet.cli.run)
    known = set(graph)
    return {m: {d for d in deps if d in known and d != m} for m, deps in graph.items()}


def test_no_import_circles():
    """Two modules that import each other are one idea split badly (docs/decisions.md#layering): no cycle in the module graph, counting
    imports inside functions, except a package's ``__init__`` re-exporting its own submodules."""
    graph = _module_graph()
    graph = {m: {d for d in deps if not (m.startswith(d + ".") and graph.get(d) is not None)} for m, deps in graph.items()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack[stack.index(d):] + [d]))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_legnet_layers_follow_the_data_path():
    """links/ sits below the master and the roles; records/ and analysis/ never reach into the roles or the CLI; only
    cli/ imports cli/."""
    graph = _module_graph()
    below = {"legnet.links": {"legnet.master", "legnet.network", "legnet.roles", "legnet.cli", "legnet.analysis",
                              "legnet.records", "legnet.conformance"},
             "legnet.records": {"legnet.roles", "legnet.cli", "legnet.network"},
             "legnet.master": {"legnet.network", "legnet.roles", "legnet.cli"},
             "legnet.slaves": {"legnet.network", "legnet.roles", "legnet.cli"}}
    for m, deps in graph.items():
        for layer, forbidden in below.items():
            if m == layer or m.startswith(layer + "."):
                bad = {d for d in deps if any(d == f or d.startswith(f + ".") for f in forbidden)}
                assert not bad, f"{m} imports {sorted(bad)} from above it"
        if not m.startswith("legnet.cli") and m != "legnet.__main__":
            assert not {d for d in deps if d.startswith("legnet.cli")}, f"{m} imports the CLI"


# Text files whose citations and comments are checked: everything a reader of the repository opens.
_TEXT_SUFFIXES = {".py", ".md", ".c", ".h", ".toml", ".sh", ".txt", ".json", ".cfg"}
_SKIP_DIRS = {".git", ".venv", "build", "__pycache__", ".pytest_cache", ".hypothesis", "corpus"}
# tests/test_hil.py is changed in parallel by its owner; its three issue-number comments are reworded there.
_ISSUE_EXEMPT: set[str] = set()


def _text_files():
    for path in sorted(ROOT.rglob("*")):
        rel = path.relative_to(ROOT)
        if any(part in _SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts) or not path.is_file():
            continue
        if path.suffix in _TEXT_SUFFIXES or path.name in ("Makefile", "run"):
            yield rel, path.read_text(errors="replace")


def _slug(heading: str) -> str:
    """A Markdown heading's anchor as GitHub makes it: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_every_cited_markdown_file_is_in_the_repository():
    """A citation such as `background.md#rhex` or `docs/hil.md` names a file of this repository (beside the citing
    file, at the top, in docs/ or in protocol/) and, with an anchor, one of its headings: nothing outside it."""
    missing = []
    for rel, text in _text_files():
        for m in re.finditer(r"(?<![\w./:-])([\w./-]*[\w-]\.md)(?:#([\w-]+))?", text):
            cited, anchor = m.group(1), m.group(2)
            bases = (ROOT / rel.parent, ROOT, ROOT / "docs", ROOT / "protocol")
            target = next((b / cited for b in bases if (b / cited).is_file()), None)
            line = text.count("\n", 0, m.start()) + 1
            if target is None:
                missing.append(f"{rel}:{line}: {cited}")
            elif anchor:
                headings = re.findall(r"^#+ (.+)$", target.read_text(), re.M)
                if anchor not in {_slug(h) for h in headings}:
                    missing.append(f"{rel}:{line}: {cited}#{anchor} (no such heading)")
    assert not missing, "cited but not in the repository:\n" + "\n".join(missing)


def test_no_comment_gives_an_issue_number_for_a_reason():
    """Comments and docs say why, not which ticket: an issue number means nothing to a reader of the repository."""
    found = []
    for rel, text in _text_files():
        if str(rel) in _ISSUE_EXEMPT:
            continue
        for m in re.finditer(r"\bissues?\s+#?\d+", text, re.I):
            found.append(f"{rel}:{text.count(chr(10), 0, m.start()) + 1}: {m.group(0)}")
    assert not found, "issue numbers instead of reasons:\n" + "\n".join(found)


def test_every_cli_option_and_argument_has_help_text():
    """`legnet VERB --help` explains every option and argument it lists (walking every verb's parser)."""
    import argparse

    from legnet.cli.main import build_parser

    def walk(parser, path):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield from walk(sub, [*path, name])
            elif not isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
                yield path, action

    bare = [f"legnet {' '.join(path)} {'/'.join(a.option_strings) or a.dest}" for path, a in walk(build_parser(), [])
            if not a.help or not a.help.strip()]
    assert not bare, "options without help text:\n" + "\n".join(bare)


def test_the_realtime_and_slow_tables_name_tests_that_exist():
    """tests/conftest.py marks tests by module and name prefix: a renamed test must not silently lose its marker."""
    import conftest

    for table in (conftest.REALTIME, conftest.SLOW):
        for module, prefixes in table.items():
            names = re.findall(r"^(?:async )?def (test_\w+)", (ROOT / "tests" / module).read_text(), re.M)
            for prefix in prefixes or ():
                assert any(n.startswith(prefix) for n in names), f"{module}: no test starts with {prefix}"
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert '"realtime: ' in pyproject and '"slow: ' in pyproject
