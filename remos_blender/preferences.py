"""Add-on preferences: is torch importable, Install PyTorch, an existing site-packages folder,
and the authors' released weights (where to get them, their licence, Add model...)."""

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import bpy
from bpy.props import CollectionProperty, IntProperty, StringProperty
from bpy.types import AddonPreferences, Operator, OperatorFileListElement
from model_core.official import release

from . import torch_env

ADDON_ID = __package__
OFFLINE_HINT = ("Blender is offline: enable Edit > Preferences > System > Network > "
                "Allow Online Access (or start Blender with --online-mode), then click Install PyTorch again")


def user_dir(sub: str, create: bool = False) -> Path:
    """A writable per-user folder of the add-on (the extension user dir when installed as one)."""
    if ADDON_ID.startswith("bl_ext."):
        return Path(bpy.utils.extension_path_user(ADDON_ID, path=sub, create=create))
    base = bpy.utils.user_resource("DATAFILES", path=os.path.join("remos_blender", sub), create=create)
    return Path(base)


def install_target() -> Path:
    """Where Install PyTorch puts packages (added to sys.path at register)."""
    return user_dir("site-packages")


def addon_prefs(context=None):
    """This add-on's preferences, or None when it was registered without being enabled as an add-on."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_ID)
    return addon.preferences if addon is not None else None


def cpu_threads(context=None) -> int:
    """The CPU thread setting (0 = automatic)."""
    prefs = addon_prefs(context)
    return prefs.cpu_threads if prefs is not None else 0


def apply_paths(context=None) -> None:
    """Put the install target and the user's site-packages (if set) on sys.path."""
    torch_env.add_site_packages(str(install_target()))
    prefs = addon_prefs(context)
    if prefs is not None and prefs.site_packages:
        torch_env.add_site_packages(bpy.path.abspath(prefs.site_packages))
    torch_env.forget()


def _site_packages_changed(self, context) -> None:
    path = bpy.path.abspath(self.site_packages) if self.site_packages else ""
    if path and not os.path.isdir(path):
        self.install_result = f"Site-packages folder {path} does not exist"
        return
    apply_paths(context)
    ok, version, _d, _r = torch_env.torch_status(refresh=True)
    self.install_result = f"Using {path}" + (f" (torch {version})" if ok else " (no torch there)")


def pip_command(target: Path, packages: tuple[str, ...] = ("torch",)) -> list[str]:
    """Blender's own Python installing `packages` into `target`."""
    return [sys.executable, "-m", "pip", "install", "--upgrade", "--target", str(target), *packages]


class PipInstall:
    """`python -m pip install --target DIR torch` in a subprocess; output gathered by a thread."""

    def __init__(self, target: Path, packages: tuple[str, ...] = ("torch",)):
        self.command = pip_command(target, packages)
        self.lines: list[str] = []
        self.returncode: int | None = None
        self.started = time.monotonic()
        self._proc = subprocess.Popen(self.command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      text=True, bufsize=1)
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in self._proc.stdout:
            self.lines.append(line.rstrip())
        self.returncode = self._proc.wait()

    @property
    def done(self) -> bool:
        """The process exited and its output is read."""
        return self.returncode is not None

    def last_line(self) -> str:
        """The latest line pip printed."""
        return self.lines[-1] if self.lines else "starting pip"

    def cancel(self) -> None:
        """Stop the install."""
        if self._proc.poll() is None:
            self._proc.terminate()


class REMOS_OT_install_torch(Operator):
    """Install PyTorch with Blender's own Python into the add-on's user folder (needs online access)"""

    bl_idname = "remos.install_torch"
    bl_label = "Install PyTorch"

    _job: PipInstall | None = None
    _timer = None

    def execute(self, context):
        if not bpy.app.online_access:
            self.report({"ERROR"}, OFFLINE_HINT)
            _set_result(context, OFFLINE_HINT)
            return {"CANCELLED"}
        target = install_target()
        target.mkdir(parents=True, exist_ok=True)
        self._job = PipInstall(target)
        if context.window is None or bpy.app.background:
            while not self._job.done:
                time.sleep(0.2)
            return self._finish(context)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.5, window=context.window)
        wm.modal_handler_add(self)
        _set_result(context, "Installing PyTorch: starting pip")
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            self._job.cancel()
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        if not self._job.done:
            elapsed = time.monotonic() - self._job.started
            _set_result(context, f"Installing PyTorch ({elapsed:.0f} s): {self._job.last_line()[:90]}")
            context.workspace.status_text_set(f"ReMoS: installing PyTorch ({elapsed:.0f} s)")
            for area in context.screen.areas if context.screen else ():
                area.tag_redraw()
            return {"PASS_THROUGH"}
        context.window_manager.event_timer_remove(self._timer)
        context.workspace.status_text_set(None)
        return self._finish(context)

    def _finish(self, context):
        job = self._job
        if job.returncode != 0:
            tail = " | ".join(job.lines[-3:])
            message = f"PyTorch install failed (pip exit {job.returncode}): {tail}"
            self.report({"ERROR"}, message)
            _set_result(context, message)
            return {"CANCELLED"}
        apply_paths(context)
        ok, version, devices, reason = torch_env.torch_status(refresh=True)
        message = (f"PyTorch {version} installed ({', '.join(devices)})" if ok else
                   f"pip finished but torch still cannot be imported: {reason}; restart Blender")
        self.report({"INFO"} if ok else {"WARNING"}, message)
        _set_result(context, message)
        return {"FINISHED"}


