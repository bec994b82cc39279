"""The documentation site (docs/, built by Sphinx in CI), checked without building it: the API reference names every
public name, and every page is reachable from the root page's toctrees."""

from __future__ import annotations

import re
import runpy
from fnmatch import fnmatch
from pathlib import Path

import pytest

import sb3_dtsinfer
import sb3_dtsinfer.envs

DOCS = Path(__file__).parents[1] / "docs"
API = DOCS / "api"
SOURCE_SUFFIXES = (".md", ".rst")
# autodoc and Python-domain directives that document one object: ".. autoclass:: DTSInfer"
OBJECT_DIRECTIVE = re.compile(r"^\.\. (?:auto(?:class|function|data|method|attribute|exception)|py:\w+):: +(\S+)")
MODULE_DIRECTIVE = re.compile(r"^\.\. (?:currentmodule|automodule|py:module):: +(\S+)")
MEMBERS_OPTION = re.compile(r"^ +:members: *(.*)$")
# a toctree: a MyST fence ("```{toctree}" ... "```") or a reST directive (".. toctree::" and its indented block)
MYST_BLOCK = re.compile(r"^(`{3,}|~{3,})\{(toctree|include)\}[ \t]*(.*)$")
RST_BLOCK = re.compile(r"^\.\. (toctree|include):: *(.*)$")


def documented_objects() -> tuple[set[str], dict[str, set[str]]]:
    """The fully qualified names that docs/api/*.rst documents, and per documented class the members it lists.

    :return: the names, and class name -> the names of its ``:members:`` option (empty: all)
    """
    names: set[str] = set()
    members: dict[str, set[str]] = {}
    for page in sorted(API.glob("*.rst")):
        module, last = None, None
        for line in page.read_text(encoding="utf-8").splitlines():
            if match := MODULE_DIRECTIVE.match(line):
                module = match.group(1)
                names.add(module)
            elif match := OBJECT_DIRECTIVE.match(line):
                target = match.group(1)
                last = target if target.startswith("sb3_dtsinfer.") or module is None else f"{module}.{target}"
                names.add(last)
            elif (match := MEMBERS_OPTION.match(line)) and last is not None:
                members[last] = {name.strip() for name in match.group(1).split(",") if name.strip()}
    return names, members


def site_config() -> dict:
    """The names docs/conf.py defines (it imports only the package's version)."""
    return runpy.run_path(str(DOCS / "conf.py"))


def site_sources() -> set[Path]:
    """The pages Sphinx reads: every .md and .rst under docs/ that ``exclude_patterns`` does not exclude."""
    excluded = site_config()["exclude_patterns"]
    sources = set()
    for path in DOCS.rglob("*"):
        if path.suffix not in SOURCE_SUFFIXES or not path.is_file():
            continue
        relative = path.relative_to(DOCS).as_posix()
        if not any(fnmatch(relative, pattern) or relative.startswith(f"{pattern}/") for pattern in excluded):
            sources.add(path)
    return sources


def directive_blocks(page: Path) -> list[tuple[str, str, list[str]]]:
    """The toctree and include directives of a page: (name, argument, the lines of its body without options)."""
    lines = page.read_text(encoding="utf-8").splitlines()
    blocks = []
    index = 0
    while index < len(lines):
        line = lines[index]
        if match := MYST_BLOCK.match(line):
            fence, name, argument = match.groups()
            body = []
            index += 1
            while index < len(lines) and not lines[index].startswith(fence):
                body.append(lines[index])
                index += 1
        elif match := RST_BLOCK.match(line):
            name, argument = match.groups()
            body = []
            index += 1
            while index < len(lines) and (not lines[index].strip() or lines[index].startswith((" ", "\t"))):
                body.append(lines[index])
                index += 1
        else:
            index += 1
            continue
        entries = [entry.strip() for entry in body if entry.strip() and not entry.strip().startswith(":")]
        blocks.append((name, argument.strip(), entries))
    return blocks


def resolve(page: Path, target: str, suffixes: tuple[str, ...] = SOURCE_SUFFIXES) -> Path | None:
    """The file that ``target`` (a toctree entry or an include path, relative to ``page`` or to docs/ with a leading
    ``/``) names on ``page``."""
    if match := re.fullmatch(r".*<(.+)>", target):  # "Title <path>"
        target = match.group(1)
    base = DOCS / target.lstrip("/") if target.startswith("/") else page.parent / target
    for candidate in (base, *(base.with_name(base.name + suffix) for suffix in suffixes)):
        if candidate.is_file():
            return candidate.resolve()
    return None


