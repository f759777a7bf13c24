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


def test_every_config_key_is_documented():
    doc = (ROOT / "docs" / "config.md").read_text()
    cfg = Config()
    for section in ("protocol", "link", "adc", "robot", "run"):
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
    """STYLE.md: protocol/ imports nothing of ours and no I/O; firmware_sim/ only protocol/; host/ nothing of legnet/."""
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
