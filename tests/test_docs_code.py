"""The ```python blocks of README.md and docs/*.md run as written, and the README's Dict-observation note.

Each block runs in a fresh namespace in a temporary working directory (a temporary oracle cache); a failure names
the file and the block's number (1-based, counting the file's python blocks). Every env id a block hands to
Gymnasium must resolve without a prior import: ``"clarity_gym:ClarityCoverage-v0"``, or the block imports
``clarity_gym`` (``import clarity_gym`` or ``from clarity_gym... import``).

A block that cannot run here (e.g. it needs a GPU) is marked in the markdown by an HTML comment on the
line before its fence, ``<!-- skip-test: needs CUDA -->``; it is skipped with that reason and only its
ids are checked, from its string literals.
"""

import ast
import re
import traceback
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs import registration
from gymnasium.wrappers import FlattenObservation, NormalizeObservation

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SKIP = re.compile(r"^<!--\s*skip-test:\s*(.*?)\s*-->$")
CLARITY_ID = re.compile(r"^(?:(\w+):)?(Clarity\w*-v\d+)$")


def _blocks(path: Path):
    """(number, first line, source, skip reason or None) of each ```python block."""
    lines, out, n, i = path.read_text().splitlines(), [], 0, 0
    while i < len(lines):
        if lines[i].strip() == "```python":
            n, start = n + 1, i + 1
            prev = next((ln.strip() for ln in reversed(lines[:i]) if ln.strip()), "")
            m = SKIP.match(prev)
            i += 1
            while i < len(lines) and lines[i].strip() != "```":
                i += 1
            out.append((n, start + 1, "\n".join(lines[start:i]) + "\n", m.group(1) if m else None))
        i += 1
    return out


BLOCKS = [(p, *b) for p in DOCS for b in _blocks(p)]


def _imports_clarity_gym(tree: ast.AST) -> bool:
    for node in ast.walk(tree):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
        if isinstance(node, ast.ImportFrom) and node.level == 0:
            names = [node.module or ""]
        if any(n == "clarity_gym" or n.startswith("clarity_gym.") for n in names):
            return True
    return False


def _bare_ids(ids, tree) -> list[str]:
    """The clarity ids among ``ids`` that only resolve after an import the block does not show."""
    if _imports_clarity_gym(tree):
        return []
    return sorted({i for i in ids if (m := CLARITY_ID.match(i)) and m.group(1) != "clarity_gym"})


@pytest.fixture(scope="module")
def oracle_cache(tmp_path_factory):
    """One oracle cache for all blocks: blocks that solve the same problem solve it once."""
    return tmp_path_factory.mktemp("oracle_cache")


def test_docs_have_python_blocks():
    assert len(BLOCKS) >= 5 and any(p.name == "README.md" for p, *_ in BLOCKS)


@pytest.mark.parametrize(
    "path, number, line, source, skip", BLOCKS, ids=[f"{p.name}#{n}" for p, n, *_ in BLOCKS]
)
def test_block_runs(path, number, line, source, skip, tmp_path, monkeypatch, oracle_cache):
    where = f"{path.relative_to(ROOT)} block {number} (line {line})"
    tree = ast.parse(source, filename=where)
    if skip is not None:
        literals = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)]
        assert not _bare_ids(literals, tree), f"{where}: ids need 'clarity_gym:' or an import of clarity_gym"
        pytest.skip(f"{where}: {skip}")

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("CLARITY_GYM_CACHE", str(oracle_cache))
    seen, find_spec = [], registration._find_spec

    def recording_find_spec(env_id):
        seen.append(env_id)
        return find_spec(env_id)

    monkeypatch.setattr(registration, "_find_spec", recording_find_spec)
    try:
        exec(compile(tree, where, "exec"), {"__name__": "docs_block"})
    except Exception:
        pytest.fail(f"{where} failed:\n{traceback.format_exc()}", pytrace=False)
    finally:
        import matplotlib.pyplot as plt

        plt.close("all")
    bare = _bare_ids(seen, tree)
    assert not bare, f"{where}: {bare} resolve only after `import clarity_gym`; write 'clarity_gym:ID' or import it"


def test_checker_reads_skip_marker_and_flags_bare_ids(tmp_path):
    md = tmp_path / "page.md"
    md.write_text(
        "```python\nimport gymnasium as gym\ngym.make('ClarityCoverage-v0')\n```\n\n"
        "<!-- skip-test: needs CUDA -->\n\n```python\nimport clarity_gym\n```\n"
    )
    (n1, line1, src1, skip1), (n2, _, _, skip2) = _blocks(md)
    assert (n1, line1, skip1, n2, skip2) == (1, 2, None, 2, "needs CUDA")
    tree = ast.parse(src1)
    ids = ["ClarityCoverage-v0", "clarity_gym:ClarityLanding-v0", "CartPole-v1"]
    assert _bare_ids(ids, tree) == ["ClarityCoverage-v0"]
    assert _bare_ids(["ClarityCoverage-v0"], ast.parse("from clarity_gym.sb3 import make_sb3_vec_env")) == []


