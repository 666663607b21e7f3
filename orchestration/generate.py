"""``ugg-pipeline generate``: a UGG generator's samples written for a person to inspect.

Three modes (paper §3.3): ``grasp`` (object given → hand + contact anchors),
``object`` (hand given → object points + anchors) and ``joint`` (nothing given
→ all three). Grasps are written as Parquet (``grasps.parquet``: the pose in
DESIGN §3's layout and the anchors, object frame, metres), point clouds as PLY
(``points/*.ply``; open them in MeshLab, Blender or CloudCompare). Every file is
written aside and renamed into place; the same generator, inputs and seed give
the same bytes.
"""

from __future__ import annotations

import dataclasses
import io
import json
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ugg.errors import BadInput

MODES = ("grasp", "object", "joint")


def _write(path: Path, data: bytes) -> None:
    from ugg.files import atomic_write_bytes

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)


def _ply(points: np.ndarray) -> bytes:
    """An ASCII PLY of a point cloud (N, 3): plain text, readable by every viewer, stable bytes."""
    header = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    body = "\n".join(f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(points, np.float64))
    return (header + body + "\n").encode()


def _grasp_table(rows: list[dict]) -> bytes:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ugg.conventions import N_CONTACTS

    width = len(rows[0]["hand_pose"]) if rows else 31  # the rows' hand's pose width (an empty table: the ShadowHand's)
    table = pa.table({
        "sample": pa.array([r["sample"] for r in rows], pa.int32()),
        "object_id": pa.array([r.get("object_id") for r in rows], pa.string()),
        "scale": pa.array([r.get("scale") for r in rows], pa.float64()),
        "hand_pose": pa.array([np.asarray(r["hand_pose"], np.float32) for r in rows], pa.list_(pa.float32(), width)),
        "contact_anchors": pa.array([np.asarray(r["anchors"], np.float32).reshape(-1) for r in rows],
                                    pa.list_(pa.float32(), 3 * N_CONTACTS)),
        "points_file": pa.array([r.get("points_file") for r in rows], pa.string()),
    })
    buffer = io.BytesIO()
    pq.write_table(table, buffer)
    return buffer.getvalue()


def _object_clouds(root: str | None, objects: str | None, scales: Sequence[float]) -> list[tuple[str, float, np.ndarray, tuple, np.ndarray]]:
    """(object id, scale, points (N, 3), mesh (vertices, faces) at that scale, normals (N, 3)) to condition grasp mode
    on: ROOT's catalogue (restricted to ``objects``' meshes when given), else ``objects``' meshes
    prepared here at ``scales``."""
    from ugg.objects.mesh import point_seed, prepare_mesh, sample_surface_points
    from ugg.objects.sources import resolve_objects

    prepared = [prepare_mesh(source) for source in resolve_objects(objects)] if objects else []
    if root is not None:
        import pyarrow.compute as pc

        from ugg.conventions import scale_key
        from workers.catalogue import load_surface, object_refs
        from workers.dataset import Dataset

        wanted = sorted({mesh.object_id for mesh in prepared})
        dataset = Dataset.open(root)
        refs = object_refs(dataset.catalogue(None, pc.field("object_id").isin(wanted) if wanted else None))
        keys = {scale_key(s) for s in scales} if scales else None
        clouds = []
        for ref in refs:
            if keys is None or ref.key[1] in keys:
                clouds.append((ref.object_id, float(ref.scale), np.asarray(ref.points), load_surface(dataset.root.uri, ref),
                               np.asarray(ref.normals)))
        if not clouds:
            raise BadInput(f"{root}: the catalogue has no objects{' of ' + objects if objects else ''} at these scales")
        return sorted(clouds, key=lambda item: (item[0], item[1]))
    if not prepared:
        raise BadInput("grasp mode needs objects: give --objects SOURCE or --root ROOT")
    clouds = []
    for mesh in prepared:
        for scale in scales:
            points, normals = sample_surface_points(mesh.vertices, mesh.faces, scale, seed=point_seed(mesh.object_id, scale))
            clouds.append((mesh.object_id, float(scale), points, (mesh.vertices * scale, mesh.faces), normals))
    return clouds


