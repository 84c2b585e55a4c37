"""The distribution: a wheel built from the repository installs `articap` and nothing else at top level."""
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SKIP = shutil.ignore_patterns(".git", ".venv", "out", "build", "*.egg-info", "__pycache__", ".pytest_cache",
                              ".ruff_cache")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    # build from a copy, so the test leaves no build/ or egg-info in the checkout
    src = tmp_path_factory.mktemp("src") / "articap"
    shutil.copytree(ROOT, src, ignore=SKIP)
    out = tmp_path_factory.mktemp("wheel")
    run = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet",
                          "--wheel-dir", str(out), str(src)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]
    (path,) = out.glob("articap-*.whl")
    return zipfile.ZipFile(path)


def test_wheel_installs_articap_and_nothing_else_at_top_level(wheel):
    names = wheel.namelist()
    top = {n.split("/")[0] for n in names}
    dist_info = {t for t in top if t.endswith(".dist-info")}
    assert top - dist_info == {"articap"}, sorted(top)
    for package in ("capture", "capture/formats", "solvers", "calib", "pipelines", *(f"pipelines/{s}" for s in ("cli", "runner", "operations", "files", "outputs", "demo")),
                    "geometry", "sim"):
        assert f"articap/{package}/__init__.py" in names
    assert "articap/__init__.py" in names and "articap/errors.py" in names
    assert not [n for n in names if n.startswith(("articap/tests/", "articap/bench/"))]


def test_wheel_console_script_is_articap(wheel):
    (entry,) = [n for n in wheel.namelist() if n.endswith(".dist-info/entry_points.txt")]
    text = wheel.read(entry).decode()
    assert "articap = articap.pipelines.cli:main" in text


def test_every_package_folder_is_listed_in_pyproject(wheel):
    # a new folder with an __init__.py that pyproject.toml does not list would silently miss the wheel
    folders = {p.parent.relative_to(ROOT).as_posix() for p in ROOT.rglob("__init__.py")
               if not SKIP(str(p.parent), [])} - {"."}
    folders = {f for f in folders if not f.startswith((".", "tests", "bench", "out", "build"))}
    shipped = {n.rsplit("/", 1)[0].removeprefix("articap/") for n in wheel.namelist() if n.endswith("/__init__.py")}
    assert folders <= shipped, sorted(folders - shipped)


def test_wheel_ships_the_open_body_assets_and_their_licence(wheel):
    names = set(wheel.namelist())
    for f in ("mpfb2.tar.xz", "macro_targets.npz.xz", "LICENSE.md", "README.md"):
        assert f"articap/solvers/data/open_body/{f}" in names, f
    assert "CC0" in wheel.read("articap/solvers/data/open_body/LICENSE.md").decode()