def test_readme_says_flatten_before_normalize():
    text = " ".join((ROOT / "README.md").read_text().split())
    assert re.search(r"FlattenObservation.{0,40}\) before `NormalizeObservation`", text)


def test_normalize_observation_after_flatten():
    with pytest.raises(ValueError, match="shape"):  # why the README says to flatten first
        NormalizeObservation(gym.make("clarity_gym:ClarityCoverage-v0"))
    flat = NormalizeObservation(gym.make("clarity_gym:ClarityCoverage-v0", obs_type="flat"))  # or made flat
    assert flat.reset(seed=0)[0].shape == flat.observation_space.shape
    env = NormalizeObservation(FlattenObservation(gym.make("clarity_gym:ClarityCoverage-v0")))
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
    assert obs.shape == (5002,) and np.isfinite(obs).all()
    assert env.obs_rms.count > 5 and env.obs_rms.mean.shape == (5002,)


def test_vector_normalize_observation_after_flatten():
    from gymnasium.wrappers.vector import FlattenObservation as VecFlatten
    from gymnasium.wrappers.vector import NormalizeObservation as VecNormalize

    venv = VecNormalize(VecFlatten(gym.make_vec("clarity_gym:ClarityCoverage-v0", num_envs=4)))
    obs, _ = venv.reset(seed=0)
    for _ in range(5):
        obs, *_ = venv.step(venv.action_space.sample())
    assert obs.shape == (4, 5002) and np.isfinite(obs).all()
    assert venv.obs_rms.count > 4 * 5 and venv.obs_rms.mean.shape == (5002,)
    venv.close()


# Links: every relative link of README.md and docs/**/*.md names an existing file, and an anchor into a
# markdown page names one of its headings (GitHub's slugs). Code (fenced blocks, inline code) is not read.
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.S | re.M)
INLINE_CODE = re.compile(r"`[^`\n]*`")


def _slugs(text: str) -> set[str]:
    """GitHub's anchors of a markdown page's headings (``-1``, ``-2`` for repeats)."""
    seen, out = {}, set()
    for line in FENCE.sub("", text).splitlines():
        if m := re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line):
            slug = re.sub(r"[^\w\- ]", "", m.group(1).replace("`", "").lower()).replace(" ", "-")
            n = seen.get(slug, 0)
            seen[slug] = n + 1
            out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def _broken_links(page: Path) -> list[str]:
    text = INLINE_CODE.sub("", FENCE.sub("", page.read_text()))
    bad = []
    for target in LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            bad.append(f"{target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in _slugs(dest.read_text()):
            bad.append(f"{target} (no heading #{anchor} in {dest.name})")
    return bad


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_relative_links_resolve(page):
    assert not _broken_links(page), f"{page.relative_to(ROOT)}: broken links {_broken_links(page)}"


def test_link_checker_flags_missing_files_and_anchors(tmp_path):
    (tmp_path / "other.md").write_text("# A `code` title: here\n\n## Same\n\n## Same\n")
    page = tmp_path / "page.md"
    page.write_text(
        "[ok](other.md) [ok](other.md#a-code-title-here) [ok](other.md#same-1) [web](https://example.org/x)\n"
        "[gone](missing.md) [bad anchor](other.md#nope) `[in code](nowhere.md)`\n\n```\n[fenced](nowhere.md)\n```\n"
    )
    assert _broken_links(page) == ["missing.md (no such file)", "other.md#nope (no heading #nope in other.md)"]


def _api_module_rows() -> dict[str, str]:
    """docs/api.md's module table: each module the first column names -> the row's second column."""
    text = (ROOT / "docs" / "api.md").read_text()
    section = text.split("## Modules", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and len(cells) >= 2:
            for name in re.findall(r"`([\w.]+)`", cells[0]):
                rows[name] = "|".join(cells[1:])
    return rows


def test_api_module_table_names_every_module():
    """Every module of clarity_gym and agents is a row of docs/api.md's module table, or is named by its
    short name in its package's row."""
    rows, missing = _api_module_rows(), []
    for pkg in ("clarity_gym", "agents"):
        for f in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            name, parent, short = ".".join(parts), ".".join(parts[:-1]), parts[-1]
            if name in rows or (parent in rows and f"`{short}`" in rows[parent]):
                continue
            missing.append(name)
    assert not missing, f"docs/api.md's module table does not name: {missing}"
