"""Build the offline bundle of wheels that the GPU machine lacks, at most 60 MiB (benchmarks/gpu/README.md).

    python benchmarks/gpu/build_bundle.py                        # cp312 manylinux x86_64 (the GPU machine)
    python benchmarks/gpu/build_bundle.py --python-version 3.11  # this machine's Python, for the local test

The GPU machine has CUDA PyTorch, numpy, pandas, pyarrow, pyyaml, tensorboard and more (ON_GPU_IMAGE),
but no Ray, gymnasium, minigrid, metaworld or mujoco, no package registry and a 64 MiB limit on the
files that travel with one command. This script takes the package's dependency closure from the
installed metadata of this venv, drops what the image has, downloads the versions of constraints.txt
with `pip download --no-deps`, and repacks the wheels that are too big (REPACKS): Ray without Java, the
dashboard's web client and Serve/LLM, its binaries stripped of symbols; Meta-World's textures replaced by
one-colour images of the same size and mode (rendering only: the physics and observations are the
same); pygame-ce without docs, examples and tests; PyOpenGL without Windows DLLs. Each repacked wheel
gets a RECORD that pip accepts and a `REPACKED.txt` in its dist-info saying what was removed; its
members of 1 MiB or more are LZMA-compressed (pip reads them; --deflate-only to avoid).
It writes the wheels and `manifest.json` (each file's size and sha256) to `--out`, which git ignores.
"""

from __future__ import annotations

import argparse
import base64
import csv
import fnmatch
import hashlib
import importlib.metadata
import io
import json
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parents[2]
DEFAULT_OUT = REPO / "benchmarks" / "gpu" / "bundle"
BUDGET_MIB = 60.0

# The packages run_check.sh installs from the bundle (the project itself goes in with --no-deps -e .).
TOP_LEVEL = ("rllib-moore",)

# Dependencies the GPU machine's image already has (its package list as read on 2026-11-17); not bundled.
ON_GPU_IMAGE = frozenset({
    "absl-py", "attrs", "certifi", "charset-normalizer", "click", "cloudpickle", "contourpy", "cycler",
    "etils", "filelock", "fonttools", "fsspec", "grpcio", "idna", "imageio", "jinja2", "kiwisolver",
    "markdown", "markupsafe", "matplotlib", "mpmath", "msgpack", "networkx", "numpy", "packaging",
    "pandas", "pillow", "protobuf", "pyarrow", "pyparsing", "python-dateutil", "pyyaml", "requests",
    "scipy", "setuptools", "sympy", "tensorboard", "tensorboard-data-server", "threadpoolctl", "torch",
    "typing-extensions", "urllib3", "werkzeug", "wrapt", "zipp",
})
# Small wheels bundled although the image has them: our pins need newer ones than it may hold
# (ray: packaging>=24.2; pydantic: typing-extensions>=4.16). pip installs them only where needed.
BUNDLE_ANYWAY = frozenset({"packaging", "typing-extensions"})

# Repacked members this large are LZMA-compressed (see repack).
LZMA_FROM_BYTES = 1 << 20

PLATFORMS = ("manylinux2014_x86_64", "manylinux_2_17_x86_64", "manylinux_2_24_x86_64",
             "manylinux_2_27_x86_64", "manylinux_2_28_x86_64", "manylinux1_x86_64")


@dataclass(frozen=True)
class Repack:
    """How one wheel is slimmed: path globs to drop, whether ELF files are stripped, textures flattened."""

    drop: tuple[str, ...] = ()
    strip_elf: bool = False
    flatten_images: tuple[str, ...] = ()


REPACKS: dict[str, Repack] = {
    # ray.init(local) + RLlib + Tune need _raylet.so, gcs_server, raylet, ray.data (RLlib's offline
    # API imports it), the dashboard's Python modules and the runtime-env agent (with its aiohttp).
    "ray": Repack(
        drop=("ray/jars/*", "ray/dashboard/client/build/*", "*.js.map", "ray/serve/*", "ray/llm/*"),
        strip_elf=True,
    ),
    "metaworld": Repack(flatten_images=("metaworld/assets/*.png",)),
    "pygame-ce": Repack(drop=("pygame/docs/*", "pygame/examples/*", "pygame/tests/*")),
    "pyopengl": Repack(drop=("OpenGL/DLLS/*.dll",)),
    "mujoco": Repack(strip_elf=True),
    "pydantic-core": Repack(strip_elf=True),
}


def marker_env(python_version: str) -> dict[str, str]:
    """PEP 508 marker variables of CPython `python_version` on manylinux x86_64."""
    return {"python_version": python_version, "python_full_version": f"{python_version}.0",
            "sys_platform": "linux", "platform_system": "Linux", "platform_machine": "x86_64",
            "implementation_name": "cpython", "platform_python_implementation": "CPython",
            "os_name": "posix"}


