"""The README's measured numbers are the measurements: every number written as a link to a
result file, [26.40 dB](docs/results/NAME.json), must be one of that file's "values" (as
written, to the digits shown; a file without "values" is a run's own metrics.json, any of its
numbers), and every result file the README links must exist."""
import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LINK = re.compile(r"\[([^\]]*\d[^\]]*)\]\((docs/results/[\w.-]+\.json)\)")
NUMBER = re.compile(r"-?\d+(?:,\d{3})*(?:\.\d+)?")


def numbers_in(text: str) -> list:
    return [m.group(0).replace(",", "") for m in NUMBER.finditer(text)]


def shown_as(value, written: str) -> bool:
    """True when `value` rounds to `written` (same count of decimals)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    decimals = len(written.split(".")[1]) if "." in written else 0
    return abs(round(float(value), decimals) - float(written)) < 10 ** -(decimals + 6)


def flat_values(values) -> list:
    """Every number in a result's "values" (nested dicts and lists included)."""
    if isinstance(values, dict):
        return [v for x in values.values() for v in flat_values(x)]
    if isinstance(values, list):
        return [v for x in values for v in flat_values(x)]
    return [values]


def test_every_linked_number_is_in_its_result_file():
    readme = (ROOT / "README.md").read_text()
    links = LINK.findall(readme)
    assert len(links) >= 8, "the README should link its headline numbers to docs/results/"
    for text, target in links:
        path = ROOT / target
        assert path.is_file(), f"README links {target}, which does not exist"
        result = json.loads(path.read_text())
        values = flat_values(result.get("values", result))   # or a run's own metrics.json
        values += [result.get("peak_rss_mb")]                 # measured by the same process
        for written in numbers_in(text):
            assert any(shown_as(v, written) for v in values), (
                f"README says [{text}]({target}) but {target} has no value shown as {written}")


def test_the_checker_catches_a_wrong_number():
    assert shown_as(26.3987, "26.40") and not shown_as(26.41, "26.40")
    assert numbers_in("1,079 iterations, 0.56 s") == ["1079", "0.56"]
