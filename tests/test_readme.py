"""The README and the pages of docs/: every link resolves, every linked number is the value of
the key it names, and the pages stay a user's documentation.

Pages checked: README.md, CHANGELOG.md and docs/*.md.  Links inside fenced code blocks are
not links and are skipped; http(s) and mailto links are not fetched.

A measured number is written as a link to the result file that holds it, with a JSON Pointer
(RFC 6901) to its key as the fragment:

    [32.34 dB](docs/results/voxels_10min.json#/values/final_val_psnr)     from README.md
    [32.34 dB](results/voxels_10min.json#/values/final_val_psnr)          from docs/*.md

Conventions (what `shown_as` and `unit_fits` check):
- The path is relative to the page that links it, as a Markdown viewer resolves it.
- The pointer is resolved against the whole file (so a result written by
  figures.save_result has its numbers under /values; the top-level /peak_rss_mb and
  /machine/load_1min are keys too).  It is written as a URI fragment: percent-encoded
  (a space is %20, '^' %5E, '+' %2B, '(' %28, ')' %29, ',' %2C), with '~0' for '~' and '~1'
  for '/' inside a key, as RFC 6901 says; a list element is its index: /values/map_2d/5/psnr.
- The link text holds exactly one number.  It must equal the value rounded to the decimals
  shown ("32.34" for 32.3435, "0.6780" for 0.678, "1182" for 1182); thousands may be grouped
  with commas ("12,523").  A number in scientific notation ("1.04e-4") is the value rounded to
  the significant digits shown.  A number followed by '%' is the value times 100.  No other
  conversion: a value stored in seconds is shown in seconds, MB in MB.  A boolean or a string
  is never a number.
- A unit written after the number must fit the key: 'dB' a key whose pointer names psnr, 'ms' a
  pointer that names ms, 'MB' one that names mb, 's' (seconds) one that names seconds
  (`_s`, `sec`, `seconds`).  So an SSIM shown as dB, or a time shown as a PSNR, fails.
- A link with a number in its text that goes to a .json file must carry a pointer: a number
  linked to a whole file could be any value in it.
"""
import json
import re
from pathlib import Path
from urllib.parse import unquote

import pytest
from tests.helpers import ROOT

PAGES = ["README.md", "CHANGELOG.md"] + sorted(
    str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))
CODE_DIRS = ("numpynerf", "demos", "benchmarks")

FIT_FOX = "python -m pip install -e . && python demos/fit_fox.py"
RUN_TESTS = 'python -m pip install -e ".[test]" && python -m pytest'

LINK = re.compile(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)
NUMBER = re.compile(r"(?<![\w.])-?\d+(?:,\d{3})*(?:\.\d+)?(?:e[-+]?\d+)?%?")
UNITS = {  # unit after the number -> what the pointer must name
    "dB": re.compile(r"psnr", re.I),
    "ms": re.compile(r"ms", re.I),
    "MB": re.compile(r"mb", re.I),
    "s": re.compile(r"(^|_|/)s(_|/|$)|sec|seconds", re.I),
}
UNIT_AFTER = re.compile(r"^\s*(dB|ms|MB|s)\b")

# Development history belongs in CHANGELOG.md and git log, not in the README, docs/ or code.
HISTORY = [re.compile(p, re.I) for p in (
    r"\bissue\s*#?\d+",
    r"\b(this|previous|earlier|older) versions?\b",
    r"\bthis session\b",
    r"\bwhen it was the default\b",
    r"\bkept under (a )?new names?\b",
    r"\b(previous|old|older) (\w+ )?preset\b",
    r"\bbefore the (last )?(change|refactor)\b",
    r"\bwas not run for\b",
    r"\bWIP\b",
)]


# ---- reading pages ---------------------------------------------------------------------------

def page_text(page: str) -> str:
    return (ROOT / page).read_text(encoding="utf-8")


