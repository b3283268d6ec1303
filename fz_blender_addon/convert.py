"""Engine arrays (numpy) -> Blender data: meshes, point clouds, cameras, images, materials.

The only place that builds Blender data from engine arrays. It converts, never computes: every
coordinate handed in is already in the **world (scene) frame**, metres, and objects are created
with an identity transform, except cameras, which are placed by their ``cam2world``.

Everything is built through a ``Builder``: data-blocks are created unlinked, the links into the
scene (and changes to scene settings) are deferred and applied only when the whole build has
succeeded; on any exception everything created is removed again, so an operator that fails
leaves nothing half-built::

    with Builder(context.scene) as b:
        coll = new_collection(b, "FZ Room")
        obj = mesh_object(b, "Room", vertices_world, faces)
        b.link_object(obj, coll)
        b.link_collection(coll)          # applied last, at the end of the with-block
"""
from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix

# OpenCV camera axes (x right, y down, z forward) -> Blender camera axes (x right, y up, the
# camera looks down -z): a rotation by 180 degrees about x, applied on the right of cam2world.
OPENCV_TO_BLENDER_CAMERA = np.diag([1.0, -1.0, -1.0, 1.0])
SENSOR_WIDTH_MM = 36.0
SCAN_COLOR_ATTRIBUTE = "Col"
SCAN_POINT_RADIUS_M = 0.004
TAG = "fz_kind"  # custom property naming what an FZ data-block is


def _alive(idblock) -> bool:
    try:
        idblock.name  # noqa: B018 - raises ReferenceError once removed
        return True
    except ReferenceError:
        return False


class Builder:
    """Tracks what a build creates; links to the scene last; removes everything on failure."""

    def __init__(self, scene):
        self.scene = scene
        self.created: list = []
        self._deferred: list = []  # (do, undo)

    # -- tracking ---------------------------------------------------------------------------
    def track(self, idblock):
        """Remember a data-block this build created (removed again if the build fails)."""
        self.created.append(idblock)
        return idblock

    def defer(self, do, undo) -> None:
        """Run ``do()`` when the build succeeds; ``undo()`` reverts it if a later step fails."""
        self._deferred.append((do, undo))

    def link_object(self, obj, collection) -> None:
        self.defer(lambda: collection.objects.link(obj), lambda: collection.objects.unlink(obj))

    def link_collection(self, collection, parent=None) -> None:
        """Link ``collection`` under ``parent`` (default: the scene's master collection)."""
        parent = parent if parent is not None else self.scene.collection
        self.defer(lambda: parent.children.link(collection), lambda: parent.children.unlink(collection))

    def set_later(self, owner, attr: str, value) -> None:
        """``setattr(owner, attr, value)`` at commit time; the old value is restored on failure."""
        old = []

        def do():
            old.append(getattr(owner, attr))
            setattr(owner, attr, value)

        def undo():
            if old:
                setattr(owner, attr, old[0])

        self.defer(do, undo)

    # -- commit / rollback -----------------------------------------------------------------
    def rollback(self) -> None:
        """Remove every data-block this build created (objects, meshes, cameras, images, ...)."""
        ids = [i for i in self.created if _alive(i)]
        self.created.clear()
        if ids:
            bpy.data.batch_remove(ids)

    def commit(self) -> None:
        undo_stack = []
        try:
            for do, undo in self._deferred:
                do()
                undo_stack.append(undo)
        except BaseException:
            for undo in reversed(undo_stack):
                try:
                    undo()
                except Exception:
                    pass
            self.rollback()
            raise
        finally:
            self._deferred.clear()

    def __enter__(self) -> "Builder":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is not None:
            self._deferred.clear()
            self.rollback()
            return False
        self.commit()
        return False


# -- generic data-blocks -----------------------------------------------------------------------
def new_collection(b: Builder, name: str):
    coll = b.track(bpy.data.collections.new(name))
    coll[TAG] = "collection"
    return coll


def find_collection(scene, name: str):
    """A collection called ``name`` already linked (directly) under the scene's master collection."""
    coll = scene.collection.children.get(name)
    return coll


