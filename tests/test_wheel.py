"""The wheel as a user gets it: built from the checkout, installed (not editable) into a fresh venv outside
it, and run from there: `capture2mesh example` and a tiny `run`, with the kernels compiled from the
installed C sources (slow)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
SOURCE_FOLDERS = {"capture2mesh": "capture2mesh", "stages": "capture2mesh/stages",
                  "pipelines": "capture2mesh/pipelines"}
TINY = ["--set", "train.steps=60", "--set", "train.rays_per_step=128", "--set", "train.image_max_side=120",
        "--set", "extract.resolution=48"]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(REPOSITORY), "--no-deps", "--no-build-isolation",
                    "--quiet", "-w", str(folder)], check=True, capture_output=True, text=True, cwd=folder)
    (built,) = folder.glob("capture2mesh-*.whl")
    return built


def test_the_wheel_holds_every_source_file_and_the_kernels_c_sources(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {f"{target}/{path.relative_to(REPOSITORY / source).as_posix()}"
                for source, target in SOURCE_FOLDERS.items()
                for path in (REPOSITORY / source).rglob("*")
                if path.suffix in (".py", ".c") and "__pycache__" not in path.parts}
    assert {"capture2mesh/neural/native/grid.c", "capture2mesh/neural/native/library.py"} <= expected
    assert expected - names == set()


def _fresh_venv(folder: Path) -> Path:
    """A venv with this one's dependencies on its path (a plain path entry: the editable install's .pth
    is not read there) and the wheel installed into it for real."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(folder)], check=True)
    python = folder / "bin" / "python"
    site = subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    (Path(site) / "dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return python


def test_the_installed_wheel_runs_outside_the_checkout(wheel, tmp_path):
    python = _fresh_venv(tmp_path / "venv")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--quiet",
                    str(wheel)], check=True, capture_output=True, text=True, cwd=tmp_path)
    env = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    env["CAPTURE2MESH_CACHE"] = str(tmp_path / "cache")  # the kernels are built from the wheel's sources
    where = subprocess.run([python, "-c", "import capture2mesh.neural.native.library as l; print(l.SOURCES[0])"],
                           check=True, capture_output=True, text=True, cwd=tmp_path, env=env).stdout.strip()
    assert Path(where).is_relative_to(tmp_path / "venv")

    command = tmp_path / "venv" / "bin" / "capture2mesh"
    example = tmp_path / "example"
    subprocess.run([command, "example", str(example), "--frames", "24", "--width", "160", "--height", "120",
                    "--supersample", "1"], check=True, capture_output=True, text=True, cwd=tmp_path, env=env)
    run = subprocess.run([command, "run", str(example / "video.mp4"), "--work", str(tmp_path / "work"),
                          "--out", str(tmp_path / "toy.glb"), *TINY], check=False, capture_output=True,
                         text=True, cwd=tmp_path, env=env)
    assert run.returncode == 0, run.stderr[-3000:]
    assert (tmp_path / "toy.glb").stat().st_size > 10_000
    status = json.loads(subprocess.run([command, "status", "--work", str(tmp_path / "work"), "--json"],
                                       check=True, capture_output=True, text=True, cwd=tmp_path, env=env).stdout)
    train = next(row for row in status["stages"] if row["stage"] == "train")
    assert train["figures"]["backend"] == "compiled C kernels"
    assert list((tmp_path / "cache" / "native").glob("kernels-*.so"))
