"""The built extension zip: Blender's validator accepts it, and a fresh bpy session installs it
through the extensions operator, enables it, generates a reaction with it, disables and
uninstalls it.

model_core ships as a wheel listed in the manifest's `wheels`; Blender extracts it into the
extensions' own site-packages (`<extensions>/.local/lib/pythonX.Y/site-packages`) on install and
removes it when no installed extension lists it. The install runs in a subprocess of this Python
with every Blender user folder pointed into tmp_path (the user's real config is never touched)
and with the repository's editable install hidden, so the add-on can only import the model_core
that Blender installed from the wheel.
"""
from __future__ import annotations

import base64
import csv
import hashlib
import io
import json
import os
import subprocess
import sys
import textwrap
import tomllib
import zipfile
from pathlib import Path

import bpy
import pytest
import rigs

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tools"))
import build_extension  # noqa: E402

F0, F1 = 1, 24
PKG = "bl_ext.user_default.remos"

# Runs in the fresh session. argv[1]: a JSON file with zip, blend, checkpoint, out.
SESSION = textwrap.dedent(r'''
    import importlib.util, json, shutil, sys
    from pathlib import Path

    # hide the repository's editable install: only the extension's own copy may be importable
    sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in getattr(f, "__module__", "")]
    sys.path[:] = [p for p in sys.path if "__editable__" not in p]
    sys.path_hooks[:] = [h for h in sys.path_hooks if "editable" not in getattr(h, "__module__", "")]
    sys.path_importer_cache.clear()
    assert importlib.util.find_spec("model_core") is None, "the repository's model_core is importable"
    assert importlib.util.find_spec("remos_blender") is None, "the repository's remos_blender is importable"

    args = json.loads(Path(sys.argv[1]).read_text())
    report = {}
    import bpy
    import addon_utils  # on sys.path once bpy is imported

    repo = next(r for r in bpy.context.preferences.extensions.repos if r.module == "user_default")
    report["repo_dir"] = repo.directory
    result = bpy.ops.extensions.package_install_files(filepath=args["zip"], repo="user_default",
                                                      enable_on_install=True)
    report["install"] = sorted(result)
    report["enabled_after_install"] = PKG in bpy.context.preferences.addons
    addon = sys.modules[PKG]
    report["addon_file"] = addon.__file__
    site = (Path(bpy.utils.user_resource("EXTENSIONS")) / ".local" / "lib"
            / "python{}.{}".format(*sys.version_info[:2]) / "site-packages")
    report["site_packages"] = str(site)
    report["dist_info"] = sorted(p.name for p in site.glob("*.dist-info")) if site.is_dir() else []
    import model_core
    report["core_file"] = model_core.__file__

    # the test checkpoint goes where users put theirs: the extension's user folder
    user_ckpt = Path(bpy.utils.extension_path_user(PKG, path="checkpoints", create=True))
    shutil.copy(args["checkpoint"], user_ckpt / "test_random.pt")

    bpy.ops.wm.open_mainfile(filepath=args["blend"])
    scene = bpy.context.scene
    actor, reactor = bpy.data.objects["Actor"], bpy.data.objects["Reactor"]
    actor_action = actor.animation_data.action.name
    s = scene.remos
    s.actor, s.reactor = actor, reactor
    s.checkpoint = ""                      # the default installed model
    s.quality, s.steps, s.seed, s.variations, s.device = "BEST", 3, 7, 1, "CPU"
    report["default_checkpoint"] = str(addon.model_bridge.default_checkpoint())
    report["generate"] = sorted(bpy.ops.remos.generate_reaction())
    report["status"] = s.status
    action = reactor.animation_data.action if reactor.animation_data else None
    report["reactor_action"] = action.name if action else None
    keys, frames, spread = 0, set(), 0.0
    for fc in addon.anim_compat.fcurves_for(action, reactor) if action else []:
        co = [tuple(k.co) for k in fc.keyframe_points]
        keys += len(co)
        frames.update(round(f) for f, _ in co)
        values = [v for _, v in co]
        spread = max(spread, max(values) - min(values))
    report["keys"], report["key_frames"], report["value_spread"] = keys, sorted(frames), spread
    report["actor_action_after"] = actor.animation_data.action.name
    report["actor_action_before"] = actor_action
    report["repo_addon_imported"] = "remos_blender" in sys.modules
    report["core_used"] = sorted(name.rpartition(".")[2] for name, m in list(sys.modules.items())
                                 if name.startswith("model_core.") and getattr(m, "__file__", None)
                                 and Path(m.__file__).is_relative_to(site))

    addon_utils.disable(PKG, default_set=True)
    report["enabled_after_disable"] = PKG in bpy.context.preferences.addons
    report["scene_prop_after_disable"] = hasattr(bpy.types.Scene, "remos")
    report["operator_after_disable"] = hasattr(bpy.types, "REMOS_OT_generate_reaction")
    report["uninstall"] = sorted(bpy.ops.extensions.package_uninstall(repo_directory=repo.directory,
                                                                       pkg_id="remos"))
    report["installed_after_uninstall"] = (Path(repo.directory) / "remos").exists()
    report["core_after_uninstall"] = (site / "model_core").exists()
    report["dist_info_after_uninstall"] = sorted(p.name for p in site.glob("*.dist-info")) if site.is_dir() else []
    Path(args["out"]).write_text(json.dumps(report))
''').replace("PKG", repr(PKG))