def test_api_reference_names_every_public_name():
    names, _ = documented_objects()
    public = [f"sb3_dtsinfer.{name}" for name in sb3_dtsinfer.__all__]
    public += [f"sb3_dtsinfer.envs.{name}" for name in sb3_dtsinfer.envs.__all__]
    missing = [name for name in public if name not in names]
    assert not missing, f"public names without an entry in docs/api/*.rst: {missing}"


@pytest.mark.parametrize("algorithm", ["DTSInfer", "PEARL", "MAML", "ProMP"])
def test_api_reference_documents_the_algorithms_methods(algorithm):
    _, members = documented_objects()
    listed = members.get(f"sb3_dtsinfer.{algorithm}")
    assert listed is not None, f"docs/api: no :members: option on {algorithm}"
    for method in ("learn", "save", "load", "adapt"):
        assert hasattr(getattr(sb3_dtsinfer, algorithm), method)
        assert not listed or method in listed, f"docs/api: {algorithm}.{method} is not among its :members:"


def test_every_page_is_reachable_from_the_root_toctree():
    sources = site_sources()
    root = (DOCS / (site_config()["root_doc"] + ".md")).resolve()
    assert root in {source.resolve() for source in sources}
    reachable, queue = {root}, [root]
    while queue:
        page = queue.pop()
        for name, _, entries in directive_blocks(page):
            if name != "toctree":
                continue
            for entry in entries:
                target = resolve(page, entry)
                assert target is not None, f"{page.relative_to(DOCS)}: toctree entry {entry!r} names no page"
                if target not in reachable:
                    reachable.add(target)
                    queue.append(target)
    unreachable = sorted(str(source.relative_to(DOCS)) for source in sources if source.resolve() not in reachable)
    assert not unreachable, f"pages in no toctree reachable from the root page: {unreachable}"


def test_excluded_guides_are_included_by_a_page():
    """Pages kept out of the build as pages of their own (``exclude_patterns``) are in the site through an include."""
    included = set()
    for page in site_sources():
        for name, argument, _ in directive_blocks(page):
            if name == "include" and (target := resolve(page, argument, ())) is not None:
                included.add(target)
    for guide in ("task_families.md",):
        assert (DOCS / guide).resolve() in included, f"docs/{guide} is included by no page"


@pytest.mark.parametrize(
    "note",
    [
        "results.md",
        "results/medium/report.md",
        "throughput.md",
        "pointnav_investigation.md",
        "pearl_reference.md",
        "gradient_meta.md",
        "architecture.md",
    ],
)
def test_results_and_studies_are_pages(note):
    assert (DOCS / note).resolve() in {source.resolve() for source in site_sources()}


def include_markers(page: Path) -> list[tuple[Path, dict[str, str]]]:
    """The MyST includes of ``page`` that cut their file: (the included file, ``{option: quoted text}`` of their
    ``:start-after:`` and ``:end-before:``)."""
    lines = page.read_text(encoding="utf-8").splitlines()
    cuts = []
    for index, line in enumerate(lines):
        if (match := MYST_BLOCK.match(line)) and match.group(2) == "include":
            options = {}
            for option_line in lines[index + 1 :]:
                option = re.match(r'^:(start-after|end-before): +"(.*)"$', option_line)
                if option is None:
                    break
                options[option.group(1)] = option.group(2)
            if options:
                cuts.append((resolve(page, match.group(3).strip(), ()), options))
    return cuts


def test_cut_includes_find_their_markers_once_and_in_order():
    """A ``:start-after:`` or ``:end-before:`` text that the included file lost (a regenerated report) or holds twice
    would include the wrong part, or fail the site's build only."""
    cuts = [(page, target, options) for page in site_sources() for target, options in include_markers(page)]
    assert cuts, "no include with :start-after: / :end-before: found (the overview includes the report's tables)"
    for page, target, options in cuts:
        assert target is not None, f"{page.relative_to(DOCS)}: an include names no file"
        text = target.read_text(encoding="utf-8")
        for option, marker in options.items():
            assert text.count(marker) == 1, f"{page.relative_to(DOCS)}: {option} {marker!r} is not once in {target}"
        if len(options) == 2:
            assert text.index(options["start-after"]) < text.index(options["end-before"]), page


def test_results_overview_types_no_result_table():
    """The overview's per-family results are the report's tables, included, not typed by hand."""
    text = (DOCS / "results_overview.md").read_text(encoding="utf-8")
    section = text.split("## Ours against the paper, per family", 1)[1].split("\n## ", 1)[0]
    typed = [line for line in section.splitlines() if line.startswith("|")]
    assert not typed, f"table rows typed into the overview's per-family section: {typed[:2]}"
    assert "{include} results/medium/report.md" in section
