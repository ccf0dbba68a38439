"""A Workbench picture of the plan: target in coverage colours, scanners and graph tubes."""

import math

import bpy
import numpy as np

from .scene import COLLECTION, OWNED, view_matrix

RENDER_CAMERA = "Scan Plan Camera"


def frame_camera(points, aspect):
    """Put the plan's overview camera where it sees all `points` (n, 3); returns the camera object."""
    coll = bpy.data.collections[COLLECTION]
    cam_ob = bpy.data.objects.get(RENDER_CAMERA)
    if cam_ob is None or not cam_ob.get(OWNED):
        cam = bpy.data.cameras.new(RENDER_CAMERA)
        cam_ob = bpy.data.objects.new(RENDER_CAMERA, cam)
        cam_ob[OWNED] = True
        coll.objects.link(cam_ob)
    cam = cam_ob.data
    cam.lens = 40.0
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    radius = max(float(np.linalg.norm(points - centre, axis=1).max()), 1e-6)
    half = 0.5 * min(cam.angle_x, cam.angle_x / aspect if aspect > 1 else cam.angle_x)
    distance = 1.1 * radius / math.sin(half)
    direction = np.array([-0.6, 0.75, -0.45])   # looking from front-right, above
    direction /= np.linalg.norm(direction)
    position = centre - distance * direction
    up = np.array([0.0, 0.0, 1.0]) - direction[2] * direction
    cam_ob.matrix_world = view_matrix(position, direction, up / np.linalg.norm(up))
    cam.clip_start = distance * 1e-3
    cam.clip_end = distance + 2 * radius
    return cam_ob


def render_plan(filepath, doc, resolution=(1280, 960)):
    """Render the scene with Workbench into `filepath` (PNG), framing the plan's target and views."""
    scene = bpy.context.scene
    pts = [np.asarray(doc["target"]["bbox_min"]), np.asarray(doc["target"]["bbox_max"])]
    pts += [np.asarray(v["position"]) for v in doc["views"]]
    cam_ob = frame_camera(np.array(pts), resolution[0] / resolution[1])
    previous_camera = scene.camera
    scene.camera = cam_ob
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.film_transparent = False
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "VERTEX"
    shading.show_cavity = False
    scene.render.filepath = filepath
    try:
        bpy.ops.render.render(write_still=True)
    finally:
        scene.camera = previous_camera or cam_ob
