"""The demo's Blender-rendered picture: a body mesh skinned to the rig, staged and rendered by Workbench."""
import numpy as np
import bpy
from mathutils import Quaternion

from model_core.preview import write_png
from remos_blender.demo import add_body_mesh, render_strip, stage_scene
from remos_blender.rig_builder import build_cmu_rig


def test_body_mesh_follows_the_pose_and_workbench_renders_it(scene, tmp_path):
    rig = build_cmu_rig("Actor")
    body = add_body_mesh(rig, (0.8, 0.2, 0.2))
    assert {g.name for g in body.vertex_groups} <= {b.name for b in rig.data.bones}
    assert len(body.vertex_groups) > 20 and body.modifiers["Armature"].object == rig

    def verts():
        dg = bpy.context.evaluated_depsgraph_get()
        mesh = body.evaluated_get(dg).to_mesh()
        out = np.array([tuple(body.matrix_world @ v.co) for v in mesh.vertices])
        body.evaluated_get(dg).to_mesh_clear()
        return out

    rest = verts()
    bone = rig.pose.bones["RightArm"]
    bone.rotation_mode = "QUATERNION"
    bone.rotation_quaternion = Quaternion((1, 0, 0), 1.2)
    bpy.context.view_layer.update()
    moved = np.linalg.norm(verts() - rest, axis=-1)
    arm = body.vertex_groups["RightForeArm"].index
    forearm = [v.index for v in body.data.vertices if any(g.group == arm for g in v.groups)]
    assert moved[forearm].min() > 0.05 and np.median(moved) < 1e-6   # the arm moves, the rest stays

    stage_scene(scene, [rig], 2)
    png = render_strip(scene, [1, 2], tmp_path / "strip.png", write_png)
    data = png.read_bytes()
    w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert (w, h) == (2 * scene.render.resolution_x, scene.render.resolution_y)
    image = bpy.data.images.load(str(png))
    px = np.array(image.pixels[:]).reshape(h, w, 4)[..., :3]
    reddish = (px[..., 0] > px[..., 2] + 0.15).sum()
    assert reddish > 200                                # the body is in the picture
