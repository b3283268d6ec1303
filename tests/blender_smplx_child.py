"""Fit Body in Blender with the SMPL-X preference, headless: one child process (the bpy module,
the extension registered from its source folder, as in ``blender_harness``) sets the
preferences to SMPL-X with the tests' synthetic model file, imports the scene, fits one frame
with Fit Body, exports the body, and reports what it saw (a JSON file); ``test_blender_smplx.py``
asserts on that.
"""
from __future__ import annotations

import json
import os
import sys
import time
import traceback
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import blender_harness as H  # noqa: E402


def _child(fixture_path: Path, work: Path, out: Path) -> None:  # noqa: C901 - one linear script
    os.environ["BLENDER_USER_RESOURCES"] = str(work / "blender_user")
    os.environ.setdefault("FZ_CACHE_DIR", str(Path.home() / ".cache" / "fz_fit"))
    fixture = json.loads(fixture_path.read_text())
    data_root, REC, FR, model_file = Path(fixture["root"]), fixture["recording"], fixture["frames"], fixture["model"]
    facts: dict = {"errors": {}, "timings": {}}
    save, step = H.fact_recorder(facts, out, time.monotonic())

    import bpy  # noqa: I001 - bpy first: addon_utils comes with it
    import addon_utils
    from importlib import import_module

    H.register_from_source(bpy, work)
    scene = bpy.context.scene
    call = H.call_operator
    try:
        addon_utils.enable(H.MODULE, default_set=True)
        rb = import_module(f"{H.MODULE}.fz_blender_addon.rig_builder")
        body_mod = import_module(f"{H.MODULE}.core.body")
        rig_mod = import_module(f"{H.MODULE}.core.body.rig")
        writer = import_module(f"{H.MODULE}.core.data.writer")
        prefs = bpy.context.preferences.addons[H.MODULE].preferences
        prefs.body_model = "smplx"
        prefs.smplx_model_dir = str(Path(model_file).parent)  # the folder: SMPLX_NEUTRAL.npz inside
        p = scene.fz_fit
        p.data_root, p.recording, p.frames, p.method = str(data_root), REC, "0", "fz-tsv"
        p.overrides = "; ".join(H.FAST_OVERRIDES)
        p.results_root = str(work / "results")

        @step("fit_body")
        def _():
            imported = call(bpy.ops.fz.import_scene)
            scene.frame_set(1)
            res = call(bpy.ops.fz.fit_body)
            body = bpy.context.view_layer.objects.active
            rig = body.parent
            bones = rig.data.bones
            rest = np.zeros(len(body.data.vertices) * 3)
            body.data.vertices.foreach_get("co", rest)
            rest = rest.reshape(-1, 3)
            # the engine's rig of this fit, upright: its rest mesh (shape baked in) is the body's
            import torch

            params = rb.body_params(body)
            model = body_mod.load_body_model("smplx", model_path=prefs.smplx_model_dir)
            world = rig_mod.build_rig(model, [{k: torch.as_tensor(v[0:1]) for k, v in params.items()}])
            up = rig_mod.upright(world)
            m = np.array(body.matrix_world)
            ev = H.evaluated_vertices(bpy, body) @ m[:3, :3].T + m[:3, 3]
            ply = writer.fit_paths(work / "results" / "fz-tsv", REC, FR[0])["mesh"]
            verts, _ = writer.read_fit_mesh(ply)
            pkl = writer.read_fit(writer.fit_paths(work / "results" / "fz-tsv", REC, FR[0])["pkl"].parent)
            root = next(b for b in bones if b.parent is None)
            return {"import": imported, "call": res, "name": body.name, "model": body.get("fz_body_model"),
                    "vertices": len(body.data.vertices), "bone_names": [b.name for b in bones],
                    "root": root.name, "root_head": list(root.head_local),
                    "parents": {b.name: (b.parent.name if b.parent else None) for b in bones},
                    "rest_height": float(rest[:, 2].max() - rest[:, 2].min()), "rest_feet_z": float(rest[:, 2].min()),
                    "rest_front_y": float(rest[:, 1].min()), "rest_back_y": float(rest[:, 1].max()),
                    "rest_mesh_error": float(np.abs(rest - up.rest_vertices).max()),
                    "betas": [float(x) for x in np.asarray(params["betas"]).reshape(-1)],
                    "skin_error": float(np.abs(ev - world.skin(0) - np.asarray(rig["fz_offset"])).max()),
                    "ply_error": float(np.abs(ev - verts).max()),
                    "pkl_keys": sorted(k for k in pkl if k != "model_params"), "pkl_model": str(pkl["body_model"])}

        @step("export")
        def _():
            body = bpy.context.view_layer.objects.active
            folder = work / "export"
            rb.select_only(bpy.context, [body], active=body)
            res = call(bpy.ops.fz.export_result, directory=str(folder))
            files = sorted(str(q.relative_to(folder)) for q in folder.rglob("*") if q.is_file())
            before = set(bpy.data.objects)
            fbx = next((folder / f for f in files if f.endswith(".fbx")), None)
            imported = call(bpy.ops.import_scene.fbx, filepath=str(fbx)) if fbx else None
            arms = [o for o in bpy.data.objects if o not in before and o.type == "ARMATURE"]
            npz = next((folder / f for f in files if f.endswith(".npz")), None)
            keys = sorted(np.load(npz).files) if npz else []
            return {"call": res, "files": files, "fbx_import": imported,
                    "fbx_bones": sorted(b.name for b in arms[0].data.bones) if arms else [], "npz_keys": keys}

        @step("external")
        def _():
            # the same Fit Body through the preferences' external engine (this interpreter as
            # the engine: ``fz fit --body-model smplx --model-path ...`` in a child process)
            batch = import_module(f"{H.MODULE}.core.fit.batch")
            in_process, real = [], batch.fit_recording
            batch.fit_recording = lambda *a, **k: (in_process.append(1), real(*a, **k))[1]
            prefs.external_python = sys.executable
            p.results_root = str(work / "results_external")
            try:
                res = call(bpy.ops.fz.fit_body)
            finally:
                batch.fit_recording = real
                prefs.external_python = ""
            body = bpy.context.view_layer.objects.active
            run = json.loads((work / "results_external" / "fz-tsv" / "run.json").read_text())
            pkl = writer.read_fit(writer.fit_paths(work / "results_external" / "fz-tsv", REC, FR[0])["pkl"].parent)
            return {"call": res, "in_process_calls": len(in_process), "model": body.get("fz_body_model"),
                    "bone_names": [b.name for b in body.parent.data.bones], "run_body_model": run["body_model"],
                    "pkl_model": str(pkl["body_model"]), "hand_shape": list(np.shape(pkl["left_hand_pose"]))}
    except Exception:
        facts["errors"]["child"] = traceback.format_exc()
    finally:
        H.disable_extension(addon_utils, facts)
        save()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)  # the facts are written; the bpy module's exit can hang after an export


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--child":
        _child(Path(sys.argv[2]), Path(sys.argv[3]), Path(sys.argv[4]))
    else:
        print("usage: blender_smplx_child.py --child FIXTURE.json WORK OUT.json", file=sys.stderr)
        sys.exit(2)