def new_object(b: Builder, name: str, data, kind: str):
    obj = b.track(bpy.data.objects.new(name, data))
    obj[TAG] = kind
    return obj


def _mesh_from_arrays(b: Builder, name: str, vertices, faces=None):
    """A mesh from (V, 3) world-frame vertices and optional (F, 3) triangle indices."""
    v = np.ascontiguousarray(vertices, dtype=np.float32).reshape(-1, 3)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"mesh '{name}': vertices have non-finite values")
    f = None
    if faces is not None and len(faces):
        f = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"mesh '{name}': face indices out of range [0, {len(v)})")
        f = f.astype(np.int32)
    mesh = b.track(bpy.data.meshes.new(name))
    mesh.vertices.add(len(v))
    mesh.vertices.foreach_set("co", v.ravel())
    if f is not None:
        mesh.loops.add(f.size)
        mesh.loops.foreach_set("vertex_index", f.ravel())
        mesh.polygons.add(len(f))
        mesh.polygons.foreach_set("loop_start", np.arange(0, f.size, 3, dtype=np.int32))
    mesh.update(calc_edges=f is not None)
    return mesh


def mesh_object(b: Builder, name: str, vertices, faces, material=None, kind: str = "mesh"):
    """A triangle-mesh object: ``vertices`` (V, 3) world frame, metres; ``faces`` (F, 3)."""
    mesh = _mesh_from_arrays(b, name, vertices, faces)
    if material is not None:
        mesh.materials.append(material)
    return new_object(b, name, mesh, kind)


