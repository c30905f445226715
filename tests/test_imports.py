"""Dependency direction: the library (``clarity_gym``) never imports ``agents``; only the command line
(``clarity_gym/cli.py``, ``clarity_gym/commands/``) composes the two.

The check reads the source, not ``sys.modules``: every ``import`` and ``from ... import`` statement of
every module under ``clarity_gym/``, at module level or inside a function or class, every call
``import_module("...")`` / ``importlib.import_module("...")`` / ``__import__("...")`` with a literal
module name, and every ``"module:attr"`` string that names an ``agents`` module (a lazily resolved
entry point).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ROOT / "clarity_gym"
#: Files allowed to import ``agents`` (the command line), relative to the repository root.
COMPOSERS = ("clarity_gym/cli.py", "clarity_gym/commands/")
FORBIDDEN = "agents"
_ENTRY_POINT = re.compile(r"^([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*):[A-Za-z_]\w*$")
_IMPORTERS = {"import_module", "__import__"}


def _is_forbidden(module: str | None) -> bool:
    return bool(module) and (module == FORBIDDEN or module.startswith(FORBIDDEN + "."))


def _package(rel: str) -> list[str]:
    """The package a module at ``rel`` (``clarity_gym/a/b.py``) sits in, as name parts."""
    parts = list(Path(rel).with_suffix("").parts)
    return parts[:-1]


def imported_modules(source: str, rel: str) -> list[tuple[int, str]]:
    """``(line, module)`` for every module the source of the file at ``rel`` names in an import."""
    out = []
    for node in ast.walk(ast.parse(source, rel)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                pkg = _package(rel)
                base = pkg[: len(pkg) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            if not _is_forbidden(mod):  # `from pkg import sub` may name a module too
                out += [(node.lineno, f"{mod}.{a.name}") for a in node.names if a.name != "*"]
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else None
            if name in _IMPORTERS and node.args and isinstance(node.args[0], ast.Constant) \
                    and isinstance(node.args[0].value, str):
                mod = node.args[0].value
                package = next((k.value.value for k in node.keywords
                                if k.arg == "package" and isinstance(k.value, ast.Constant)), None)
                if mod.startswith(".") and isinstance(package, str):
                    mod = package + mod
                out.append((node.lineno, mod))
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            m = _ENTRY_POINT.match(node.value.strip())
            if m:
                out.append((node.lineno, m.group(1)))
    return out


def agents_imports(source: str, rel: str) -> list[str]:
    """``"rel:line module"`` for each import of ``agents`` in the source of the file at ``rel``."""
    return [f"{rel}:{line} {mod}" for line, mod in sorted(imported_modules(source, rel)) if _is_forbidden(mod)]


def test_the_library_imports_no_agents_module():
    files = sorted(LIBRARY.rglob("*.py"))
    assert len(files) > 40  # the scan sees the code
    found = []
    for path in files:
        rel = path.relative_to(ROOT).as_posix()
        if not rel.startswith(COMPOSERS):
            found += agents_imports(path.read_text(), rel)
    assert found == [], "the library imports agents (only cli.py and commands/ may):\n" + "\n".join(found)


def test_the_command_line_is_what_composes_the_two():
    """The allowed files do import ``agents`` (the scan would see it), and the library's files are scanned."""
    rel = "clarity_gym/commands/train.py"
    assert agents_imports((ROOT / rel).read_text(), rel)
    assert (LIBRARY / "training.py").exists() and (LIBRARY / "wrappers.py").exists()


def test_the_scan_finds_every_form_of_import():
    source = '''
import agents
import agents.cbf as cbf
from agents import make_policy
from agents.base import batch_obs

def later():
    from agents.team_rl import TeamRowsBase
    import importlib
    importlib.import_module("agents.cbf")
    return __import__("agents")

class K:
    def m(self):
        from importlib import import_module
        import_module(".base", package="agents")

ENTRY = "agents.sb3_agent:make_ppo"
'''
    got = [s.split(" ", 1)[1] for s in agents_imports(source, "clarity_gym/x.py")]
    assert {"agents", "agents.cbf", "agents.base", "agents.team_rl", "agents.sb3_agent"} <= set(got)
    assert len(got) == 9
    assert sum(g == "agents.cbf" for g in got) >= 2  # the statement and the import_module call
    clean = '''
from . import agents_like
from .envs import landing
import clarity_gym.agents_notes
x = "clarity_gym.envs.landing:ClarityLandingEnv"
y = "see agents/cbf.py"
'''
    assert agents_imports(clean, "clarity_gym/x.py") == []
    # a relative import cannot name the top-level agents package from inside clarity_gym
    assert imported_modules("from .. import agents\n", "clarity_gym/envs/x.py")[0][1] == "clarity_gym"
