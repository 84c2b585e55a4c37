"""`make bench` says pass or fail beside each figure that has a target: the bench scripts print every target
through bench/_timing.target ('target >= 200: pass'), no target is left as bare text, and each target the
README quotes for a bench figure is one a script checks. Nothing is timed here."""
import ast
import re
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
README = BENCH.parent / "README.md"
SCRIPTS = sorted(BENCH.glob("bench_*.py"))
# a target or goal written out in printed text: "(target >= 200)", "goal < 2 s", "(goals 100,000 frames/s"
BARE = re.compile(r"\b(targets?|goals?)\b\s*(>=|<=|<|>|\d)", re.I)


@pytest.fixture(scope="module")
def timing():
    sys.path.insert(0, str(BENCH))
    try:
        import _timing
    finally:
        sys.path.remove(str(BENCH))
    return _timing


def test_target_says_pass_or_fail(timing):
    assert timing.target(242.0, ">=", 200) == "target >= 200: pass"
    assert timing.target(199.9, ">=", 200) == "target >= 200: FAIL"
    assert timing.target(0.86, "<=", 1.0, "x") == "target <= 1x: pass"
    assert timing.target(1.2, "<=", 1.0, "x") == "target <= 1x: FAIL"
    assert timing.target(2.0, "<", 2, " s") == "target < 2 s: FAIL"
    assert timing.target(4.0, ">=", 5, "x") == "target >= 5x: FAIL"


def _target_goals(tree) -> list[float]:
    """The fixed goals of every target(value, op, goal, ...) call (numbers or module-level constants; a goal that
    is another measured figure, "no worse than per frame", is no number the README could quote)."""
    names = {t.id: n.value.value for n in tree.body if isinstance(n, ast.Assign) and isinstance(n.value, ast.Constant)
             for t in n.targets if isinstance(t, ast.Name)}
    goals = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "target":
            g = node.args[2]
            if isinstance(g, ast.Constant):
                goals.append(g.value)
            elif isinstance(g, ast.Name) and g.id in names:
                goals.append(names[g.id])
    return goals


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_no_target_is_printed_without_its_verdict(script):
    tree = ast.parse(script.read_text())
    doc = ast.get_docstring(tree) or ""
    printed = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)
               and n.value != doc and BARE.search(n.value)]
    assert printed == [], f"{script.name}: a target printed as text, not through _timing.target"
    if BARE.search(doc):      # the docstring promises a target: the script checks it
        assert _target_goals(tree), f"{script.name}: its docstring names a target that no target() call checks"


def test_the_readme_targets_are_the_benches_targets():
    """'(target 200)', '(target 1000)' of the README's speed paragraphs, and 'faster than real time'."""
    text = README.read_text(encoding="utf-8")
    quoted = [float(x) for x in re.findall(r"\(target (\d+(?:\.\d+)?)\)", text)]
    assert quoted, "the README quotes no bench target"
    checked = {g for s in SCRIPTS for g in _target_goals(ast.parse(s.read_text()))}
    assert [g for g in quoted if g not in checked] == []
    assert "faster than real time" in text and 1.0 in checked
