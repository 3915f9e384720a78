"""The GPU kit (benchmarks/gpu/): the bundle's contents, the wheel repack, check.py's guards, and
(where a bundle for this Python was built) the offline install with a CPU run of check.py."""

from __future__ import annotations

import base64
import csv
import ctypes
import hashlib
import importlib.util
import io
import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
KIT = REPO / "benchmarks" / "gpu"
BUNDLE = Path(os.environ.get("RLLIB_MOORE_GPU_BUNDLE", KIT / "bundle"))


def load(name: str):
    """Import benchmarks/gpu/<name>.py as a module."""
    sys.path.insert(0, str(KIT))
    try:
        spec = importlib.util.spec_from_file_location(f"gpu_kit_{name}", KIT / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses look their module up there
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(KIT))


build_bundle = load("build_bundle")


def read_record(wheel: Path) -> dict[str, tuple[str, str]]:
    """{path: (hash, size)} of a wheel's RECORD."""
    with zipfile.ZipFile(wheel) as z:
        name = next(n for n in z.namelist() if n.endswith(".dist-info/RECORD"))
        return {row[0]: (row[1], row[2]) for row in csv.reader(io.StringIO(z.read(name).decode()))}


def make_wheel(path: Path, files: dict[str, bytes]) -> None:
    """A minimal wheel of project `tiny` 1.0 holding `files`, with a correct RECORD."""
    files = {**files, "tiny-1.0.dist-info/METADATA": b"Metadata-Version: 2.1\nName: tiny\nVersion: 1.0\n",
             "tiny-1.0.dist-info/WHEEL": b"Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: false\n"
                                          b"Tag: py3-none-any\n"}
    rows = [f"{n},sha256={base64.urlsafe_b64encode(hashlib.sha256(d).digest()).rstrip(b'=').decode()},{len(d)}"
            for n, d in files.items()]
    files["tiny-1.0.dist-info/RECORD"] = ("\n".join(rows) + "\ntiny-1.0.dist-info/RECORD,,\n").encode()
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in files.items():
            info = zipfile.ZipInfo(name)
            info.external_attr = 0o755 << 16 if name.endswith(".so") else 0o644 << 16
            z.writestr(info, data)


def test_bundle_holds_what_the_gpu_image_lacks_at_the_pinned_versions():
    wanted = dict(r.split("==") for r in build_bundle.bundle_requirements("3.12"))
    for name in ("ray", "gymnasium", "minigrid", "metaworld", "mujoco", "pydantic", "dm-tree", "tensorboardx"):
        assert name in wanted, name
    for name in ("torch", "numpy", "pandas", "pyarrow", "pyyaml", "tensorboard", "scipy", "rllib-moore"):
        assert name not in wanted, name
    assert wanted["ray"] == "2.61.0"
    pins = build_bundle.pinned_versions()
    assert all(pins[name] == version for name, version in wanted.items() if name in pins)