class REMOS_OT_refresh_torch(Operator):
    """Check again whether PyTorch can be imported"""

    bl_idname = "remos.refresh_torch"
    bl_label = "Check PyTorch"

    def execute(self, context):
        apply_paths(context)
        ok, version, devices, reason = torch_env.torch_status(refresh=True)
        self.report({"INFO"}, f"torch {version} ({', '.join(devices)})" if ok else reason)
        return {"FINISHED"}


def model_folder(create: bool = False) -> Path:
    """The user's model folder: the extension's checkpoints folder (listed in the panel), or the
    add-on's per-user folder when it runs from a plain add-on install."""
    return user_dir("checkpoints", create=create)  # the extension's own folder when installed as one


class REMOS_OT_add_model(Operator):
    """Add the authors' two released .p files (converted) or a converted .pt to your model folder"""

    bl_idname = "remos.add_model"
    bl_label = "Add model..."

    filepath: StringProperty(subtype="FILE_PATH", options={"SKIP_SAVE"})
    directory: StringProperty(subtype="DIR_PATH", options={"SKIP_SAVE"})
    files: CollectionProperty(type=OperatorFileListElement, options={"SKIP_SAVE"})
    filter_glob: StringProperty(default="*.p;*.pt", options={"HIDDEN"})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        paths = [Path(self.directory) / f.name for f in self.files if f.name] or (
            [Path(self.filepath)] if self.filepath else [])
        ok, _v, _d, reason = torch_env.torch_status()
        if not ok:
            return self._fail(context, f"Adding a model needs PyTorch ({reason}); install it above first")
        from model_core.official import importer   # imports torch: only once torch is there
        log: list[str] = []
        try:
            target = importer.install_model(paths, model_folder(create=True), log=log.append)
        except importer.OfficialImportError as exc:
            return self._fail(context, str(exc))
        remos = getattr(context.scene, "remos", None)
        if remos is not None:  # use it right away
            remos.checkpoint = str(target)
        message = f"Added {target.name} to {target.parent}" + (f" ({'; '.join(log)})" if log else "")
        self.report({"INFO"}, message)
        _set_result(context, message)
        return {"FINISHED"}

    def _fail(self, context, message: str):
        self.report({"ERROR"}, message)
        _set_result(context, message)
        return {"CANCELLED"}


def _set_result(context, text: str) -> None:
    prefs = addon_prefs(context)
    if prefs is not None:
        prefs.install_result = text


class REMOS_AddonPreferences(AddonPreferences):
    """Where PyTorch comes from."""

    bl_idname = ADDON_ID

    site_packages: StringProperty(
        name="Existing site-packages", subtype="DIR_PATH", update=_site_packages_changed,
        description="A folder that already contains torch (e.g. a Python 3.11 venv's site-packages)")
    install_result: StringProperty(name="Result", options={"SKIP_SAVE"})
    cpu_threads: IntProperty(
        name="CPU threads", default=0, min=0, max=256,
        description="Torch threads for generation on the CPU; 0 = all cores but one (the UI keeps one)")

    def draw(self, context):
        layout = self.layout
        ok, version, devices, reason = torch_env.torch_status()
        box = layout.box()
        if ok:
            box.label(text=f"PyTorch {version} is importable", icon="CHECKMARK")
            box.label(text="Devices: " + ", ".join(devices))
        else:
            box.label(text="PyTorch is not importable", icon="ERROR")
            for part in wrap(reason, 90):
                box.label(text=part)
        row = layout.row()
        row.operator(REMOS_OT_install_torch.bl_idname, icon="IMPORT")
        row.operator(REMOS_OT_refresh_torch.bl_idname, icon="FILE_REFRESH")
        if not bpy.app.online_access:
            layout.label(text=OFFLINE_HINT, icon="INFO")
        layout.label(text=f"Installs into {install_target()}")
        layout.prop(self, "site_packages")
        layout.prop(self, "cpu_threads")
        box = layout.box()
        box.label(text="The authors' released Lindy Hop model (body and hand networks)", icon="ARMATURE_DATA")
        for part in wrap(release.LICENCE, 90):
            box.label(text=part)
        row = box.row()
        row.operator("wm.url_open", text="Project page", icon="URL").url = release.PROJECT_PAGE
        row.operator(REMOS_OT_add_model.bl_idname, icon="ADD")
        box.label(text=f"Download {release.WEIGHTS_URL} yourself, unzip it, then Add model... with the "
                       "two .p files (or a converted .pt).")
        box.label(text=f"Models go to {model_folder()}")
        if self.install_result:
            for part in wrap(self.install_result, 110):
                layout.label(text=part)


def wrap(text: str, width: int) -> list[str]:
    """Split text into lines of at most `width` characters (panel labels do not wrap)."""
    words, lines, line = text.split(), [], ""
    for word in words:
        if len(line) + len(word) + 1 > width and line:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return lines + ([line] if line else [])


CLASSES = (REMOS_OT_install_torch, REMOS_OT_refresh_torch, REMOS_OT_add_model, REMOS_AddonPreferences)


def register() -> None:
    """Register the preferences and make installed packages importable."""
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    try:
        apply_paths()
    except Exception:  # preferences not reachable yet (restricted context at startup)
        torch_env.add_site_packages(str(install_target()))


def unregister() -> None:
    """Unregister the preferences."""
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
