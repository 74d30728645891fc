"""Build the Blender extension zip: `python tools/build_extension.py [--out dist/]` (or `make extension`).

Stages `remos_blender/` as the package root and builds `model_core/` into a pure-python wheel,
`wheels/remos_model_core-<version>+<hash>-py3-none-any.whl` (its python files, configs/*.toml,
the shipped starter checkpoint and MODEL_CARD.md as package data), listed under `wheels` in the
staged `blender_manifest.toml` (a copy of `addon_manifest.toml`). Blender installs a listed wheel
into its extensions site-packages when the extension is installed or enabled, so the add-on
imports `model_core` as the top-level package it is in the repository. The wheel's version
carries a hash of its contents: Blender skips a wheel whose dist-info folder is already
installed, so a rebuilt model_core gets a new name and replaces the old one.

The zip is built and validated with Blender's own extension tool: `blender --command extension
build|validate` when a `blender` binary is on PATH, else the `blender_ext.py` that ships inside
the `bpy` wheel, run with this Python.
"""
from __future__ import annotations

import argparse
import ast
import base64
import csv
import hashlib
import importlib.util
import io
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MANIFEST = "addon_manifest.toml"
ADDON_DIR = "remos_blender"
CORE_DIR = "model_core"
# The distribution name of the model_core wheel (the package inside it is `model_core`).
WHEEL_DIST = "remos_model_core"
WHEELS_DIR = "wheels"
# What goes into the model_core wheel besides its python files (paths relative to model_core):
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


def _core_version(core: Path) -> str:
    """model_core.__version__, read from its __init__.py without importing it."""
    for node in ast.parse((core / "__init__.py").read_text(encoding="utf-8")).body:
        if (isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__version__" for t in node.targets)
                and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)):
            return node.value.value
    raise BuildError(f"{core / '__init__.py'} sets no __version__ = \"X.Y.Z\"; the wheel needs one")


def _core_files(core: Path) -> list[tuple[str, Path]]:
    """(path in the wheel, source file) for model_core's python files and its package data."""
    files = {}
    for path in sorted(core.rglob("*.py")):
        rel = path.relative_to(core)
        if not SKIP_DIRS.intersection(rel.parts[:-1]):
            files[f"{CORE_DIR}/{rel.as_posix()}"] = path
    for pattern in CORE_DATA:
        for path in sorted(core.glob(pattern)):
            files[f"{CORE_DIR}/{path.relative_to(core).as_posix()}"] = path
    return sorted(files.items())


def _record_hash(data: bytes) -> str:
    return "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()


def build_core_wheel(repo: Path, dest_dir: Path) -> tuple[Path, int, int]:
    """Write model_core as a py3-none-any wheel into `dest_dir`; returns (wheel, python files, data files).

    The wheel is written directly (zip + dist-info METADATA, WHEEL, RECORD), so no build backend
    or network is needed; entries carry a fixed timestamp, so the same sources give the same bytes.
    """
    core = repo / CORE_DIR
    files = _core_files(core)
    contents = [(name, src.read_bytes()) for name, src in files]
    digest = hashlib.sha256()
    for name, data in contents:
        digest.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    version = f"{_core_version(core)}+{digest.hexdigest()[:10]}"
    info = f"{WHEEL_DIST}-{version}.dist-info"
    licenses = [repo / name for name in LICENSE_FILES if (repo / name).is_file()]
    metadata = "".join((
        "Metadata-Version: 2.1\n",
        f"Name: {WHEEL_DIST}\n",
        f"Version: {version}\n",
        "Summary: ReMoS reactive motion synthesis (model_core), as bundled with the ReMoS Blender extension\n",
        "License: GPL-3.0-or-later\n",
        "Requires-Python: >=3.11\n",
        "Requires-Dist: numpy>=1.26\n",
        "Requires-Dist: torch>=2.4\n",
    ))
    wheel_meta = ("Wheel-Version: 1.0\nGenerator: remos tools/build_extension.py\n"
                  "Root-Is-Purelib: true\nTag: py3-none-any\n")
    contents += [(f"{info}/{lic.name}", lic.read_bytes()) for lic in licenses]
    contents += [(f"{info}/METADATA", metadata.encode()), (f"{info}/WHEEL", wheel_meta.encode()),
                 (f"{info}/top_level.txt", f"{CORE_DIR}\n".encode())]
    record = io.StringIO()
    writer = csv.writer(record, lineterminator="\n")
    for name, data in contents:
        writer.writerow([name, _record_hash(data), len(data)])
    writer.writerow([f"{info}/RECORD", "", ""])
    contents.append((f"{info}/RECORD", record.getvalue().encode()))

    dest_dir.mkdir(parents=True, exist_ok=True)
    wheel = dest_dir / f"{WHEEL_DIST}-{version}-py3-none-any.whl"
    with zipfile.ZipFile(wheel, "w") as archive:
        for name, data in contents:
            entry = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            entry.compress_type = zipfile.ZIP_DEFLATED
            entry.external_attr = 0o644 << 16
            archive.writestr(entry, data, compresslevel=9)
    data_files = sum(1 for name, _src in files if not name.endswith(".py"))
    return wheel, len(files) - data_files, data_files


def _manifest_with_wheels(text: str, wheels: list[str]) -> str:
    """The manifest text with `wheels = [...]` added among the top-level keys (before the first table)."""
    line = "wheels = [" + ", ".join(f'"{w}"' for w in wheels) + "]\n"
    lines = text.splitlines(keepends=True)
    at = next((i for i, ln in enumerate(lines) if ln.lstrip().startswith("[")), len(lines))
    while at and lines[at - 1].lstrip().startswith("#"):   # a table's own comment stays above it
        at -= 1
    if at and lines[at - 1].strip():
        line = "\n" + line
    return "".join(lines[:at] + [line, "\n"] + lines[at:])


def stage(repo: Path, dest: Path) -> dict[str, object]:
    """Lay out the extension package in `dest`; returns file counts per part and the wheel's path."""
    addon, core = repo / ADDON_DIR, repo / CORE_DIR
    for folder in (addon, core):
        if not (folder / "__init__.py").is_file():
            raise BuildError(f"{folder} is not a python package (no __init__.py); run from a full checkout")
    manifest = repo / MANIFEST
    if "wheels" in read_manifest(manifest):
        raise BuildError(f"{manifest} lists `wheels`; remove them: the builder adds the model_core wheel itself")
    dest.mkdir(parents=True, exist_ok=True)
    counts: dict[str, object] = {"addon": _copy_tree_py(addon, dest)}
    wheel, counts["core"], counts["data"] = build_core_wheel(repo, dest / WHEELS_DIR)
    counts["wheel"] = wheel
    for name in LICENSE_FILES:  # shipped beside the code when the repository has one
        if (repo / name).is_file():
            shutil.copy2(repo / name, dest / name)
    text = _manifest_with_wheels(manifest.read_text(encoding="utf-8"), [f"./{WHEELS_DIR}/{wheel.name}"])
    staged_manifest = dest / "blender_manifest.toml"
    staged_manifest.write_text(text, encoding="utf-8")
    if read_manifest(staged_manifest).get("wheels") != [f"./{WHEELS_DIR}/{wheel.name}"]:
        raise BuildError(f"could not add `wheels` to {staged_manifest}; check {manifest}'s layout")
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
