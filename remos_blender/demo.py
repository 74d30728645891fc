"""The demo (README's first command): python -m remos_blender.demo [--out out] [--quality fast]

Builds a scene with two CMU-named rigs, keys an actor performance made by the project's own
code (walk up, reach out, shake hands, step back), generates the reaction with the starter
model through the add-on's operator at the panel's defaults (model_core.settings.GenerationSettings),
bakes it, gives both rigs a simple body mesh skinned to
their bones (Armature modifier, one vertex group per bone), a floor and a camera, and writes
out/demo.blend. Blender itself (Workbench, headless) then renders from that scene
out/demo.png (a strip of frames) and out/demo.mp4 (the whole clip, small and at half rate).
Needs nothing beyond the repository.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import bpy
import numpy as np
from model_core import choreography, preview
from model_core.settings import QUALITIES, GenerationSettings


def _stage(timings: dict, name: str, start: float) -> float:
    now = time.perf_counter()
    timings[name] = now - start
    print(f"  {name:<28s} {timings[name]:6.2f} s", flush=True)
    return now


def main(argv: list[str] | None = None) -> int:
    """Build, generate, bake, save; prints where the files are and stage timings."""
    p = argparse.ArgumentParser(prog="python -m remos_blender.demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out", help="output folder (default: out)")
    defaults = GenerationSettings()
    p.add_argument("--quality", choices=list(QUALITIES), default=defaults.quality,
                   help=f"the panel's Quality (default {defaults.quality})")
    p.add_argument("--seed", type=int, default=7, help="the take's seed (default 7)")
    p.add_argument("--seconds", type=float, default=6.0, help="length of the actor performance")
    p.add_argument("--checkpoint", default="", help="checkpoint (default: the bundled starter)")
    p.add_argument("--strip", type=int, default=6, help="frames in the picture strip")
    p.add_argument("--no-movie", dest="movie", action="store_false", help="skip the MP4")
    args = p.parse_args(argv)

    import remos_blender
    from remos_blender import rig_mapping, scene_io
    from remos_blender.bake import assign_result, bake_reaction
    from remos_blender.rig_builder import build_cmu_rig

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    print("ReMoS demo", flush=True)
    t0 = time.perf_counter()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    remos_blender.register()
    try:
        scene = bpy.context.scene
        scene.render.fps, scene.render.fps_base = 30, 1.0
        positions, skeleton = choreography.handshake_actor(fps=30.0, seconds=args.seconds)
        frames = positions.shape[0]
        scene.frame_start, scene.frame_end = 1, frames
        actor = build_cmu_rig("Actor")
        mapping = rig_mapping.resolve_mapping(actor, skeleton)
        action = bake_reaction(actor, scene_io.from_model_space(positions, scene), mapping, skeleton,
                               1, "Actor_handshake_blocking")
        assign_result(actor, action, keep_previous=False)
        t = _stage(timings, "scene + actor keys", t0)

        settings = scene.remos
        settings.actor = actor
        with bpy.context.temp_override(active_object=actor, selected_objects=[actor]):
            bpy.ops.remos.create_reactor()
        reactor = settings.reactor
        if args.checkpoint:
            settings.checkpoint = args.checkpoint
        settings.quality, settings.seed = args.quality.upper(), args.seed
        result = bpy.ops.remos.generate_reaction()
        if result != {"FINISHED"}:
            print(f"generation did not finish: {settings.status}", file=sys.stderr)
            return 1
        t = _stage(timings, f"generate + bake ({frames} frames)", t)

        for obj, colour in ((actor, preview.ACTOR_RGB), (reactor, preview.REACTOR_RGB)):
            add_body_mesh(obj, tuple(c / 255 for c in colour))
        stage_scene(scene, [actor, reactor], frames)
        blend = out / "demo.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(blend), check_existing=False)
        t = _stage(timings, "meshes + save .blend", t)
        picks = [int(round(x)) for x in np.linspace(1, frames, args.strip)]
        png = render_strip(scene, picks, out / "demo.png", preview.write_png)
        t = _stage(timings, f"render picture ({len(picks)} frames)", t)
        movie = render_movie(scene, out / "demo.mp4") if args.movie else None
        if movie:
            _stage(timings, "render movie", t)
        summary = f"reactor action: {settings.last_actions} (seed {settings.last_seed})"
    finally:
        remos_blender.unregister()
    print(f"wrote {blend}\nwrote {png}" + (f"\nwrote {movie}" if movie else "")
          + f"\n{summary}; total {sum(timings.values()):.1f} s", flush=True)
    return 0


# ---- what Blender shows: skinned bodies, floor, camera, Workbench renders ---------------------
def add_body_mesh(rig, colour: tuple[float, float, float]) -> bpy.types.Object:
    """A low-poly body skinned to `rig`: an octagonal tube along each bone, weighted to that bone."""
    verts, faces, groups = [], [], []
    sides = 8
    ring = np.stack([np.cos(np.arange(sides) * 2 * np.pi / sides), np.sin(np.arange(sides) * 2 * np.pi / sides)], 1)
    for bone in rig.data.bones:
        head, tail = np.array(bone.head_local), np.array(bone.tail_local)
        axis = tail - head
        length = float(np.linalg.norm(axis))
        if length < 1e-4:
            continue
        axis /= length
        side = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
        side /= np.linalg.norm(side)
        up = np.cross(axis, side)
        radius = 0.09 if bone.name == "Head" else float(np.clip(0.16 * length, 0.02, 0.07))
        start = len(verts)
        for end in (head, tail):
            verts += [end + radius * (c * side + s * up) for c, s in ring]
        faces += [(start + i, start + (i + 1) % sides, start + sides + (i + 1) % sides, start + sides + i)
                  for i in range(sides)]
        faces += [tuple(range(start, start + sides))[::-1], tuple(range(start + sides, start + 2 * sides))]
        groups.append((bone.name, list(range(start, start + 2 * sides))))
    mesh = bpy.data.meshes.new(f"{rig.name}_body")
    mesh.from_pydata([tuple(v) for v in verts], [], faces)
    body = bpy.data.objects.new(f"{rig.name}_body", mesh)
    bpy.context.scene.collection.objects.link(body)
    body.parent = rig
    for name, indices in groups:
        body.vertex_groups.new(name=name).add(indices, 1.0, "REPLACE")
    body.modifiers.new("Armature", "ARMATURE").object = rig
    body.color = colour + (1.0,)
    rig.show_in_front = False
    return body


def stage_scene(scene, rigs: list, frames: int) -> None:
    """Floor, side camera framing both rigs over the clip, Workbench at a small resolution."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    points = []
    for f in (1, frames // 2, frames):
        scene.frame_set(f)
        for rig in rigs:
            points += [rig.matrix_world @ pb.head for pb in rig.evaluated_get(depsgraph).pose.bones]
    pts = np.array([tuple(p) for p in points])
    centre, span = pts.mean(0), float(np.ptp(pts[:, :2], axis=0).max())
    bpy.ops.mesh.primitive_plane_add(size=max(40.0, 4 * span), location=(centre[0], centre[1], 0.0))
    bpy.context.object.color = (0.82, 0.82, 0.80, 1.0)
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(cam)
    # look along +X at the pair (they face each other along Y), slightly from above
    distance = 1.6 * max(span, 2.0)
    cam.location = (centre[0] - distance, centre[1], 1.1)
    direction = np.array([centre[0], centre[1], 0.75]) - np.array(cam.location)
    from mathutils import Vector
    cam.rotation_euler = Vector(direction).to_track_quat("-Z", "Y").to_euler()
    cam.data.lens = 32
    scene.camera = cam
    scene.world = scene.world or bpy.data.worlds.new("World")
    scene.world.color = (0.93, 0.93, 0.95)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "OBJECT"
    scene.display.shading.show_shadows = True
    scene.render.resolution_x, scene.render.resolution_y = 480, 270
    scene.render.resolution_percentage = 100
    for rig in rigs:
        rig.hide_render = True
    scene.frame_set(1)


def render_strip(scene, frames: list[int], path: Path, write_png) -> Path:
    """Render the given frames with the scene's camera and write them side by side as one PNG."""
    settings = scene.render.image_settings
    if hasattr(settings, "media_type"):
        settings.media_type = "IMAGE"
    settings.file_format = "PNG"
    tiles = []
    tmp = Path(path).with_suffix(".frame.png")
    for f in frames:
        scene.frame_set(f)
        scene.render.filepath = str(tmp)
        bpy.ops.render.render(write_still=True)
        image = bpy.data.images.load(str(tmp), check_existing=False)
        w, h = image.size
        px = np.array(image.pixels[:], dtype=np.float32).reshape(h, w, 4)[::-1, :, :3]
        bpy.data.images.remove(image)
        tiles.append((np.clip(px, 0, 1) * 255).astype(np.uint8))
    tmp.unlink(missing_ok=True)
    return write_png(path, np.concatenate(tiles, axis=1))


def render_movie(scene, path: Path, step: int = 3, percent: int = 75) -> Path:
    """The whole clip as H.264 MP4 at the scene's fps / step (every step-th frame), `percent` size."""
    settings = scene.render.image_settings
    if hasattr(settings, "media_type"):  # Blender 5.0 splits images from movies
        settings.media_type = "VIDEO"
    settings.file_format = "FFMPEG"
    scene.render.ffmpeg.format = "MPEG4"
    scene.render.ffmpeg.codec = "H264"
    scene.frame_step = step
    fps = scene.render.fps
    scene.render.fps = max(1, fps // step)
    scene.render.filepath = str(path)
    scene.render.resolution_percentage = percent
    try:
        bpy.ops.render.render(animation=True)
    finally:
        scene.render.fps, scene.frame_step, scene.render.resolution_percentage = fps, 1, 100
    return Path(path)


if __name__ == "__main__":
    sys.exit(main())
