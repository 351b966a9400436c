"""The layout of the package and of its tests (tests/README.md says why):

(a) every module numpynerf/SUB/NAME.py has its test module tests/SUB/test_NAME.py (and
    numpynerf/NAME.py tests/test_NAME.py; __main__.py is tests/test_main.py), or a line
    `- SUB/NAME.py: what tests it` in the last section of tests/README.md; every folder of
    test modules is a package, so that same-named test modules of two chapters do not clash;
(b) the fields are maths: a module of numpynerf/fields/ imports from numpynerf only
    numpynerf.nn and the parts the fields share -- base.py (the Field interface),
    color_heads.py (the colour heads), interp.py, lattice.py and total_variation.py (the
    lattice maths) -- never another field (mlp, voxels, tensorf, hashgrid, field2d, grid2d,
    environment), the renderer or training;
(c) no module of numpynerf/ is longer than MAX_LINES lines;
(d) no comment or docstring in tests/ names a .py or .md file that does not exist.
"""
import ast
import io
import os
import re
import tokenize

from tests.helpers import ROOT

PACKAGE, TESTS = ROOT / "numpynerf", ROOT / "tests"
MAX_LINES = 400
FIELDS_SHARE = ("base", "color_heads", "interp", "lattice", "total_variation",
                "tensorf_layout")     # TensoRF's own names and shapes, split from tensorf.py
README_LINE = re.compile(r"^- `?([\w/]+\.py)`?: \S")


def modules():
    """Every module of the package but the packages' __init__.py, as paths under numpynerf/."""
    return sorted(p.relative_to(PACKAGE) for p in PACKAGE.rglob("*.py")
                  if p.name != "__init__.py")


def mirror_of(module):
    """tests/SUB/test_NAME.py for SUB/NAME.py (NAME without a dunder's underscores)."""
    return TESTS / module.parent / f"test_{module.stem.strip('_')}.py"


README_SECTION = "## Modules without a test module of their own"


def readme_lines() -> dict:
    """{SUB/NAME.py: what tests it}: the `- SUB/NAME.py: ...` lines of tests/README.md's
    section README_SECTION."""
    text = (TESTS / "README.md").read_text()
    assert README_SECTION in text, f"tests/README.md has no section {README_SECTION!r}"
    section = text.split(README_SECTION, 1)[1].split("\n## ", 1)[0]
    return {m.group(1): line for line in section.splitlines() if (m := README_LINE.match(line))}


def test_every_module_has_its_test_module_or_a_line_in_the_readme():
    said = readme_lines()
    missing = [str(m) for m in modules() if not mirror_of(m).is_file()
               and m.as_posix() not in said]
    assert not missing, ("no tests/SUB/test_NAME.py and no `- SUB/NAME.py: ...` line in "
                         f"tests/README.md for: {', '.join(missing)}")


def test_the_readme_names_modules_that_exist():
    gone = [name for name in readme_lines() if not (PACKAGE / name).is_file()]
    assert not gone, f"tests/README.md names modules that are not in numpynerf/: {gone}"


def test_every_folder_of_test_modules_is_a_package():
    folders = {p.parent for p in TESTS.rglob("test_*.py")}
    loose = sorted(str(f.relative_to(ROOT)) for f in folders if not (f / "__init__.py").is_file())
    assert not loose, f"folders of test modules without an __init__.py: {loose}"


def numpynerf_imports(path, package=PACKAGE) -> set:
    """The numpynerf modules (dotted names) that the module at path, in the package folder
    `package`, imports anywhere in it (function-level imports too)."""
    here = "numpynerf." + ".".join(path.relative_to(package).with_suffix("").parts)
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:                                  # relative: from the module's package
                base = ".".join(here.split(".")[:-node.level] + ([base] if base else []))
            found.add(base)
            for a in node.names:                            # from a package: its modules too
                if (package.parent / base.replace(".", "/") / f"{a.name}.py").is_file():
                    found.add(f"{base}.{a.name}")
    return {name for name in found if name == "numpynerf" or name.startswith("numpynerf.")}


def allowed_in_a_field(name: str) -> bool:
    return (name == "numpynerf.nn" or name.startswith("numpynerf.nn.")
            or name == "numpynerf.fields"                   # the package's __init__
            or name in {f"numpynerf.fields.{m}" for m in FIELDS_SHARE})


def test_the_fields_import_only_the_shared_maths_and_nn():
    wrong = {}
    for path in sorted((PACKAGE / "fields").glob("*.py")):
        if path.name == "__init__.py":
            continue
        bad = sorted(n for n in numpynerf_imports(path) if not allowed_in_a_field(n))
        if bad:
            wrong[path.name] = bad
    assert not wrong, f"fields/ modules importing what fields do not share: {wrong}"


