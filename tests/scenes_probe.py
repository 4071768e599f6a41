"""Measurements of scenes for the scene-library tests, run in a child process that never imports
torch (it renders): `python -m tests.scenes_probe JSON_ARGS` prints one JSON object.

Modes:
- {"mode": "scenes", "scenes": [...], "frames": F, "views": V, "size": [W, H]}: per scene, plan
  every default sequence (F frames each), measure clearance along the paths (grid and exact mesh
  distance), and render V views: fraction of pixels that hit geometry and that lie in 0.8-4 m.
- {"mode": "mesh", "path": P, "options": {...}, "views": V, "size": [W, H]}: a mesh-file scene:
  rendered depth against trimesh ray casting, rendered colours, clearance along its paths.
- {"mode": "view", "scene": S, "eye": [x, y, z], "target": [x, y, z]}: the ideal depth of one view.
"""

from __future__ import annotations

import json
import sys

import numpy as np


def _K(w, h):
    f = 585.0 * w / 640.0
    return np.array([[f, 0, w / 2.0], [0, f, h / 2.0], [0, 0, 1.0]])


def _path_stats(built, trajs):
    """Clearance (grid) at every pose and half-way between poses; exact distance to the mesh
    surface at every 5th pose; whether every pose lies inside the room box."""
    import trimesh

    P = np.concatenate([T[:, :3, 3] for T in trajs])
    mids = np.concatenate([(T[1:, :3, 3] + T[:-1, :3, 3]) / 2 for T in trajs])
    grid = built.free.clearance_at(np.concatenate([P, mids]))
    sub = P[::5]
    _, dist, _ = trimesh.proximity.closest_point(built.collision, sub)
    spec = built.spec
    if spec.room:
        inside = bool(np.all((P > 0) & (P < np.asarray(spec.room.size))))
    else:
        inside = True
    ext = np.ptp(P, axis=0)
    from simloc.render.trajectory import motion_stats

    speeds = [motion_stats(T)["speed_median"] for T in trajs]
    return {"grid_clearance_min": float(grid.min()), "mesh_distance_min": float(dist.min()),
            "inside_room": inside, "extent": ext.tolist(), "speed_median": float(np.median(speeds)),
            "clearance_spec": float(spec.camera.clearance)}


def _coverage(trajs, test_ids, dist_m=0.5, angle_deg=30.0):
    """Fraction of test poses that have a training pose within dist_m whose optical axis is
    within angle_deg (test sequences must revisit the training space and views), and the
    median distance from a test position to the nearest training position (not copies)."""
    from scipy.spatial import cKDTree

    train = np.concatenate([T for k, T in enumerate(trajs, 1) if k not in test_ids])
    test = np.concatenate([T for k, T in enumerate(trajs, 1) if k in test_ids])
    tree = cKDTree(train[:, :3, 3])
    hits = tree.query_ball_point(test[:, :3, 3], dist_m)
    cos_min = np.cos(np.radians(angle_deg))
    ok = [bool(h) and np.max(train[h, :3, 2] @ z) >= cos_min for h, z in zip(hits, test[:, :3, 2])]
    nearest, _ = tree.query(test[:, :3, 3])
    return float(np.mean(ok)), float(np.median(nearest))


def probe_scenes(args):
    from simloc.render.preview import pick_views, plan_all
    from simloc.render.renderer import Renderer
    from simloc.scene.build import build_scene
    from simloc.scene.library import resolve_scene

    w, h = args.get("size", [160, 120])
    out = {}
    for name in args["scenes"]:
        spec = resolve_scene(name)
        built = build_scene(spec, texel_scale=0.3)
        trajs = plan_all(built, seed=0, frames_per_sequence=args.get("frames"))
        res = _path_stats(built, trajs)
        r = Renderer(built.geometry, w, h)
        hit, valid = [], []
        for s, i in pick_views(trajs, args.get("views", 6)):
            _, d, _ = r.render(trajs[s][i], _K(w, h))
            hit.append(float((d > 0).mean()))
            valid.append(float(((d >= 0.8) & (d <= 4.0)).mean()))
        r.close()
        from simloc.render.job import test_sequence_ids

        test_ids = spec.test_ids or test_sequence_ids(spec.sequences, spec.test_sequences)
        res["test_covered"], res["test_nearest_median"] = _coverage(trajs, test_ids)
        res.update(hit=hit, valid=valid, sequences=len(trajs), test_ids=spec.test_ids,
                   split=[spec.sequences, spec.test_sequences, spec.frames_per_sequence])
        out[name] = res
    return out


