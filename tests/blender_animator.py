"""What an animator does with a fitted body, headless: one child process, shared by the
``test_op_*.py`` modules (one per operator), run once per test session.

The child (the bpy module, the extension registered from its source folder, as in
``blender_harness``) works on a tiny synthetic recording renamed to one of PROX's real
recording names (29 characters): Import Scene twice, Import Frame, Fit Sequence (and again,
from the same fits), Fit Body twice, Compute Regions, Export of two bodies (and again), and
re-imports of the FBX, glTF and Alembic files with Blender's default import options. It only
reports what it saw (a JSON file); the tests assert on that.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import traceback
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_harness as H  # noqa: E402

LONG_REC = "BasementSittingBooth_00142_01"  # a PROX recording name: 29 characters
LONG_SCENE = "BasementSittingBooth"
_CACHE: dict = {}


def build_long_name_fixture(root, model=None) -> dict:
    """``blender_harness.build_fit_fixture`` with its recording and scene renamed to
    ``LONG_REC`` / ``LONG_SCENE`` (every file of PROX's layout that carries the names)."""
    fx = H.build_fit_fixture(root, model=model)
    root, rec = Path(fx["root"]), fx["recording"]
    scene = rec.rsplit("_", 2)[0]
    (root / "recordings" / rec).rename(root / "recordings" / LONG_REC)
    (root / "keypoints" / rec).rename(root / "keypoints" / LONG_REC)
    for folder in ("scenes", "cam2world", "sdf"):
        for p in (root / folder).glob(f"{scene}[._]*"):
            p.rename(p.with_name(LONG_SCENE + p.name[len(scene):]))
    return {"root": str(root), "recording": LONG_REC, "frames": fx["frames"]}


def animator_run(tmp_path_factory, model=None, timeout: float = 600.0) -> dict:
    """The child's checked facts (built once per session; ``tmp_path_factory``: pytest's)."""
    if "facts" not in _CACHE:
        work = tmp_path_factory.mktemp("animator")
        fx = build_long_name_fixture(work / "data", model=model)
        (work / "fixture.json").write_text(json.dumps(fx))
        out = work / "facts.json"
        t0 = time.monotonic()
        try:
            proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", str(work / "fixture.json"),
                                   str(work), str(out)], cwd=str(work), capture_output=True, text=True, timeout=timeout)
            rc, err = proc.returncode, proc.stderr
        except subprocess.TimeoutExpired as e:
            rc, err = "timeout", str(e.stderr or "")
        facts = json.loads(out.read_text()) if out.is_file() else None
        _CACHE["facts"] = {"returncode": rc, "stderr": err[-6000:], "facts": facts, "fixture": fx,
                           "seconds": time.monotonic() - t0}
    r = _CACHE["facts"]
    assert r["returncode"] == 0 and r["facts"] is not None, f"child exited {r['returncode']}:\n{r['stderr']}"
    f = r["facts"]
    assert f["errors"] == {}, "\n".join(f"--- {k}\n{v}" for k, v in f["errors"].items())
    return {**f, "fixture": r["fixture"], "seconds": r["seconds"]}


