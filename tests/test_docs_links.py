"""The README and docs/ point only at things that exist, and cite nothing outside the repository.

Checked in README.md and every docs/**/*.md:
* every relative Markdown link or image resolves to a file or folder, relative to the page;
  a ``#anchor`` into a Markdown page names one of its headings (GitHub's anchor rule);
* every path written in backticks or in a code block that starts with a top-level entry of the
  repository (``core/fit/terms.py``, ``benchmarks/eval_benchmark.py``, ``assets/``) exists;
* no page cites the developers' private notes or issue numbers;
* the README stays short.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README_MAX_LINES = 200

# Names of documents that are not in the repository, and issue numbers: never cited.
# (The names are written in pieces so that this file does not cite them either.)
FORBIDDEN = [re.compile(p, re.I) for p in ("method" + r"-spec", "contracts" + r"\.md", "blender" + r"-notes",
                                           r"\bissue\s*#\s*\d+", r"(?<![\w/`(,])#\d+\b")]
# (``#0`` and ``(#0:4)`` are frame selections, written in code or brackets: not issue numbers.)


def pages() -> list[Path]:
    docs = sorted((ROOT / "docs").rglob("*.md"))
    return [ROOT / "README.md", *docs]


def _ids(paths):
    return [str(p.relative_to(ROOT)) for p in paths]


FENCE = re.compile(r"^(```|~~~)(.*?)$(.*?)^\1\s*$", re.M | re.S)
LINK = re.compile(r"!?\[(?:[^\]\\]|\\.)*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HTML_SRC = re.compile(r"<(?:img|a)\b[^>]*?\b(?:src|href)=\"([^\"]+)\"", re.I)
INLINE_CODE = re.compile(r"`([^`\n]+)`")


def split_code(text: str) -> tuple[str, list[tuple[str, str]]]:
    """(the page without its fenced code blocks, [(info string, block body)])."""
    blocks = [(m.group(2).strip(), m.group(3)) for m in FENCE.finditer(text)]
    return FENCE.sub("", text), blocks


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to '-'."""
    h = re.sub(r"`|\*\*|__", "", heading.strip().lower())
    h = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", h)
    h = re.sub(r"[^\w\- ]", "", h)
    return h.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    prose, _ = split_code(page.read_text(encoding="utf-8"))
    seen: dict[str, int] = {}
    out = set()
    for m in re.finditer(r"^#{1,6}\s+(.+?)\s*#*\s*$", prose, re.M):
        s = slug(m.group(1))
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def top_level() -> set[str]:
    """Names of the repository's top-level files and folders (not hidden ones)."""
    return {p.name for p in ROOT.iterdir() if not p.name.startswith(".")} - {"out", "data", "build", "dist"}


def repo_paths(text: str, tops: set[str]) -> list[str]:
    """Paths in backticks or code blocks that start with a top-level entry of the repository.
    Placeholders (``<rec>``, ``*``, ``{a,b}``, ``...``, ``$VAR``) are not paths; they are skipped."""
    prose, blocks = split_code(text)
    candidates = []
    for m in INLINE_CODE.finditer(prose):
        candidates.extend(m.group(1).split())
    for info, body in blocks:
        if info == "layers":  # module names, not paths
            continue
        candidates.extend(body.split())
    out = []
    for token in candidates:
        token = token.strip("\"'(),;:")
        if "/" not in token and not token.endswith((".py", ".md", ".toml", ".txt")):
            continue
        if re.search(r"[<>*{}$]|\.\.\.|^-|=|://", token):
            continue
        first = token.split("/", 1)[0]
        if first in tops:
            out.append(token)
    return out


@pytest.mark.parametrize("page", pages(), ids=_ids(pages()))
def test_relative_links_resolve(page):
    prose, _ = split_code(page.read_text(encoding="utf-8"))
    targets = LINK.findall(prose) + HTML_SRC.findall(prose)
    broken = []
    for target in targets:
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target}: no heading with the anchor #{anchor}")
    assert not broken, f"{page.relative_to(ROOT)}: " + "; ".join(broken)


