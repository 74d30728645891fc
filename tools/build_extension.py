"""Build the Blender extension zip: `python tools/build_extension.py [--out dist/]` (or `make extension`).

Stages `remos_blender/` as the package root, copies `model_core/` into it as the subpackage
the add-on's import shim expects (`<addon>/model_core`: python files, configs/*.toml, the
shipped starter checkpoint and MODEL_CARD.md), writes `addon_manifest.toml` as `blender_manifest.toml`,
then builds and validates the zip with Blender's own extension tool: `blender --command
extension build|validate` when a `blender` binary is on PATH, else the `blender_ext.py` that
ships inside the `bpy` wheel, run with this Python.
"""
from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MANIFEST = "addon_manifest.toml"
ADDON_DIR = "remos_blender"
CORE_DIR = "model_core"
# What goes into the staged model_core besides its python files (paths relative to model_core):
# the one shipped checkpoint by name, so that a model trained into the folder stays out.
SHIPPED_CHECKPOINT = "checkpoints/remos_cmu_starter.pt"
CORE_DATA = ("configs/*.toml", SHIPPED_CHECKPOINT, "checkpoints/MODEL_CARD.md")
SKIP_DIRS = {"__pycache__", "tests", ".pytest_cache"}
LICENSE_FILES = ("LICENSE", "LICENSE.txt", "COPYING")


class BuildError(RuntimeError):
    """The extension cannot be built; the message says what to fix."""


@dataclass(frozen=True)
class Builder:
    """How to call Blender's extension tool: a command prefix and where the tags list is."""

    prefix: tuple[str, ...]
    tags: Path | None
    label: str

    def command(self, *args: str) -> list[str]:
        """The full command line for one `build` / `validate` call."""
        extra = ["--valid-tags", str(self.tags)] if self.tags is not None and args[0] in ("build", "validate") else []
        return [*self.prefix, *args, *extra]


def find_builder(kind: str = "auto") -> Builder:
    """The Blender binary on PATH ('blender'), the bpy wheel's blender_ext.py ('bpy'), or the first found."""
    if kind in ("auto", "blender"):
        blender = shutil.which("blender")
        if blender:
            # Blender applies its own tags list by default.
            return Builder((blender, "--factory-startup", "--command", "extension"), None, f"{blender} --command extension")
        if kind == "blender":
            raise BuildError("no `blender` binary on PATH: add Blender to PATH or use --builder bpy "
                             "(needs `pip install bpy`)")
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError(f"cannot find Blender's extension builder: no `blender` on PATH and the bpy "
                         f"module is not installed for {sys.executable}; install it (`pip install bpy`, "
                         "or `make venv`) or put a Blender 4.2+ binary on PATH")
    root = Path(next(iter(spec.submodule_search_locations)))
    found = sorted(root.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise BuildError(f"the bpy module at {root} has no scripts/addons_core/bl_pkg/cli/blender_ext.py "
                         "(bpy older than 4.2?); install bpy>=4.2 or put a Blender 4.2+ binary on PATH")
    script = found[-1]
    tags = script.parents[3] / "modules" / "_bpy_internal" / "extensions" / "tags.py"
    return Builder((sys.executable, str(script)), tags if tags.exists() else None, str(script))


def read_manifest(path: Path) -> dict:
    """The manifest as a dict (TOML errors become BuildError)."""
    if not path.is_file():
        raise BuildError(f"manifest {path} does not exist")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise BuildError(f"{path} is not valid TOML: {exc}") from None


def _copy_tree_py(src: Path, dst: Path) -> int:
    """Copy the .py files of a package tree (no caches, no tests); returns how many."""
    count = 0
    for path in sorted(src.rglob("*.py")):
        rel = path.relative_to(src)
        if SKIP_DIRS.intersection(rel.parts[:-1]):
            continue
        target = dst / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, target)
        count += 1
    return count


def stage(repo: Path, dest: Path) -> dict[str, int]:
    """Lay out the extension package in `dest`; returns file counts per part."""
    addon, core = repo / ADDON_DIR, repo / CORE_DIR
    for folder in (addon, core):
        if not (folder / "__init__.py").is_file():
            raise BuildError(f"{folder} is not a python package (no __init__.py); run from a full checkout")
    if (addon / CORE_DIR).exists():
        raise BuildError(f"{addon / CORE_DIR} exists in the source tree; remove it (the builder stages "
                         "model_core there itself)")
    dest.mkdir(parents=True, exist_ok=True)
    counts = {"addon": _copy_tree_py(addon, dest), "core": _copy_tree_py(core, dest / CORE_DIR), "data": 0}
    for pattern in CORE_DATA:
        for path in sorted(core.glob(pattern)):
            target = dest / CORE_DIR / path.relative_to(core)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)
            counts["data"] += 1
    for name in LICENSE_FILES:  # shipped beside the code when the repository has one
        if (repo / name).is_file():
            shutil.copy2(repo / name, dest / name)
    manifest = repo / MANIFEST
    read_manifest(manifest)
    shutil.copy2(manifest, dest / "blender_manifest.toml")
    return counts


def _run(builder: Builder, *args: str) -> str:
    cmd = builder.command(*args)
    proc = subprocess.run(cmd, capture_output=True, text=True)
    output = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0:
        raise BuildError(f"`{args[0]}` failed ({builder.label}):\n{output}")
    return output


def build(out_dir: Path, repo: Path = REPO, builder: str = "auto", keep_stage: Path | None = None) -> Path:
    """Stage, build and validate; returns the path of the zip in `out_dir`."""
    tool = find_builder(builder)
    manifest = read_manifest(repo / MANIFEST)
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    zip_path = out_dir / f"{manifest['id']}-{manifest['version']}.zip"
    with tempfile.TemporaryDirectory(prefix="remos_ext_") as tmp:
        staged = Path(keep_stage) if keep_stage else Path(tmp) / manifest["id"]
        if keep_stage and staged.exists():
            shutil.rmtree(staged)
        stage(repo, staged)
        _run(tool, "build", "--source-dir", str(staged), "--output-filepath", str(zip_path))
    if not zip_path.is_file():
        raise BuildError(f"the builder reported success but wrote no {zip_path}")
    _run(tool, "validate", str(zip_path))
    return zip_path


def main(argv: list[str] | None = None) -> int:
    """Command line entry point; prints the zip path and size."""
    parser = argparse.ArgumentParser(prog="python tools/build_extension.py", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "dist", help="output folder (default: dist/)")
    parser.add_argument("--builder", choices=("auto", "blender", "bpy"), default="auto",
                        help="blender: the binary on PATH; bpy: blender_ext.py from the bpy wheel; "
                             "auto: the binary if on PATH, else the wheel")
    parser.add_argument("--keep-stage", type=Path, default=None,
                        help="also leave the staged package folder here (for inspection)")
    args = parser.parse_args(argv)
    try:
        zip_path = build(args.out, builder=args.builder, keep_stage=args.keep_stage)
    except BuildError as exc:
        print(f"build_extension: error: {exc}", file=sys.stderr)
        return 2
    size = zip_path.stat().st_size
    print(f"{zip_path} ({size / 1e6:.2f} MB, {size} bytes), validated")
    return 0


if __name__ == "__main__":
    sys.exit(main())
