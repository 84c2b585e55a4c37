"""What the command imports before it has anything to do: `articap --help` and a pipeline rerun with every
stage up to date load none of the heavy libraries (their cost is for the commands that use them). Imports,
not timings: the wall times are `make bench`'s (bench/bench_startup.py)."""
import json
import subprocess
import sys

import pytest

HEAVY = ("trimesh", "scipy.spatial", "scipy.optimize", "scipy.sparse", "numba", "casadi", "matplotlib", "rerun",
         "pyarrow")
KEY = "s01/box_use_01"

# main(argv) in a fresh interpreter, then the heavy modules it left in sys.modules, as the last line
PROBE = """
import json, sys
from articap.pipelines.cli import main
try:
    code = main(json.loads(sys.argv[1]))
except SystemExit as e:
    code = e.code
print(json.dumps({"code": code, "heavy": [m for m in json.loads(sys.argv[2]) if m in sys.modules]}))
"""


def _imports(argv) -> tuple[dict, str]:
    r = subprocess.run([sys.executable, "-c", PROBE, json.dumps(argv), json.dumps(HEAVY)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    *out, last = r.stdout.splitlines()
    return json.loads(last), "\n".join(out)


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """A one-box, one-take dataset run once through the pipeline (so a second run has nothing to do)."""
    from articap.pipelines.cli import main
    from articap.pipelines.demo.dataset import write_dataset

    folder = tmp_path_factory.mktemp("startup") / "ds"
    write_dataset(folder, seed=3, seconds=1.0, calib_seconds=4.0, rom_seconds=3.0, objects=("box",),
                  truth_contact=False)
    assert main(["pipeline", str(folder), KEY]) == 0
    return folder


def test_help_imports_no_heavy_library():
    got, out = _imports(["--help"])
    assert got == {"code": 0, "heavy": []} and "usage: articap" in out


def test_a_pipeline_rerun_with_nothing_to_do_imports_no_heavy_library(solved):
    got, out = _imports(["pipeline", str(solved), KEY])
    assert got == {"code": 0, "heavy": []}, out
    assert f"{KEY}: up to date (nothing changed)" in out
    assert "object box: up to date (has its calibration)" in out
    assert "subject s01: up to date (stage I stored in subject.json)" in out