def _child(fixture_path: Path, work: Path, out: Path) -> None:  # noqa: C901 - one linear script
    os.environ["BLENDER_USER_RESOURCES"] = str(work / "blender_user")
    os.environ.setdefault("FZ_CACHE_DIR", str(Path.home() / ".cache" / "fz_fit"))
    fixture = json.loads(fixture_path.read_text())
    data_root, REC, FR = Path(fixture["root"]), fixture["recording"], fixture["frames"]
    facts: dict = {"errors": {}, "timings": {}}
    save, step = H.fact_recorder(facts, out, time.monotonic())

    import bpy  # noqa: I001 - bpy first: addon_utils comes with it
    import addon_utils
    from importlib import import_module

    H.register_from_source(bpy, work)
    scene = bpy.context.scene
    call = H.call_operator

    def settings(frames="0:2", results=""):
        p = scene.fz_fit
        p.data_root, p.recording, p.frames, p.method = str(data_root), REC, frames, "fz-tsv"
        p.overrides = "; ".join(H.FAST_OVERRIDES)
        p.results_root = results

    def local_vertices(obj):
        return H.evaluated_vertices(bpy, obj)

    def world_vertices(obj):
        m = np.array(obj.matrix_world)
        return local_vertices(obj) @ m[:3, :3].T + m[:3, 3]

    def fz_objects(kind):
        return [o for o in scene.objects if o.get("fz_kind") == kind]

    try:
        addon_utils.enable(H.MODULE, default_set=True)
        tasks = import_module(f"{H.MODULE}.fz_blender_addon.tasks")
        rb = import_module(f"{H.MODULE}.fz_blender_addon.rig_builder")
        body_mod = import_module(f"{H.MODULE}.core.body")
        rig_mod = import_module(f"{H.MODULE}.core.body.rig")
        writer = import_module(f"{H.MODULE}.core.data.writer")
        captured = H.capture_fit_work(tasks)

        def world_rig(body):
            import torch

            params = rb.body_params(body)
            model = body_mod.load_body_model("anny")
            return rig_mod.build_rig(model, [{k: torch.as_tensor(v[t:t + 1]) for k, v in params.items()}
                                            for t in range(len(body["fz_frames"]))])

        def rig_facts(body):
            """The rest pose (armature space, from the bones and the undeformed mesh), the
            placement, and how well Blender's deformed mesh matches the fitted body model."""
            rig = body.parent
            bones = rig.data.bones
            root = next(b for b in bones if b.parent is None)
            heads = {b.name: list(b.head_local) for b in bones}
            rest = np.zeros(len(body.data.vertices) * 3)
            body.data.vertices.foreach_get("co", rest)
            rest = rest.reshape(-1, 3)
            head_bone = next(b for b in bones if b.name.lower().startswith("head"))
            spine = [b for b in bones if b.name.lower().startswith(("spine", "neck"))]
            world = world_rig(body)
            skin = []
            for t, f in enumerate(body["fz_frame_numbers"]):
                scene.frame_set(int(f))
                skin.append(float(np.abs(world_vertices(body) - world.skin(t) - np.asarray(rig["fz_offset"])).max()))
            return {
                "rest_head_z": head_bone.head_local.z, "rest_feet_z": float(rest[:, 2].min()),
                "rest_front_y": float(rest[:, 1].min()), "rest_back_y": float(rest[:, 1].max()),
                "root": root.name, "root_head": list(root.head_local),
                "object_location": list(rig.matrix_world.translation),
                "object_rotation": [list(r) for r in np.array(rig.matrix_world)[:3, :3]],
                "world_root_frame1": world.posed[0, 0, :3, 3].tolist(),
                "bone_count": len(bones), "bone_names": [b.name for b in bones],
                "min_bone_length": min(b.length for b in bones),
                "spine_z_axes": [np.array(b.matrix_local)[:3, 2].tolist() for b in spine],
                "tails_at_child": sum(1 for b in bones if any(
                    (c.head_local - b.tail_local).length < 1e-5 for c in b.children)),
                "with_far_child": sum(1 for b in bones if any(
                    (c.head_local - b.head_local).length > 0.01 for c in b.children)),
                "skin_error": max(skin), "heads": len(heads),
            }

        @step("import_scene")
        def _():
            settings(frames="0")
            a = call(bpy.ops.fz.import_scene)
            user_cam = bpy.data.objects.new("User camera", bpy.data.cameras.new("User camera"))
            scene.collection.objects.link(user_cam)
            scene.camera = user_cam
            resolution = [scene.render.resolution_x, scene.render.resolution_y]
            b = call(bpy.ops.fz.import_scene)
            return {"first": a, "second": b, "rooms": len(fz_objects("scene")), "cameras": len(fz_objects("camera")),
                    "scene_camera": scene.camera.name, "resolution_kept":
                        [scene.render.resolution_x, scene.render.resolution_y] == resolution,
                    "collections": sorted(c.name for c in scene.collection.children)}

        def shown_at(obj, frame):
            scene.frame_set(frame)
            mod = obj.modifiers.get("FZ points")
            return bool(mod and mod.show_viewport and mod.show_render)

        @step("import_frame")
        def _():
            settings()
            scene.frame_set(1)
            res = call(bpy.ops.fz.import_frame)
            scans = sorted(fz_objects("scan"), key=lambda o: o["fz_frame_index"])
            return {"call": res, "scans": len(scans),
                    "shown": [[shown_at(o, f) for f in (1, 2)] for o in scans]}

        @step("fit_sequence")
        def _():
            settings()
            res = call(bpy.ops.fz.fit_sequence)
            body = bpy.data.objects.get(f"fz-tsv {REC}")
            f = rig_facts(body)
            uid = body.get("fz_uid")
            # again, from the same fits (no refit): replaced in place
            batch = captured[("fz-tsv",)]
            wrapped, tasks.fit_work = tasks.fit_work, (lambda req: (lambda progress, should_stop: batch))
            try:
                again = call(bpy.ops.fz.fit_sequence)
            finally:
                tasks.fit_work = wrapped
            seq = [o.name for o in fz_objects("body") if o.get("fz_role") == "sequence"]
            return {"call": res, "again": again, "rig": f, "sequence_bodies": seq, "rigs": len(fz_objects("rig")),
                    "uid_changed": bpy.data.objects[f"fz-tsv {REC}"].get("fz_uid") != uid,
                    "names_within_63": max(len(n) for n in bpy.data.objects.keys()) <= 63,
                    "leftover": [n for n in bpy.data.objects.keys() if n.startswith("~fz")]}

        @step("fit_body")
        def _():
            settings(frames="0", results=str(work / "results"))
            scene.frame_set(1)
            first = call(bpy.ops.fz.fit_body)
            scene.frame_set(2)
            second = call(bpy.ops.fz.fit_body)
            body = bpy.context.view_layer.objects.active
            ply = writer.fit_paths(work / "results" / "fz-tsv", REC, FR[1])["mesh"]
            verts, _ = writer.read_fit_mesh(ply)
            scene.frame_set(2)
            per = {}
            for o in fz_objects("body"):
                key = (o.get("fz_method"), o.get("fz_recording"), o.get("fz_role"))
                per[" ".join(map(str, key))] = per.get(" ".join(map(str, key)), 0) + 1
            settings()
            return {"first": first, "second": second, "name": body.name, "per_role": per,
                    "rigs": len(fz_objects("rig")), "ply_error": float(np.abs(world_vertices(body) - verts).max()),
                    "rig": rig_facts(body)}

        @step("regions")
        def _():
            settings()
            scene.frame_set(1)
            body = bpy.data.objects[f"fz-tsv {REC}"]
            rb.select_only(bpy.context, [body], active=body)
            scene.fz_fit.region_points = 1000  # the fast fixture's free zone is small (24^3 grid)
            res = call(bpy.ops.fz.compute_regions)
            objs = [o for o in scene.objects if o.get("fz_kind") in ("free_zone", "shadow_volume")]
            scene.fz_fit.region_point_size = 0.01
            radius = []
            for o in objs:
                mod = o.modifiers["FZ points"]
                ident = next(i.identifier for i in mod.node_group.interface.items_tree
                             if getattr(i, "in_out", None) == "INPUT" and i.name == "Radius")
                radius.append(round(float(mod[ident]), 6))
            return {"call": res, "names": sorted(o.name for o in objs), "name_lengths": [len(o.name) for o in objs],
                    "collections": sorted({c.name for o in objs for c in o.users_collection}),
                    "computed": sorted(int(o["fz_points"]) for o in objs),
                    "shown_points": sorted(len(o.data.vertices) for o in objs), "limit": scene.fz_fit.region_points,
                    "shown": [[shown_at(o, f) for f in (1, 2)] for o in objs], "radius": radius}

        @step("export")
        def _():
            folder = work / "export"
            bodies = [bpy.data.objects[f"fz-tsv {REC}"], bpy.data.objects[f"fz-tsv {REC} frame 2"]]
            calls, files, roundtrip = [], {}, {}
            for body in bodies:
                rb.select_only(bpy.context, [body], active=body)
                calls.append(call(bpy.ops.fz.export_result, directory=str(folder), use_gltf=True))
            for body in bodies:
                stem = body.name.replace(" ", "_")
                sub = folder / stem
                files[body.name] = sorted(str(p.relative_to(folder)) for p in sub.rglob("*") if p.is_file())
                errs = {}
                for kind, ext in (("fbx", ".fbx"), ("gltf", ".glb"), ("abc", ".abc")):
                    path = sub / f"{stem}{ext}"
                    before = set(bpy.data.objects)
                    before_actions = set(bpy.data.actions)
                    if kind == "fbx":
                        r = call(bpy.ops.import_scene.fbx, filepath=str(path))
                    elif kind == "gltf":
                        r = call(bpy.ops.import_scene.gltf, filepath=str(path))
                    else:
                        r = call(bpy.ops.wm.alembic_import, filepath=str(path), as_background_job=False)
                    new = [o for o in bpy.data.objects if o not in before]
                    meshes = [o for o in new if o.type == "MESH" and len(o.data.vertices) == len(body.data.vertices)]
                    arms = [o for o in new if o.type == "ARMATURE"]
                    keys = sorted({round(k.co[0], 3) for a in bpy.data.actions if a not in before_actions
                                   for fc in a.fcurves for k in fc.keyframe_points})
                    e = []
                    for fnum in body["fz_frame_numbers"]:
                        scene.frame_set(int(fnum))
                        e.append(float(np.abs(world_vertices(meshes[0]) - world_vertices(body)).max())
                                 if meshes else None)
                    errs[kind] = {"call": r, "types": sorted(o.type for o in new), "errors": e,
                                  "key_range": [keys[0], keys[-1]] if keys else None,
                                  "bones": len(arms[0].data.bones) if arms else 0,
                                  "actions": len([a for a in bpy.data.actions if a not in before_actions])}
                    new_actions = [a for a in bpy.data.actions if a not in before_actions]
                    bpy.data.batch_remove(new + [o.data for o in new if o.data is not None] + new_actions)
                roundtrip[body.name] = errs
            # the same body again: its own files replaced; a re-fit of it (new build): asks first
            seq = bodies[0]
            rb.select_only(bpy.context, [seq], active=seq)
            same = call(bpy.ops.fz.export_result, directory=str(folder))
            seq["fz_uid"] = "another build"
            refit = call(bpy.ops.fz.export_result, directory=str(folder))
            forced = call(bpy.ops.fz.export_result, directory=str(folder), overwrite=True)
            modes = sorted({oct(p.stat().st_mode & 0o777) for p in folder.rglob("*") if p.is_file()})
            return {"calls": calls, "files": files, "roundtrip": roundtrip, "same_again": same, "refit": refit,
                    "forced": forced, "frames": {b.name: list(b["fz_frame_numbers"]) for b in bodies},
                    "file_modes": modes, "bones": len(seq.parent.data.bones)}
    except Exception:
        facts["errors"]["child"] = traceback.format_exc()
    finally:
        H.disable_extension(addon_utils, facts)
        import threading

        facts["threads_left"] = sorted(t.name for t in threading.enumerate() if t is not threading.main_thread())
        save()
        sys.stdout.flush()
        sys.stderr.flush()
        # after a glTF export of a fitted body the bpy module's Python exit can hang (minutes,
        # after the leak report): the facts are written, so leave at once
        os._exit(0)


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--child":
        _child(Path(sys.argv[2]), Path(sys.argv[3]), Path(sys.argv[4]))
    else:
        print("usage: blender_animator.py --child FIXTURE.json WORK OUT.json", file=sys.stderr)
        sys.exit(2)
