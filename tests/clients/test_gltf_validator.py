"""The Khronos glTF validator (npm's gltf-validator) on our GLBs, textured and vertex-coloured, as the bake
and export stages write them: no errors, warnings or hints."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.mesh.test_bake import _bake_then_export

NPM = shutil.which("npm")
NODE = shutil.which("node")
FOLDER = Path.home() / ".cache" / "capture2mesh" / "gltf-validator"
SCRIPT = """
const fs = require("fs");
const validator = require("gltf-validator");
validator.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])))
  .then((report) => console.log(JSON.stringify(report.issues)))
  .catch((error) => { console.error(error); process.exit(1); });
"""
pytestmark = pytest.mark.skipif(NPM is None or NODE is None, reason="npm and node are not installed")


@pytest.fixture(scope="module")
def validate():
    if not (FOLDER / "node_modules" / "gltf-validator").is_dir():
        FOLDER.mkdir(parents=True, exist_ok=True)
        installed = subprocess.run([NPM, "install", "--silent", "--prefix", str(FOLDER),
                                    "gltf-validator@2.0.0-dev.3.10"],
                                   capture_output=True, text=True, timeout=300, check=False)
        if installed.returncode != 0:
            pytest.skip(f"npm could not install gltf-validator: {installed.stderr[-500:]}")
    (FOLDER / "validate.js").write_text(SCRIPT)

    def run(glb: Path) -> dict:
        result = subprocess.run([NODE, str(FOLDER / "validate.js"), str(glb)], capture_output=True, text=True,
                                timeout=120, check=True)
        return json.loads(result.stdout)
    return run


@pytest.mark.parametrize("textured", [True, False])
def test_the_exported_glb_passes_the_khronos_validator_clean(tmp_path, monkeypatch, validate, textured):
    if not textured:
        from capture2mesh.mesh import bake

        def no_atlas(*args, **kwargs):
            raise bake.AtlasFailed("forced: vertex colours")
        monkeypatch.setattr(bake, "uv_atlas", no_atlas)
    _, bake_figures, _ = _bake_then_export(tmp_path)
    assert bake_figures["textured"] == textured
    issues = validate(tmp_path / "export" / "model.glb")
    assert (issues["numErrors"], issues["numWarnings"], issues["numHints"]) == (0, 0, 0), issues["messages"][:5]