def _isolated_env(root: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("BLENDER_USER") and k != "PYTHONPATH"}
    for name, sub in (("RESOURCES", ""), ("CONFIG", "config"), ("SCRIPTS", "scripts"),
                      ("EXTENSIONS", "extensions"), ("DATAFILES", "datafiles")):
        env[f"BLENDER_USER_{name}"] = str(root / sub) if sub else str(root)
    return env


@pytest.fixture(scope="module")
def built_zip(tmp_path_factory) -> Path:
    """The extension zip built (and validated) by tools/build_extension.py."""
    return build_extension.build(tmp_path_factory.mktemp("dist"))


def _wheel(built_zip: Path) -> tuple[str, zipfile.ZipFile]:
    """(path in the zip, opened wheel) of the one model_core wheel the manifest lists."""
    with zipfile.ZipFile(built_zip) as archive:
        manifest = tomllib.loads(archive.read("blender_manifest.toml").decode())
        assert len(manifest.get("wheels", [])) == 1, manifest.get("wheels")
        path = manifest["wheels"][0].removeprefix("./")
        return path, zipfile.ZipFile(io.BytesIO(archive.read(path)))


def test_zip_layout(built_zip):
    names = set(zipfile.ZipFile(built_zip).namelist())
    assert {"blender_manifest.toml", "__init__.py", "model_bridge.py"} <= names
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc") or n.startswith("tests/")]
    assert not [n for n in names if n.startswith("remos_blender/")], "the add-on must be the zip's root"
    assert not [n for n in names if n.startswith("model_core/")], "model_core ships as a wheel only"
    path, wheel = _wheel(built_zip)
    assert path in names and path.startswith("wheels/remos_model_core-") and path.endswith("-py3-none-any.whl")
    inner = set(wheel.namelist())
    assert {"model_core/__init__.py", "model_core/sampler.py", "model_core/motion/bvh.py",
            "model_core/configs/cpu.toml", "model_core/checkpoints/MODEL_CARD.md"} <= inner
    assert not [n for n in inner if "__pycache__" in n or n.endswith(".pyc") or "/tests/" in n]
    assert [n for n in inner if n.endswith(".pt")] == ["model_core/checkpoints/remos_cmu_starter.pt"]


def test_the_wheel_records_every_file_with_its_hash(built_zip):
    """The wheel's RECORD lists each file with its sha256 and size, as installers check."""
    _path, wheel = _wheel(built_zip)
    info = {n.split("/")[0] for n in wheel.namelist() if n.split("/")[0].endswith(".dist-info")}
    assert len(info) == 1
    (info,) = info
    wheel_meta = wheel.read(f"{info}/WHEEL").decode()
    assert "Root-Is-Purelib: true" in wheel_meta and "Tag: py3-none-any" in wheel_meta
    assert "Name: remos_model_core" in wheel.read(f"{info}/METADATA").decode()
    rows = {row[0]: row[1:] for row in csv.reader(wheel.read(f"{info}/RECORD").decode().splitlines())}
    assert set(rows) == set(wheel.namelist())
    for name, (digest, size) in rows.items():
        if name == f"{info}/RECORD":
            assert digest == size == ""
            continue
        data = wheel.read(name)
        assert digest == "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
        assert int(size) == len(data), name


def test_zip_holds_one_checkpoint_and_stays_small(built_zip):
    """The extension carries the shipped starter alone (inside the model_core wheel) and stays at most 3 MB."""
    with zipfile.ZipFile(built_zip) as archive:
        assert not [i for i in archive.infolist() if i.filename.endswith(".pt")]
    _path, wheel = _wheel(built_zip)
    checkpoints = [n for n in wheel.namelist() if n.endswith(".pt")]
    assert len(checkpoints) == 1 and checkpoints[0].endswith("/remos_cmu_starter.pt")
    assert built_zip.stat().st_size <= 3_000_000, f"{built_zip.stat().st_size / 1e6:.2f} MB"


