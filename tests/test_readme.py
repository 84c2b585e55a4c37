"""Every ```python block of README.md runs exactly as printed, each in a fresh interpreter, in a working
directory holding a small simulated dataset under the name the examples use (lab2026): a reader who copies
an example into a script and runs it beside their dataset gets no error."""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"^```python\n(.*?)^```$", README.read_text(encoding="utf-8"), flags=re.M | re.S)


def test_the_readme_has_python_examples():
    assert BLOCKS, "README.md has no ```python block"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A working directory holding lab2026/: one box, one 1 s take (what the examples name), no truth contact."""
    from articap.pipelines.demo.dataset import write_dataset

    folder = tmp_path_factory.mktemp("readme")
    write_dataset(folder / "lab2026", seed=3, seconds=1.0, calib_seconds=4.0, rom_seconds=3.0, objects=("box",),
                  takes=1, name="lab2026", truth_contact=False)
    return folder


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_a_readme_python_example_runs_as_printed(workdir, index):
    script = workdir / f"readme_example_{index}.py"
    script.write_text(BLOCKS[index], encoding="utf-8")      # run as a script: `python example.py`
    env = {**os.environ, "ARTICAP_THREADS": "1"}
    r = subprocess.run([sys.executable, script.name], cwd=workdir, env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, f"README example {index} failed:\n{BLOCKS[index]}\n--- stderr:\n{r.stderr[-4000:]}"
    assert "Traceback" not in r.stderr, r.stderr[-4000:]
    assert "failed" not in r.stdout, r.stdout[-4000:]      # e.g. a batch row: the example ran but did not work


def _verbs():
    from articap.pipelines.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.choices and isinstance(a.choices, dict))
    return sub.choices


def test_every_verb_is_in_the_readme_with_its_required_options():
    """`articap NAME ...` appears for every verb, on a line naming the verb's required options (--help's usage)."""
    text = README.read_text(encoding="utf-8")
    for name, parser in _verbs().items():
        lines = [line for line in text.splitlines() if re.search(rf"articap {re.escape(name)}\b(?!-)", line)]
        assert lines, f"`articap {name}` is not in README.md"
        required = [a.option_strings[0] for a in parser._actions if a.option_strings and a.required]
        assert any(all(o in line for o in required) for line in lines), (name, required)


def test_new_object_is_documented_as_its_help_says():
    text = README.read_text(encoding="utf-8")
    start = text.index("articap new-object OBJECT_DIR CAPTURE")
    block = text[start: text.index("\n.venv/bin/articap", start + 1)]
    options = [o for a in _verbs()["new-object"]._actions for o in a.option_strings if o.startswith("--") and o != "--help"]
    assert [o for o in options if o not in block] == []