def dependency_closure(python_version: str) -> dict[str, str]:
    """{canonical name: installed version} of everything TOP_LEVEL needs, read from this venv's metadata."""
    env = marker_env(python_version)
    seen: dict[str, set[str]] = {}
    versions: dict[str, str] = {}
    todo: list[tuple[str, frozenset[str]]] = [(name, frozenset()) for name in TOP_LEVEL]
    while todo:
        name, extras = todo.pop()
        key = canonicalize_name(name)
        if key in seen and extras <= seen[key]:
            continue
        seen.setdefault(key, set()).update(extras)
        try:
            dist = importlib.metadata.distribution(name)
        except importlib.metadata.PackageNotFoundError:
            raise SystemExit(f"{name} is needed but not installed here: run this script with the project's venv "
                             f"(. .venv/bin/activate) after `pip install -c constraints.txt -e .`")
        versions[key] = dist.version
        for line in dist.requires or []:
            req = Requirement(line)
            if req.marker and not any(req.marker.evaluate({**env, "extra": e}) for e in (extras or {""})):
                continue
            todo.append((req.name, frozenset(req.extras)))
    return versions


def pinned_versions() -> dict[str, str]:
    """{canonical name: version} from the repo's constraints.txt (empty where it does not exist)."""
    path = REPO / "constraints.txt"
    pins: dict[str, str] = {}
    if path.exists():
        for line in path.read_text().splitlines():
            line = line.split("#")[0].strip()
            if "==" in line:
                name, version = line.split("==", 1)
                pins[canonicalize_name(name)] = version.strip()
    return pins


def bundle_requirements(python_version: str) -> list[str]:
    """`name==version` of every wheel the bundle holds: the closure less the GPU image's packages."""
    closure = dependency_closure(python_version)
    pins = pinned_versions()
    wanted = []
    for name, installed in sorted(closure.items()):
        if name in TOP_LEVEL or (name in ON_GPU_IMAGE and name not in BUNDLE_ANYWAY):
            continue
        wanted.append(f"{name}=={pins.get(name, installed.split('+')[0])}")
    return wanted


def download(requirements: list[str], python_version: str, dest: Path) -> None:
    """`pip download --no-deps` of the binary wheels for CPython `python_version` manylinux x86_64."""
    tag = python_version.replace(".", "")
    cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:",
           "--python-version", python_version, "--implementation", "cp", "--abi", f"cp{tag}", "--abi", "abi3",
           "--abi", "none", *[a for p in PLATFORMS for a in ("--platform", p)], "-d", str(dest), *requirements]
    subprocess.run(cmd, check=True)


def record_hash(data: bytes) -> str:
    """The RECORD hash field of `data`: sha256, urlsafe base64 without padding."""
    digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
    return f"sha256={digest}"


def is_elf(data: bytes) -> bool:
    """Whether `data` is an ELF file (a shared object or an executable)."""
    return data[:4] == b"\x7fELF"


