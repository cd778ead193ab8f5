"""Every reference in the documentation resolves: the relative links of README.md and doc/
(with their #anchors), and every repository file name that README.md, CHANGELOG.rst, doc/ and
the package's docstrings cite. A renamed or removed file, a page not written, or a heading
retitled makes this fail with the citing file and the name."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", REPO / "CHANGELOG.rst",
         *sorted((REPO / "doc").glob("*.md"))]
SOURCES = sorted((REPO / "trackdyn_odom").rglob("*.py"))
#: the top-level entries of the repository a cited path may start with, and the package's
#: subpackages (``tools/io/files.py`` is ``trackdyn_odom/tools/io/files.py``)
TOP = ("config/", "doc/", "resource/", "test/", "trackdyn_odom/", ".ci/", "model/", "ros/",
       "tools/")
#: a cited path: starts with one of TOP, or is a bare file name of the repository's own kinds
PATH = re.compile(r"(?<![\w./~$-])((?:\.\./)*(?:%s)[\w./*-]*\w|[\w-]+\.(?:py|md|rst))(?![\w/])"
                  % "|".join(re.escape(t) for t in TOP))
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
#: file names of other projects that the texts name as such (not files of this repository)
FOREIGN = {"qos.py", "ekf.yaml", "userdoc.rst", "index.rst", "setup.bash"}

def _docstrings(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in [tree, *ast.walk(tree)]:
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                out.append((getattr(node, "lineno", 1), doc))
    return out


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = re.sub(r"[`*_]", lambda m: "_" if m.group() == "_" else "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    return {_slug(m.group(1)) for m in re.finditer(r"^#+\s+(.*)$", text, flags=re.M)}


def _exists(name: str, here: Path) -> bool:
    name = name.rstrip(".")
    if "*" in name:
        return any(REPO.glob(name)) or any(here.glob(name))
    if "/" not in name:        # a bare file name: somewhere in the repository
        return name in FOREIGN or any(p.name == name for p in REPO.rglob(name)
                                      if ".venv" not in p.parts and ".git" not in p.parts)
    return any((base / name).exists() for base in (REPO, here, REPO / "trackdyn_odom"))


def _cited(text: str) -> list[str]:
    # inside code blocks only the lines that name repository paths count (commands too)
    return [m.group(1) for m in PATH.finditer(text)]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(page):
    text = page.read_text()
    broken = []
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):          # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(target)
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            broken.append(target + " (no such heading)")
    assert not broken, f"{page.relative_to(REPO)}: {broken}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_file_a_page_names_exists(page):
    missing = sorted({n for n in _cited(page.read_text()) if not _exists(n, page.parent)})
    assert not missing, f"{page.relative_to(REPO)} names {missing}"


def test_every_file_a_docstring_names_exists():
    missing = []
    for src in SOURCES:
        for line, doc in _docstrings(src):
            missing += [f"{src.relative_to(REPO)}:{line}: {n}" for n in _cited(doc)
                        if not _exists(n, src.parent)]
    assert not missing, missing


def test_the_checks_see_what_they_check():
    """The patterns find links, paths and bare names, and a missing one is reported."""
    text = ("see [a](doc/none.md#x), `config/sand.yaml`, test/test_nothing.py, MODEL.md and "
            "tools/io/files.py; ~/ws/src and /opt/ros/jazzy/setup.bash are not ours")
    assert LINK.findall(text) == ["doc/none.md#x"]
    cited = _cited(text)
    assert set(cited) == {"doc/none.md", "config/sand.yaml", "test/test_nothing.py", "MODEL.md",
                          "tools/io/files.py"}, cited
    assert not any(c.startswith(("~", "/")) for c in cited)
    assert _exists("config/sand.yaml", REPO) and _exists("tools/io/files.py", REPO)
    assert not _exists("test/test_nothing.py", REPO)
    assert not _exists("MODEL.md", REPO)
    assert _slug("7. What this reading implies") == "7-what-this-reading-implies"
    assert _slug("With robot_localization: never fuse the gyro twice") == \
        "with-robot_localization-never-fuse-the-gyro-twice"
    assert "node-parameters" in _anchors(REPO / "doc" / "parameters.md")