def _repo_with_manifest(tmp_path, old: str, new: str):
    """A minimal repository whose manifest is the project's with `old` replaced by `new`."""
    repo = tmp_path / "repo"
    for part in ("remos_blender", "model_core"):
        (repo / part).mkdir(parents=True)
        (repo / part / "__init__.py").write_text('__version__ = "0.1.0"\n')
    text = (REPO / "addon_manifest.toml").read_text()
    (repo / "addon_manifest.toml").write_text(text.replace(old, new))
    return repo


def test_a_manifest_that_lists_wheels_itself_is_refused(tmp_path):
    repo = _repo_with_manifest(tmp_path, "[permissions]", 'wheels = ["./wheels/x-1-py3-none-any.whl"]\n\n[permissions]')
    with pytest.raises(build_extension.BuildError, match="wheels"):
        build_extension.build(tmp_path / "out", repo=repo)


def test_validator_rejects_a_bad_manifest(tmp_path):
    repo = _repo_with_manifest(tmp_path, 'type = "add-on"', 'type = "addon"')
    with pytest.raises(build_extension.BuildError, match="type"):
        build_extension.build(tmp_path / "out", repo=repo)


def test_cli_prints_zip_and_size(tmp_path, capsys):
    assert build_extension.main(["--out", str(tmp_path)]) == 0
    line = capsys.readouterr().out.strip()
    zips = list(tmp_path.glob("remos-*.zip"))
    assert len(zips) == 1 and line.startswith(str(zips[0])) and f"{zips[0].stat().st_size} bytes" in line


@pytest.mark.slow  # a fresh bpy session plus an install: ~6-12 s on 2 cores
def test_install_enable_generate_disable(built_zip, scene, random_checkpoint, tmp_path):
    actor = rigs.build_cmu_rig("Actor")
    rigs.key_actor_motion(actor, range(F0, F1 + 1))
    reactor = rigs.build_cmu_rig("Reactor", location=(0.0, -1.2, 0.0))
    reactor.rotation_euler.z = 3.14159
    blend = tmp_path / "pair.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)

    script, args, out = tmp_path / "session.py", tmp_path / "args.json", tmp_path / "report.json"
    script.write_text(SESSION)
    args.write_text(json.dumps({"zip": str(built_zip), "blend": str(blend),
                                "checkpoint": str(random_checkpoint), "out": str(out)}))
    home = tmp_path / "blender_user"
    proc = subprocess.run([sys.executable, str(script), str(args)], cwd=tmp_path, env=_isolated_env(home),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"fresh bpy session failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    r = json.loads(out.read_text())

    assert Path(r["repo_dir"]).is_relative_to(home), "the install must go to the redirected user folder"
    assert r["install"] == ["FINISHED"] and r["enabled_after_install"]
    assert Path(r["addon_file"]).is_relative_to(home)
    site = Path(r["site_packages"])
    assert site.is_relative_to(home), "Blender must install the wheel under the redirected user folder"
    assert [d for d in r["dist_info"] if d.startswith("remos_model_core-")], r["dist_info"]
    assert Path(r["core_file"]).is_relative_to(site), "model_core must be the one Blender installed from the wheel"
    assert Path(r["default_checkpoint"]).is_relative_to(site)
    assert r["generate"] == ["FINISHED"], r["status"]
    assert r["reactor_action"] == "ReMoS_seed7"
    assert r["key_frames"] == list(range(F0, F1 + 1)) and r["keys"] > 20 * (F1 - F0 + 1)
    assert r["value_spread"] > 1e-3, "the reactor's keys do not move"
    assert r["actor_action_after"] == r["actor_action_before"]
    assert not r["repo_addon_imported"]
    assert {"checkpoint", "sampler", "retarget"} <= set(r["core_used"]), "the add-on must use the installed model_core"
    assert not r["enabled_after_disable"]
    assert not r["scene_prop_after_disable"] and not r["operator_after_disable"]
    assert r["uninstall"] == ["FINISHED"] and not r["installed_after_uninstall"]
    assert not r["core_after_uninstall"], "Blender removes the wheel's files with the last extension that lists it"
    assert not [d for d in r["dist_info_after_uninstall"] if d.startswith("remos_model_core-")]