def strip_elf(data: bytes) -> bytes:
    """`data` after `strip --strip-unneeded` (unchanged where strip fails or makes it no smaller)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "elf"
        path.write_bytes(data)
        if subprocess.run(["strip", "--strip-unneeded", str(path)], capture_output=True).returncode != 0:
            return data
        stripped = path.read_bytes()
    return stripped if len(stripped) < len(data) else data


def flatten_image(data: bytes) -> bytes:
    """A PNG of the same size and mode as `data`, filled with its mean colour (compresses to almost nothing)."""
    from PIL import Image, ImageStat

    image = Image.open(io.BytesIO(data))
    image.load()
    mean = tuple(int(round(v)) for v in ImageStat.Stat(image).mean)
    fill = mean[0] if len(mean) == 1 else mean
    if image.mode == "P":
        fill = 0
        flat = Image.new("P", image.size, fill)
        flat.putpalette(image.getpalette() or [])
    else:
        flat = Image.new(image.mode, image.size, fill)
    out = io.BytesIO()
    flat.save(out, format="PNG", optimize=True)
    return out.getvalue()


def repack(wheel: Path, rules: Repack, dest: Path, lzma_from: int | None = LZMA_FROM_BYTES) -> dict:
    """Write `wheel` slimmed by `rules` to `dest` (same file name) with a new RECORD; returns what changed.

    Members of at least `lzma_from` bytes are LZMA-compressed (about 30% smaller than deflate on
    Ray's binaries; pip extracts with Python's zipfile, which reads it); None keeps all deflate.
    """
    removed, stripped, flattened = [], [], []
    files: dict[str, bytes] = {}
    with zipfile.ZipFile(wheel) as zin:
        dist_info = next(n.split("/")[0] for n in zin.namelist() if n.split("/")[0].endswith(".dist-info"))
        for info in zin.infolist():
            name = info.filename
            if info.is_dir() or name == f"{dist_info}/RECORD":
                continue
            if any(fnmatch.fnmatch(name, pattern) for pattern in rules.drop):
                removed.append(name)
                continue
            data = zin.read(info)
            if rules.strip_elf and is_elf(data):
                new = strip_elf(data)
                if new is not data:
                    stripped.append(name)
                data = new
            if any(fnmatch.fnmatch(name, pattern) for pattern in rules.flatten_images):
                data = flatten_image(data)
                flattened.append(name)
            files[name] = data
    note = (f"Repacked by rllib-moore benchmarks/gpu/build_bundle.py for an offline GPU machine.\n"
            f"Removed {len(removed)} files matching {list(rules.drop)}; stripped symbols of "
            f"{len(stripped)} ELF files; replaced {len(flattened)} images by one-colour images "
            f"of the same size.\n")
    files[f"{dist_info}/REPACKED.txt"] = note.encode()
    record = io.StringIO()
    writer = csv.writer(record, lineterminator="\n")
    for name, data in files.items():
        writer.writerow([name, record_hash(data), len(data)])
    writer.writerow([f"{dist_info}/RECORD", "", ""])
    files[f"{dist_info}/RECORD"] = record.getvalue().encode()
    # Unix permissions survive (the binaries must stay executable).
    with zipfile.ZipFile(wheel) as zin:
        modes = {i.filename: i.external_attr for i in zin.infolist()}
    with zipfile.ZipFile(dest, "w") as zout:
        for name, data in files.items():
            info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))
            big = lzma_from is not None and len(data) >= lzma_from
            info.compress_type = zipfile.ZIP_LZMA if big else zipfile.ZIP_DEFLATED
            info.external_attr = modes.get(name, 0o644 << 16)
            zout.writestr(info, data, compresslevel=None if big else 9)
    return {"removed_files": len(removed), "stripped_elf": stripped, "flattened_images": len(flattened)}


def wheel_project(path: Path) -> str:
    """The canonical project name of a wheel file."""
    return canonicalize_name(path.name.split("-")[0])


def build(python_version: str, out: Path, lzma_from: int | None = LZMA_FROM_BYTES) -> dict:
    """Download, repack and write the bundle to `out`; returns the manifest (also written as manifest.json)."""
    requirements = bundle_requirements(python_version)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    entries = []
    with tempfile.TemporaryDirectory(prefix="gpu_bundle_") as tmp:
        download(requirements, python_version, Path(tmp))
        for wheel in sorted(Path(tmp).glob("*.whl")):
            project = wheel_project(wheel)
            entry = {"file": wheel.name, "downloaded_bytes": wheel.stat().st_size}
            if project in REPACKS:
                entry["repack"] = repack(wheel, REPACKS[project], out / wheel.name, lzma_from)
            else:
                shutil.copy2(wheel, out / wheel.name)
            data = (out / wheel.name).read_bytes()
            entry.update(bytes=len(data), sha256=hashlib.sha256(data).hexdigest())
            entries.append(entry)
    total = sum(e["bytes"] for e in entries)
    manifest = {"python_version": python_version, "platforms": list(PLATFORMS), "requirements": requirements,
                "total_bytes": total, "total_mib": round(total / 2**20, 2), "budget_mib": BUDGET_MIB,
                "wheels": sorted(entries, key=lambda e: -e["bytes"])}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def main() -> None:
    """Command line: build the bundle and print each wheel's size."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--python-version", default="3.12", help="CPython X.Y of the target (GPU machine: 3.12)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="bundle folder (git-ignored)")
    parser.add_argument("--deflate-only", action="store_true",
                        help="compress repacked wheels with deflate alone (bigger; for installers other than pip)")
    args = parser.parse_args()
    manifest = build(args.python_version, args.out, None if args.deflate_only else LZMA_FROM_BYTES)
    for entry in manifest["wheels"]:
        before = entry["downloaded_bytes"] / 2**20
        print(f"{entry['bytes'] / 2**20:7.2f} MiB  (downloaded {before:6.2f})  {entry['file']}")
    print(f"{manifest['total_mib']:7.2f} MiB  total, {len(manifest['wheels'])} wheels -> {args.out}")
    if manifest["total_mib"] > BUDGET_MIB:
        raise SystemExit(f"bundle is {manifest['total_mib']} MiB, over the {BUDGET_MIB} MiB budget: "
                         f"add drops to REPACKS in {Path(__file__).name}")


if __name__ == "__main__":
    main()