def _successful_hands(root: str, count: int, seed: int) -> np.ndarray:
    """``count`` hand poses drawn (seeded) from ROOT's successful, error-free rows."""
    import pyarrow.compute as pc

    from workers.dataset import Dataset

    table = Dataset.open(root).grasps(None, ["grasp_id", "hand_pose"], (pc.field("status") == "ok") & pc.field("success"))
    if table.num_rows == 0:
        raise BadInput(f"{root} has no successful rows to take hands from")
    table = table.sort_by("grasp_id")
    chosen = np.random.default_rng(seed).choice(table.num_rows, size=min(count, table.num_rows), replace=False)
    poses = table.column("hand_pose").combine_chunks().flatten().to_numpy(zero_copy_only=False).reshape(-1, table.schema.field("hand_pose").type.list_size)
    return poses[np.sort(chosen)].astype(np.float32)


def generate(mode: str, spec: str, out: str | Path, *, root: str | None = None, objects: str | None = None,
             scales: Sequence[float] = (0.1,), count: int = 16, seed: int = 0,
             log: Callable[[str], None] = print, hand: str = "shadow") -> dict:
    """Sample ``count`` results per object (grasp mode) or in all (object, joint modes) into ``out``;
    returns a summary (also written as ``out/generate.json``)."""
    import torch

    from ugg.gen.generator import UGGGenerator
    from ugg.generators import make_generator

    if mode not in MODES:
        raise BadInput(f"--mode must be one of {', '.join(MODES)}, got {mode!r}")
    if count < 1:
        raise BadInput(f"--count must be at least 1, got {count}")
    generator = make_generator(spec, hand)
    if not isinstance(generator, UGGGenerator):
        raise BadInput(f"generate needs a UGG generator (ugg[:DIR]), not {spec!r}")
    out = Path(out)
    rows: list[dict] = []
    torch_generator = torch.Generator().manual_seed(seed)
    if mode == "grasp":
        clouds = _object_clouds(root, objects, scales)
        for oid, scale, points, mesh, normals in clouds:
            poses, anchors = generator.grasps(torch.tensor(np.asarray(points), dtype=torch.float32), torch_generator,
                                              count, mesh=mesh, normals=torch.tensor(np.asarray(normals), dtype=torch.float32))
            name = f"points/object-{oid}@{scale:g}.ply"
            _write(out / name, _ply(points))
            rows += [{"sample": i, "object_id": oid, "scale": scale, "hand_pose": p, "anchors": a, "points_file": name}
                     for i, (p, a) in enumerate(zip(poses.numpy(), anchors.numpy()))]
        log(f"grasp mode: {count} grasps for each of {len(clouds)} (object, scale)")
    elif mode == "object":
        if root is not None:
            hands = torch.as_tensor(_successful_hands(root, count, seed))
            origin = f"successful rows of {root}"
        else:
            _, joint_hands, _ = generator.joint(count, torch_generator)
            hands, origin = joint_hands, "joint-mode samples"
        points, anchors = generator.objects(hands, torch_generator)
        for i, (cloud, pose, anchor) in enumerate(zip(points.numpy(), hands.numpy(), anchors.numpy())):
            name = f"points/sample-{i:04d}.ply"
            _write(out / name, _ply(cloud))
            rows.append({"sample": i, "hand_pose": pose, "anchors": anchor, "points_file": name})
        log(f"object mode: {len(rows)} objects for hands from {origin}")
    else:
        points, poses, anchors = generator.joint(count, torch_generator)
        for i, (cloud, pose, anchor) in enumerate(zip(points.numpy(), poses.numpy(), anchors.numpy())):
            name = f"points/sample-{i:04d}.ply"
            _write(out / name, _ply(cloud))
            rows.append({"sample": i, "hand_pose": pose, "anchors": anchor, "points_file": name})
        log(f"joint mode: {len(rows)} (object, hand, anchors) samples")
    _write(out / "grasps.parquet", _grasp_table(rows))
    summary = {"mode": mode, "generator": spec, "checkpoint_sha256": generator.params.checkpoint,
               "params": dataclasses.asdict(generator.params), "seed": seed, "count": count,
               "rows": len(rows), "root": root, "objects": objects}
    _write(out / "generate.json", (json.dumps(summary, indent=2, sort_keys=True) + "\n").encode())
    return summary