def links_of(page: str) -> list:
    """(is_image, text, target) of every Markdown link of a page, code blocks left out."""
    text = FENCE.sub("", page_text(page))
    return [(bang == "!", label, target) for bang, label, target in LINK.findall(text)]


def is_external(target: str) -> bool:
    return target.startswith(("http://", "https://", "mailto:"))


def split_target(page: str, target: str):
    """The file a link names (relative to its page) and its fragment ('' when none)."""
    path, _, fragment = target.partition("#")
    file = (ROOT / page).parent / unquote(path) if path else ROOT / page
    return file.resolve(), fragment


def anchors_of(page: Path) -> set:
    """The heading anchors of a Markdown page, as GitHub makes them (lower case, punctuation
    dropped, spaces to hyphens; a repeated heading gets -1, -2, ...)."""
    anchors, seen = set(), {}
    for line in FENCE.sub("", page.read_text(encoding="utf-8")).splitlines():
        if line.startswith("#"):
            slug = re.sub(r"[^\w\- ]", "", line.lstrip("#").strip().lower()).replace(" ", "-")
            anchors.add(slug if slug not in seen else f"{slug}-{seen[slug]}")
            seen[slug] = seen.get(slug, 0) + 1
    return anchors


def numbers_in(text: str) -> list:
    return [m.group(0) for m in NUMBER.finditer(text)]


# ---- JSON pointers and numbers ---------------------------------------------------------------

def resolve_pointer(document, fragment: str):
    """The value a URI-fragment JSON Pointer (RFC 6901, section 6) names in `document`."""
    pointer = unquote(fragment)
    if pointer == "":
        return document
    if not pointer.startswith("/"):
        raise KeyError(f"a JSON Pointer starts with '/': {fragment!r}")
    value = document
    for token in pointer[1:].split("/"):
        token = token.replace("~1", "/").replace("~0", "~")
        if isinstance(value, list):
            if not token.isdigit() or int(token) >= len(value):
                raise KeyError(f"no element {token!r} in a list of {len(value)}")
            value = value[int(token)]
        elif isinstance(value, dict):
            if token not in value:
                raise KeyError(f"no key {token!r} (keys: {', '.join(map(str, value))})")
            value = value[token]
        else:
            raise KeyError(f"{token!r} below a {type(value).__name__}")
    return value