def material(b: Builder, name: str, color=(0.8, 0.8, 0.8), color_attribute: str | None = None):
    """A Principled material (reused when one made by FZ Fit with that name exists).

    color: RGB in [0, 1] (linear) for the base colour and the solid-mode colour;
    color_attribute: name of a colour attribute of the geometry to use as base colour instead.
    """
    existing = bpy.data.materials.get(name)
    tag = f"material:{color_attribute or ''}"
    if existing is not None and existing.get(TAG) == tag:
        return existing
    mat = b.track(bpy.data.materials.new(name))
    mat[TAG] = tag
    mat.diffuse_color = (*color[:3], 1.0)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = next((n for n in nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is None:
        bsdf = nodes.new("ShaderNodeBsdfPrincipled")
        out = next(n for n in nodes if n.type == "OUTPUT_MATERIAL")
        links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    bsdf.inputs["Base Color"].default_value = (*color[:3], 1.0)
    bsdf.inputs["Roughness"].default_value = 0.8
    if color_attribute:
        attr = nodes.new("ShaderNodeAttribute")
        attr.attribute_type = "GEOMETRY"
        attr.attribute_name = color_attribute
        attr.location = (bsdf.location.x - 250, bsdf.location.y)
        links.new(attr.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


# -- point clouds ------------------------------------------------------------------------------
def _points_node_group(b: Builder, mat):
    """Geometry nodes: mesh vertices -> point cloud (radius from the modifier) with ``mat``.

    Loose vertices are invisible in Object mode and do not render; this makes them points that
    show in the viewport and render in Cycles and Eevee, keeping the colour attribute.
    """
    name = f"FZ points ({mat.name})"
    existing = bpy.data.node_groups.get(name)
    if existing is not None and existing.get(TAG) == "points":
        return existing
    ng = b.track(bpy.data.node_groups.new(name, "GeometryNodeTree"))
    ng[TAG] = "points"
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    radius = ng.interface.new_socket("Radius", in_out="INPUT", socket_type="NodeSocketFloat")
    radius.default_value = SCAN_POINT_RADIUS_M
    radius.min_value = 0.0
    radius.subtype = "DISTANCE"
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gin, gout = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
    to_points = ng.nodes.new("GeometryNodeMeshToPoints")
    to_points.mode = "VERTICES"
    set_mat = ng.nodes.new("GeometryNodeSetMaterial")
    set_mat.inputs["Material"].default_value = mat
    gin.location, to_points.location, set_mat.location, gout.location = (-400, 0), (-150, 0), (100, 0), (350, 0)
    ng.links.new(gin.outputs["Geometry"], to_points.inputs["Mesh"])
    ng.links.new(gin.outputs["Radius"], to_points.inputs["Radius"])
    ng.links.new(to_points.outputs["Points"], set_mat.inputs["Geometry"])
    ng.links.new(set_mat.outputs["Geometry"], gout.inputs["Geometry"])
    return ng


def point_cloud_object(b: Builder, name: str, points, colors=None, mat=None,
                       radius: float = SCAN_POINT_RADIUS_M, kind: str = "scan"):
    """A point cloud: a mesh with one vertex per point (no edges, no faces), in order.

    points: (N, 3) world frame, metres. colors: (N, 3) RGB in [0, 1] as stored in the image
    (sRGB), saved as the byte colour attribute ``Col``; or None. mat: the material (see
    ``material(..., color_attribute="Col")``). A geometry-nodes modifier turns the vertices into
    render points of ``radius`` metres.
    """
    mesh = _mesh_from_arrays(b, name, points)
    if colors is not None:
        c = np.asarray(colors, dtype=np.float32).reshape(-1, 3)
        if len(c) != len(mesh.vertices):
            raise ValueError(f"point cloud '{name}': {len(c)} colours for {len(mesh.vertices)} points")
        rgba = np.ones((len(c), 4), dtype=np.float32)
        rgba[:, :3] = np.clip(c, 0.0, 1.0)
        attr = mesh.color_attributes.new(SCAN_COLOR_ATTRIBUTE, "BYTE_COLOR", "POINT")
        attr.data.foreach_set("color_srgb", rgba.ravel())
        mesh.color_attributes.active_color = attr
    obj = new_object(b, name, mesh, kind)
    if mat is not None:
        mesh.materials.append(mat)
        mod = obj.modifiers.new("FZ points", "NODES")
        mod.node_group = _points_node_group(b, mat)
        ident = next(s.identifier for s in mod.node_group.interface.items_tree
                     if getattr(s, "in_out", None) == "INPUT" and s.name == "Radius")
        mod[ident] = float(radius)
    return obj


def subsample(points, max_points: int, seed: int = 0):
    """``points`` (N, 3), or ``max_points`` of them picked at random (seeded, in their order)
    when there are more: a display that does not hide what it surrounds. Returns (points, picked
    indices or None)."""
    pts = np.asarray(points)
    if max_points <= 0 or len(pts) <= max_points:
        return pts, None
    idx = np.sort(np.random.default_rng(seed).choice(len(pts), size=int(max_points), replace=False))
    return pts[idx], idx


def key_visible_at(b: Builder, obj, frame: int) -> None:
    """Key a point cloud (``point_cloud_object`` with a material) shown at Blender frame
    ``frame`` only: its points modifier on at that frame, off on the frames before and after
    (constant keys); without the modifier its loose vertices neither show in Object mode nor
    render. The object's own visibility stays the user's (and the figure's) to set. The action
    is tracked by ``b`` (removed if the build fails)."""
    mod = obj.modifiers.get("FZ points")
    if mod is None:
        return
    frame = int(frame)
    for attr in ("show_viewport", "show_render"):
        for f, shown in ((frame - 1, False), (frame, True), (frame + 1, False)):
            setattr(mod, attr, shown)
            mod.keyframe_insert(attr, frame=f)
        setattr(mod, attr, True)
    action = obj.animation_data.action
    b.track(action)
    action[TAG] = "visibility"
    for fc in getattr(action, "fcurves", []):
        for k in fc.keyframe_points:
            k.interpolation = "CONSTANT"


def set_points_radius(obj, radius: float) -> None:
    """The render radius (metres) of a point cloud built by ``point_cloud_object``."""
    mod = obj.modifiers.get("FZ points")
    if mod is None or mod.node_group is None:
        return
    ident = next((s.identifier for s in mod.node_group.interface.items_tree
                  if getattr(s, "in_out", None) == "INPUT" and s.name == "Radius"), None)
    if ident is not None:
        mod[ident] = float(radius)
        obj.update_tag()


# -- cameras -----------------------------------------------------------------------------------
def pixel_aspect(fx: float, fy: float) -> tuple[float, float]:
    """(pixel_aspect_x, pixel_aspect_y) giving Blender's vertical focal length ``fy`` when the
    horizontal one is ``fx`` (Blender: fy = fx * aspect_x / aspect_y; both must be >= 1)."""
    return (fy / fx, 1.0) if fy >= fx else (1.0, fx / fy)


def camera_object(b: Builder, name: str, cam2world, fx: float, fy: float, cx: float, cy: float,
                  width: int, height: int, clip_start: float = 0.05, clip_end: float = 100.0):
    """A perspective camera matching a pinhole camera in OpenCV's convention.

    cam2world: (4, 4) camera frame (x right, y down, z forward) -> world frame, metres.
    fx, fy, cx, cy: pixels, pixel centres at integer coordinates (OpenCV); width, height:
    image size, pixels. The scene must render at ``width`` x ``height`` with the pixel aspect
    of ``pixel_aspect(fx, fy)``: see ``match_render_to_camera``. Distortion is not modelled.
    """
    cam = b.track(bpy.data.cameras.new(name))
    cam[TAG] = "camera"
    cam.type = "PERSP"
    cam.sensor_fit = "HORIZONTAL"
    cam.sensor_width = SENSOR_WIDTH_MM
    cam.lens = fx * SENSOR_WIDTH_MM / width
    aspect_x, aspect_y = pixel_aspect(fx, fy)
    # Shifts are in units of the image width (horizontal fit); y rows are (aspect_y/aspect_x) tall.
    cam.shift_x = ((width - 1) / 2.0 - cx) / width
    cam.shift_y = (cy - (height - 1) / 2.0) * (aspect_y / aspect_x) / width
    cam.clip_start, cam.clip_end = clip_start, clip_end
    cam["fz_intrinsics"] = {"fx": float(fx), "fy": float(fy), "cx": float(cx), "cy": float(cy),
                            "width": int(width), "height": int(height)}
    obj = new_object(b, name, cam, "camera")
    m = np.asarray(cam2world, dtype=np.float64).reshape(4, 4) @ OPENCV_TO_BLENDER_CAMERA
    obj.matrix_world = Matrix(m.tolist())
    return obj


def match_render_to_camera(b: Builder, scene, camera_obj, fx: float, fy: float, width: int, height: int) -> None:
    """At commit: render size and pixel aspect of ``scene`` as the camera needs, and make it the
    scene's camera (restored if the build fails)."""
    aspect_x, aspect_y = pixel_aspect(fx, fy)
    render = scene.render
    b.set_later(render, "resolution_x", int(width))
    b.set_later(render, "resolution_y", int(height))
    b.set_later(render, "pixel_aspect_x", float(aspect_x))
    b.set_later(render, "pixel_aspect_y", float(aspect_y))
    b.set_later(scene, "camera", camera_obj)


def camera_background(b: Builder, camera_obj, image_path: str, flip_x: bool = False, frames: int | None = None):
    """Load ``image_path`` and show it behind the camera's view (viewport camera view).

    flip_x mirrors it horizontally (PROX's calibration is in the mirrored image frame, the
    files are not mirrored). frames: ``image_path`` is the first of a numbered image sequence of
    this many pictures, shown one per Blender frame from frame 1. Returns the image, or None
    when the file cannot be read (nothing is left behind then).
    """
    before = set(bpy.data.images.keys())
    try:
        img = bpy.data.images.load(image_path, check_existing=True)
    except RuntimeError:
        return None
    created = img.name not in before
    if tuple(img.size) == (0, 0):  # unreadable: Blender loads lazily and gives a 0x0 image
        if created:
            bpy.data.images.remove(img)
        return None
    if created:
        b.track(img)
    cam = camera_obj.data
    if frames is not None:
        img.source = "SEQUENCE"
    bg = cam.background_images.new()
    bg.source = "IMAGE"
    bg.image = img
    if frames is not None:
        bg.image_user.frame_duration = int(frames)
        bg.image_user.frame_start = 1
        bg.image_user.frame_offset = 0
        bg.image_user.use_auto_refresh = True
    bg.use_flip_x = bool(flip_x)
    bg.frame_method = "STRETCH"
    bg.alpha = 1.0
    bg.display_depth = "BACK"
    cam.show_background_images = True
    return img
