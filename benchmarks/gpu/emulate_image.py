"""Make a stand-in for the GPU image's Python here: a venv holding only the packages the image has.

    python benchmarks/gpu/emulate_image.py --out /tmp/gpu-image     # run with the project's venv

The stand-in's site-packages links (symlinks) to this venv's copies of the distributions in
build_bundle.ON_GPU_IMAGE (torch, numpy, pandas, ...) and pip, and nothing else: Ray, gymnasium, minigrid,
metaworld and mujoco must come from the bundle, as on the GPU machine. Then
`PYTHON=/tmp/gpu-image/bin/python bash benchmarks/gpu/run_check.sh` tests the bundle here.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import subprocess
import sys
import sysconfig
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from build_bundle import ON_GPU_IMAGE  # noqa: E402

from packaging.utils import canonicalize_name  # noqa: E402


def top_level_entries(dist: importlib.metadata.Distribution) -> set[str]:
    """The names a distribution puts directly in site-packages (packages, modules, .pth, dist-info)."""
    names = {str(f).split("/")[0] for f in dist.files or [] if not str(f).startswith("..")}
    return {n for n in names if n and n != "__pycache__"}


def emulate(out: Path) -> list[str]:
    """Create the venv at `out` and link the image's distributions into it; returns their names."""
    subprocess.run([sys.executable, "-m", "venv", "--clear", "--without-pip", str(out)], check=True)
    purelib = Path(subprocess.run([str(out / "bin" / "python"), "-c",
                                   "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                  check=True, capture_output=True, text=True).stdout.strip())
    here = Path(sysconfig.get_paths()["purelib"])
    linked = []
    for dist in importlib.metadata.distributions():
        name = canonicalize_name(dist.metadata["Name"])
        if name not in ON_GPU_IMAGE | {"pip"}:
            continue
        entries = [e for e in top_level_entries(dist) if (here / e).exists()]
        for entry in entries:
            (purelib / entry).symlink_to(here / entry)
        linked.append(f"{name}=={dist.version}")
    return sorted(linked)


def main() -> None:
    """Command line: build the stand-in and list what it holds."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    linked = emulate(args.out)
    print(f"{args.out}: {len(linked)} distributions of the GPU image: {' '.join(linked)}")


if __name__ == "__main__":
    main()