def test_repack_drops_strips_flattens_and_writes_a_record_pip_accepts(tmp_path):
    from PIL import Image

    texture = io.BytesIO()
    Image.effect_noise((64, 32), 50).convert("RGB").save(texture, format="PNG")
    big = bytes(range(256)) * 8192  # 2 MiB: LZMA-compressed
    source = tmp_path / "src" / "tiny-1.0-py3-none-any.whl"
    source.parent.mkdir()
    make_wheel(source, {"tiny/__init__.py": b"X = 1\n", "tiny/web/app.js.map": b"{}", "tiny/big.bin": big,
                        "tiny/assets/wood.png": texture.getvalue()})
    rules = build_bundle.Repack(drop=("*.js.map",), flatten_images=("tiny/assets/*.png",))
    out = tmp_path / source.name
    changed = build_bundle.repack(source, rules, out)
    assert changed["removed_files"] == 1 and changed["flattened_images"] == 1

    record = read_record(out)
    with zipfile.ZipFile(out) as z:
        names = set(z.namelist())
        assert "tiny/web/app.js.map" not in names and "tiny-1.0.dist-info/REPACKED.txt" in names
        assert names == set(record)  # every file listed, nothing else
        for name in names - {"tiny-1.0.dist-info/RECORD"}:
            assert record[name] == (build_bundle.record_hash(z.read(name)), str(len(z.read(name)))), name
        assert z.getinfo("tiny/big.bin").compress_type == zipfile.ZIP_LZMA
        flat = Image.open(io.BytesIO(z.read("tiny/assets/wood.png")))
        assert (flat.size, flat.mode) == ((64, 32), "RGB") and len(flat.getcolors()) == 1

    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--no-compile",
                    "--target", str(site), str(out)], check=True, env={**os.environ, "PIP_CONFIG_FILE": os.devnull})
    assert (site / "tiny" / "big.bin").read_bytes() == big
    assert not (site / "tiny" / "web" / "app.js.map").exists()


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("strip") is None, reason="needs gcc and strip")
def test_stripped_shared_object_still_loads_and_runs(tmp_path):
    c = tmp_path / "answer.c"
    c.write_text("int answer(void) { return 42; }\nstatic int unused_helper(int x) { return x + 1; }\n")
    so = tmp_path / "answer.so"
    subprocess.run(["gcc", "-g", "-O0", "-shared", "-fPIC", "-o", str(so), str(c)], check=True)
    data = so.read_bytes()
    stripped = build_bundle.strip_elf(data)
    assert build_bundle.is_elf(data) and len(stripped) < len(data)
    out = tmp_path / "stripped.so"
    out.write_bytes(stripped)
    assert ctypes.CDLL(str(out)).answer() == 42


def test_check_records_a_failing_or_overrunning_part_and_goes_on(tmp_path):
    check = load("check")
    out = tmp_path / "gpu_check.json"
    runner = check.Check(out, budget_scale=1.0)

    def fails():
        raise ValueError("no replay\nsecond line")

    def overruns():
        time.sleep(5)
        return {}

    runner.run("fails", fails, hard_s=10)
    runner.run("overruns", overruns, hard_s=0.2)
    runner.run("works", lambda: {"value": 1}, hard_s=10)
    late = check.Check(tmp_path / "late.json", budget_scale=1.0, total_s=check.MIN_PART_S - 1)
    late.run("late", lambda: {"value": 1}, hard_s=10)
    assert json.loads((tmp_path / "late.json").read_text())["parts"]["late"]["error"].startswith("PartTimeout: not started")
    parts = json.loads(out.read_text())["parts"]
    assert parts["fails"]["error"].startswith("ValueError: no replay (")
    assert parts["overruns"]["error"].startswith("PartTimeout") and parts["overruns"]["part_wall_s"] < 2
    assert parts["works"]["value"] == 1
    assert check.part_host_syncs(lambda: None, 1) == {"skipped": "no CUDA device: host syncs are counted on the GPU only"} \
        or check.torch.cuda.is_available()


def bundle_for_this_python() -> bool:
    """Whether BUNDLE holds a bundle built for the running Python (build_bundle.py --python-version)."""
    manifest = BUNDLE / "manifest.json"
    return manifest.exists() and json.loads(manifest.read_text())["python_version"] == \
        f"{sys.version_info.major}.{sys.version_info.minor}"


@pytest.mark.skipif(not bundle_for_this_python(), reason=f"no bundle for this Python at {BUNDLE}: build one with "
                    "benchmarks/gpu/build_bundle.py --python-version X.Y (set RLLIB_MOORE_GPU_BUNDLE to its --out)")
def test_bundle_installs_offline_over_the_image_packages(tmp_path):
    emulate = load("emulate_image")
    emulate.emulate(tmp_path / "image")
    env = {**os.environ, "PYTHON": str(tmp_path / "image" / "bin" / "python"), "BUNDLE": str(BUNDLE),
           "VENV": str(tmp_path / "venv"), "OUT": str(tmp_path / "out")}
    subprocess.run(["bash", str(KIT / "run_check.sh"), "--parts", ""], check=True, env=env, timeout=600)
    log = (tmp_path / "out" / "install.log").read_text()
    assert "No broken requirements found." in log
    record = json.loads((tmp_path / "out" / "gpu_check.json").read_text())
    packages = record["parts"]["environment"]["provenance"]["packages"]
    assert packages["ray"] == "2.61.0" and packages["metaworld"] == "3.1.1"
    assert record["ray_init_s"] > 0  # Ray's repacked, stripped binaries started