@pytest.mark.parametrize("page", pages(), ids=_ids(pages()))
def test_named_repository_paths_exist(page):
    tops = top_level()
    missing = sorted({p for p in repo_paths(page.read_text(encoding="utf-8"), tops)
                      if not (ROOT / p).exists()})
    assert not missing, f"{page.relative_to(ROOT)} names paths that do not exist: {', '.join(missing)}"


@pytest.mark.parametrize("page", pages(), ids=_ids(pages()))
def test_no_citations_from_outside_the_repository(page):
    text = page.read_text(encoding="utf-8")
    found = [m.group(0) for rx in FORBIDDEN for m in rx.finditer(text)]
    assert not found, f"{page.relative_to(ROOT)} cites {found}"


def test_readme_is_short():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES})"


def test_the_checks_catch_what_they_should(tmp_path):
    """Known answers for the helpers: a broken link, a missing path, a placeholder, an anchor."""
    tops = {"core", "docs"}
    text = ("See `core/fit/terms.py`, `core/nope.py`, `out/<rec>/x.ply`, `docs/*.md`, `make dist`.\n"
            "```sh\n.venv/bin/python core/run.py --out out/x\n```\n```layers\nfit: core.fit\n```\n")
    assert repo_paths(text, tops) == ["core/fit/terms.py", "core/nope.py", "core/run.py"]
    assert slug("C. Volume matching and the `scene` terms") == "c-volume-matching-and-the-scene-terms"
    page = tmp_path / "p.md"
    page.write_text("# A. Free zone\n\n```\n# not a heading\n```\n## A. Free zone\n")
    assert anchors(page) == {"a-free-zone", "a-free-zone-1"}
    assert LINK.findall("![x](docs/a.png) and [y](b.md#c) and [z](https://e.org)") == [
        "docs/a.png", "b.md#c", "https://e.org"]
    assert [rx.pattern for rx in FORBIDDEN if rx.search("as in issue #7")] != []
    assert not any(rx.search("C# and section C") for rx in FORBIDDEN)
    assert not any(rx.search("frames `#0` and (#0:4) and 00003,#0") for rx in FORBIDDEN)
    assert any(rx.search("fixed in #12") for rx in FORBIDDEN)


def code_files() -> list[Path]:
    """The project's source and config files (what a reader opens next to the docs)."""
    out = [ROOT / "batch_fit.py", ROOT / "__init__.py", ROOT / "Makefile", ROOT / "pyproject.toml"]
    for top in ("core", "fz_blender_addon", "operators", "benchmarks", "tools", "tests", "assets"):
        out += sorted(p for p in (ROOT / top).rglob("*") if p.suffix in (".py", ".toml", ".md"))
    return [p for p in out if p.is_file()]


def test_code_names_only_paths_that_exist():
    """Comments and docstrings cite files of the repository that are there (``core/x.py``)."""
    tops = top_level()
    this = Path(__file__).resolve()
    missing = []
    for f in code_files():
        if f.resolve() == this:  # its own known-answer examples
            continue
        for p in repo_paths(f.read_text(encoding="utf-8"), tops):
            if not (ROOT / p).exists() and not p.startswith(("out/", "data/", "build/", "dist/")):
                missing.append(f"{f.relative_to(ROOT)}: {p}")
    assert not missing, "paths named in code that do not exist:\n" + "\n".join(sorted(set(missing)))


def test_code_cites_nothing_outside_the_repository():
    this = Path(__file__).resolve()
    found = [f"{f.relative_to(ROOT)}: {m.group(0)}" for f in code_files() if f.resolve() != this
             for rx in FORBIDDEN[:4] for m in rx.finditer(f.read_text(encoding="utf-8"))]
    assert not found, "citations of documents outside the repository:\n" + "\n".join(found)