def test_the_import_check_sees_every_spelling_of_an_import(tmp_path):
    """On a made-up package: absolute, from-package, relative and function-level imports are
    all seen, and the ones a field may not make are refused."""
    package = tmp_path / "numpynerf"
    for name in ("fields/interp.py", "fields/mlp.py", "fields/tensorf.py", "render/pipeline.py"):
        (package / name).parent.mkdir(parents=True, exist_ok=True)
        (package / name).write_text("")
    made_up = package / "fields" / "made_up.py"
    made_up.write_text("import numpy as np\nfrom numpynerf.fields import interp, mlp\n"
                       "from . import tensorf\nfrom .interp import gather\n"
                       "from numpynerf.nn.layers import mlp as layers\n\n\ndef f():\n"
                       "    from numpynerf.render import pipeline\n"
                       "    import numpynerf.train.runs\n")
    names = numpynerf_imports(made_up, package)
    assert names == {"numpynerf.fields", "numpynerf.fields.interp", "numpynerf.fields.mlp",
                     "numpynerf.fields.tensorf", "numpynerf.nn.layers", "numpynerf.render",
                     "numpynerf.render.pipeline", "numpynerf.train.runs"}
    assert sorted(n for n in names if not allowed_in_a_field(n)) == [
        "numpynerf.fields.mlp", "numpynerf.fields.tensorf", "numpynerf.render",
        "numpynerf.render.pipeline", "numpynerf.train.runs"]


def test_no_module_is_longer_than_max_lines():
    lengths = {str(p.relative_to(ROOT)): len(p.read_text().splitlines())
               for p in PACKAGE.rglob("*.py")}
    long = {name: n for name, n in lengths.items() if n > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


# ---------------------------------------------------------------- (d) files named in tests/
FILE_NAME = re.compile(r"[\w./-]*\w\.(?:md|py)\b")
PLACEHOLDER = re.compile(r"(?<![A-Za-z])(?:NAME|SUB|X)(?![A-Za-z])")   # demos/NAME.py


def comments_and_docstrings(source: str) -> list:
    texts = [tok.string for tok in tokenize.generate_tokens(io.StringIO(source).readline)
             if tok.type == tokenize.COMMENT]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            texts.append(ast.get_docstring(node, clean=False) or "")
    return texts


def repository_files() -> set:
    """Paths (relative to the repository) of its .py and .md files, hidden folders aside."""
    out = set()
    for folder, subfolders, files in os.walk(ROOT):
        subfolders[:] = [s for s in subfolders if not s.startswith(".") and s != "__pycache__"]
        rel = os.path.relpath(folder, ROOT)
        out |= {os.path.normpath(os.path.join(rel, f)) for f in files
                if f.endswith((".py", ".md"))}
    return out


def names_a_file(name: str, here, files: set, basenames: set) -> bool:
    """name is a path from the repository, from numpynerf/ or from the test's folder; a bare
    name is any file of the repository with that name."""
    if "/" not in name:
        return name in basenames
    candidates = [name, f"numpynerf/{name}", os.path.relpath(here / name, ROOT)]
    return any(os.path.normpath(c) in files for c in candidates)


def test_the_file_check_reads_names_the_way_the_tests_write_them():
    files = repository_files()
    basenames = {os.path.basename(f) for f in files}
    for name, here in [("tests/helpers.py", TESTS), ("data/capture.py", TESTS),      # numpynerf/
                       ("../helpers.py", TESTS / "fields"), ("test_voxels.py", TESTS),
                       ("README.md", TESTS), ("docs/presets.md", TESTS)]:
        assert names_a_file(name, here, files, basenames), name
    for name in ("tests/test_nothing.py", "TESTPLAN.md", "data/nothing.py", "nothing.md"):
        assert not names_a_file(name, TESTS, files, basenames), name
    assert PLACEHOLDER.search("demos/NAME.py") and PLACEHOLDER.search("tests/SUB/test_NAME.py")
    assert not PLACEHOLDER.search("TESTPLAN.md") and not PLACEHOLDER.search("README.md")
    found = [n for text in comments_and_docstrings('"""See docs/a.md."""\nx = 1  # and b.py\n')
             for n in FILE_NAME.findall(text)]
    assert sorted(found) == ["b.py", "docs/a.md"]


def test_no_comment_or_docstring_in_tests_names_a_missing_file():
    files = repository_files()
    basenames = {os.path.basename(f) for f in files}
    missing = []
    for path in sorted(TESTS.rglob("*.py")):
        for text in comments_and_docstrings(path.read_text()):
            for name in FILE_NAME.findall(text):
                if not names_a_file(name, path.parent, files, basenames) \
                        and not PLACEHOLDER.search(name):
                    missing.append(f"{path.relative_to(ROOT)}: {name}")
    assert not missing, f"tests name files that do not exist: {missing}"