def probe_mesh(args):
    import trimesh

    from simloc.render.preview import pick_views, plan_all
    from simloc.render.renderer import Renderer
    from simloc.scene.build import build_scene
    from simloc.scene.library import resolve_scene

    w, h = args.get("size", [160, 120])
    spec = resolve_scene(args["path"], **args.get("options", {}))
    built = build_scene(spec)
    trajs = plan_all(built, seed=0, frames_per_sequence=args.get("frames", 60))
    res = _path_stats(built, trajs)
    res["bounds"] = built.bounds.tolist()
    res["sequences"] = len(trajs)
    K = _K(w, h)
    r = Renderer(built.geometry, w, h)
    rng = np.random.default_rng(0)
    depth_err, colors, hit, valid = [], [], [], []
    for s, i in pick_views(trajs, args.get("views", 3)):
        T = trajs[s][i]
        rgb, d, _ = r.render(T, K)
        hit.append(float((d > 0).mean()))
        valid.append(float(((d >= 0.8) & (d <= 4.0)).mean()))
        px = rgb[d > 0].reshape(-1, 3).astype(float)
        if len(px) == 0:
            px = np.zeros((1, 3))
        red = (px[:, 0] > 1.5 * px[:, 1]) & (px[:, 0] > 1.5 * px[:, 2])
        blue = (px[:, 2] > 1.5 * px[:, 0]) & (px[:, 2] > 1.5 * px[:, 1])
        colors.append({"mean": px.mean(axis=0).tolist(), "red": float(red.mean()), "blue": float(blue.mean())})
        # ray cast the same mesh at sampled pixels: depth along the optical axis must agree
        uu = rng.integers(0, w, 300)
        vv = rng.integers(0, h, 300)
        rays = np.stack([(uu + 0.5 - K[0, 2]) / K[0, 0], (vv + 0.5 - K[1, 2]) / K[1, 1], np.ones(300)], 1)
        dirs = rays @ T[:3, :3].T
        origins = np.repeat(T[None, :3, 3], 300, axis=0)
        loc, idx_ray, _ = built.collision.ray.intersects_location(origins, dirs, multiple_hits=False)
        z_ray = np.zeros(300)
        z_ray[idx_ray] = (loc - T[:3, 3]) @ T[:3, 2]
        z_gl = d[vv, uu]
        both = (z_ray > 0) & (z_gl > 0)
        # pixels near silhouettes may differ by one pixel's sampling; compare where both hit
        depth_err.append({"n_both": int(both.sum()), "n_ray_only": int(((z_ray > 0) & (z_gl == 0)).sum()),
                          "n_gl_only": int(((z_ray == 0) & (z_gl > 0)).sum()),
                          "median_abs": float(np.median(np.abs(z_ray[both] - z_gl[both]))) if both.any() else None})
    r.close()
    res.update(hit=hit, valid=valid, colors=colors, depth=depth_err)
    res["loaded_faces"] = int(sum(len(m.faces) for m in trimesh.load(args["path"], force="scene").dump()))
    return res


def probe_view(args):
    """Ideal depth (list of rows) of one view of a scene from `eye` towards `target`."""
    from simloc.geometry import look_at
    from simloc.render.renderer import Renderer
    from simloc.scene.build import build_scene
    from simloc.scene.library import resolve_scene

    w, h = args.get("size", [160, 120])
    built = build_scene(resolve_scene(args["scene"]), texel_scale=0.3)
    r = Renderer(built.geometry, w, h)
    _, d, _ = r.render(look_at(args["eye"], args["target"]), _K(w, h))
    r.close()
    return {"depth": d.round(4).tolist()}


def main(argv=None):
    args = json.loads((argv or sys.argv)[1])
    fn = {"scenes": probe_scenes, "mesh": probe_mesh, "view": probe_view}[args["mode"]]
    res = fn(args)
    if "torch" in sys.modules:  # this process renders: it must never hold torch (triton's LLVM vs Mesa's llvmpipe)
        raise RuntimeError("torch was imported in a rendering process")
    print(json.dumps(res))


if __name__ == "__main__":
    main()