def shown_as(value, written: str) -> bool:
    """True when `value` is what `written` shows (see the module docstring)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    value, written = float(value), written.replace(",", "")
    if written.endswith("%"):
        value, written = value * 100, written[:-1]
    if "e" in written.lower():
        mantissa = written.lower().split("e")[0]
        digits = len(mantissa.split(".")[1]) if "." in mantissa else 0
        return float(f"{value:.{digits}e}") == float(written)
    decimals = len(written.split(".")[1]) if "." in written else 0
    return abs(round(value, decimals) - float(written)) < 10 ** -(decimals + 6)


def unit_fits(after: str, fragment: str) -> bool:
    """True unless a unit follows the number and the pointer does not name what it measures."""
    unit = UNIT_AFTER.match(after)
    return unit is None or bool(UNITS[unit.group(1)].search(unquote(fragment)))


def check_number_link(page: str, text: str, target: str) -> str:
    """'' when the number of a link is the value of its key, else what is wrong."""
    file, fragment = split_target(page, target)
    where = f"{page}: [{text}]({target})"
    found = numbers_in(text)
    if len(found) != 1:
        return f"{where}: a linked number's text holds one number, not {len(found)}"
    if not fragment:
        return f"{where}: no JSON Pointer: name the key, e.g. #/values/final_val_psnr"
    if not file.is_file():
        return f"{where}: {file.relative_to(ROOT)} does not exist"
    try:
        value = resolve_pointer(json.loads(file.read_text()), fragment)
    except KeyError as e:
        return f"{where}: the pointer does not resolve: {e}"
    written = found[0]
    if not shown_as(value, written):
        return f"{where}: the key holds {value!r}, not {written}"
    after = text[text.index(written) + len(written):]
    if not unit_fits(after, fragment):
        return f"{where}: the unit '{after.strip()}' does not fit the key {unquote(fragment)}"
    return ""


def number_links(page: str) -> list:
    """The links of a page whose text holds a number and whose target is a .json file."""
    return [(text, target) for image, text, target in links_of(page)
            if not image and not is_external(target) and numbers_in(text)
            and target.partition("#")[0].endswith(".json")]


# ---- the README's shape ----------------------------------------------------------------------

def test_readme_keeps_the_two_commands():
    readme = page_text("README.md").splitlines()
    for command in (FIT_FOX, RUN_TESTS):
        assert command in (line.strip() for line in readme), f"README lost `{command}`"


def test_readme_test_command_is_what_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert RUN_TESTS in (line.strip() for line in ci), ".ci/run does not run the README's command"


def test_readme_is_short():
    lines = page_text("README.md").count("\n")
    assert lines <= 200, f"README.md has {lines} lines; a user's page is at most 200"


def test_readme_links_every_docs_page():
    linked = {split_target("README.md", t)[0] for _, _, t in links_of("README.md")}
    for page in PAGES:
        if page.startswith("docs/"):
            assert (ROOT / page).resolve() in linked, f"README does not link {page}"


# ---- links and numbers -----------------------------------------------------------------------

@pytest.mark.parametrize("page", PAGES)
def test_every_link_target_exists(page):
    if not (ROOT / page).is_file():
        pytest.fail(f"{page} does not exist")
    for _, text, target in links_of(page):
        if is_external(target):
            continue
        file, fragment = split_target(page, target)
        assert file.exists(), f"{page}: [{text}]({target}): {file} does not exist"
        if file.suffix == ".md" and fragment:
            assert fragment in anchors_of(file), (
                f"{page}: [{text}]({target}): no heading #{fragment} in {file.name}")


@pytest.mark.parametrize("page", PAGES)
def test_every_linked_number_is_the_value_of_its_key(page):
    problems = [p for text, target in number_links(page) if (p := check_number_link(page, text,
                                                                                    target))]
    assert not problems, "\n".join(problems)


def test_readme_links_its_headline_numbers():
    assert len(number_links("README.md")) >= 8, "the README links its headline numbers"


def test_the_checker_catches_a_wrong_number():
    assert shown_as(26.3987, "26.40") and not shown_as(26.41, "26.40")
    assert shown_as(12523, "12,523") and shown_as(0.678, "0.6780") and not shown_as(True, "1")
    assert shown_as(0.00010361, "1.04e-4") and not shown_as(0.00010361, "1.1e-4")
    assert shown_as(0.2628, "26.28%")
    assert numbers_in("1,079 iterations, 0.56 s") == ["1,079", "0.56"]
    # the right number in the wrong row: 17.04 dB is the cpu MLP's, not the dense MLP's
    sva = "docs/results/speed_vs_accuracy_quick.json#/values/nerf/"
    right = sva + "grid%20w128%20%28cpu%20preset%29/final_val_psnr"
    wrong = sva + "dense%20w128%2C%2032%20samples/final_val_psnr"
    assert check_number_link("README.md", "17.04 dB", right) == ""
    assert "holds 13.773" in check_number_link("README.md", "17.04 dB", wrong)
    # a whole file, a key that is not there, a unit that does not fit the key
    vox = "docs/results/voxels_10min.json"
    assert "no JSON Pointer" in check_number_link("README.md", "32.34 dB", vox)
    assert "does not resolve" in check_number_link("README.md", "32.34 dB", vox + "#/psnr")
    assert "unit" in check_number_link("README.md", "0.9695 dB", vox + "#/values/final_val_ssim")
    assert check_number_link("README.md", "0.9695", vox + "#/values/final_val_ssim") == ""


def test_json_pointer_escapes():
    doc = {"a/b": {"m~n": [10, {"k l": 3}]}}
    assert resolve_pointer(doc, "/a~1b/m~0n/1/k%20l") == 3
    assert resolve_pointer(doc, "/a~1b/m~0n/0") == 10
    with pytest.raises(KeyError):
        resolve_pointer(doc, "/a~1b/m~0n/2")


# ---- no development history ------------------------------------------------------------------

def history_hits(paths) -> list:
    hits = []
    for path in paths:
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if any(p.search(line) for p in HISTORY):
                hits.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    return hits


def test_no_development_history_in_the_docs():
    """README.md and docs/*.md describe the program; what changed when is CHANGELOG.md's."""
    pages = [ROOT / p for p in PAGES if p != "CHANGELOG.md"]
    hits = history_hits(pages)
    assert not hits, "development history in the docs:\n" + "\n".join(hits)


def test_no_development_history_in_the_code():
    """The code's comments and docstrings describe the code, not how it got there."""
    files = sorted(f for d in CODE_DIRS for f in (ROOT / d).rglob("*.py"))
    hits = history_hits(files)
    assert not hits, "development history in the code:\n" + "\n".join(hits)


def test_the_history_check_catches_history():
    assert any(p.search("as in the previous version") for p in HISTORY)
    assert any(p.search("(issue 11)") for p in HISTORY)
    assert not any(p.search("the previous checkpoint is kept") for p in HISTORY)


def test_heading_anchors():
    anchors = anchors_of(ROOT / "docs" / "voxels.md")
    assert "where-a-steps-time-goes" in anchors and "why-the-learning-rate-stays-constant" in anchors


def learning_path(page: str) -> list:
    """(file, test name or None) for every file and test a reading path names: in each table
    row, `tests/X.py::name` or `numpynerf/X.py` or `demos/X.py` sets the file, a bare
    `test_name` after it names a test of the last tests/ file named in that row."""
    named = []
    for line in page_text(page).splitlines():
        if not line.startswith("|"):
            continue
        current = None
        line = re.sub(r"\[`[^`]+`\]\(([^)]+)\)", r"`\1`", line)   # a linked file: its path
        for token in re.findall(r"`([^`]+)`", line):
            path, _, name = token.partition("::")
            if re.fullmatch(r"(tests|numpynerf|demos)/[\w/]+\.py|(tests|numpynerf)/[\w/]+/", path):
                current = path if path.startswith("tests/") else current
                named.append((path, name or None))
            elif re.fullmatch(r"test_\w+", token) and current:
                named.append((current, token))
    return named


@pytest.mark.parametrize("page", ["docs/learn.md", "README.md"])
def test_the_learning_path_names_files_and_tests_that_exist(page):
    named = learning_path(page)
    assert len({f for f, _ in named if f.startswith("tests/")}) >= 10, named
    for path, name in named:
        assert (ROOT / path).exists(), f"{page}: {path} does not exist"
        if name:
            source = (ROOT / path).read_text(encoding="utf-8")
            assert re.search(rf"^def {name}\(", source, re.M), f"{page}: no {path}::{name}"


@pytest.mark.parametrize("page, part1", [("docs/learn.md", "train/fit2d.py"),
                                         ("README.md", "fields/field2d.py")])
def test_the_path_takes_the_assignment_in_its_order(page, part1):
    """encoding -> layers -> optim -> the 2D fit -> cameras -> rays -> the NeRF MLP -> volrend
    -> the pipeline -> the trainer, each named with its test."""
    order = ["nn/encoding.py", "nn/layers.py", "nn/optim.py", part1,
             "render/cameras.py", "render/rays.py", "fields/mlp.py", "render/volrend.py",
             "render/pipeline.py", "train/trainer.py"]
    files = [f for f, _ in learning_path(page)]
    at = [files.index(f"numpynerf/{name}") for name in order]
    assert at == sorted(at), dict(zip(order, at))
    for name in order:
        sub, module = name.split("/")
        assert f"tests/{sub}/test_{module}" in files, name
