"""The 3D scene (mmr_trace/scene.py, `mmr-trace scene`): link frames from the URDF, primitives, the box."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from mmr_model import forward_kinematics
from mmr_model.kinematics import Kinematics
from mmr_trace import open_trace
from mmr_trace.cli import EXIT_OK, main
from mmr_trace.scene import BOX_SIDE_M, ENTITIES_TOPIC, SCENE_TF_TOPIC, BoxSpec, Scene, box_from_scenario

PHI = (math.pi / 2, -0.222635, 1.63105, 0.162383, 0.0)


def _matrix(tf) -> np.ndarray:
    t, r = tf["translation"], tf["rotation"]
    x, y, z, w = r["x"], r["y"], r["z"], r["w"]
    M = np.eye(4)
    M[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    M[:3, 3] = [t["x"], t["y"], t["z"]]
    return M


def _world(transforms, frame: str) -> np.ndarray:
    """Compose the tree from `world` down to `frame` (each child has exactly one parent)."""
    parent = {}
    for tf in transforms:
        assert tf["child_frame_id"] not in parent, f"{tf['child_frame_id']} has two parents"
        parent[tf["child_frame_id"]] = tf
    M = np.eye(4)
    while frame != "world":
        tf = parent[frame]
        M = _matrix(tf) @ M
        frame = tf["parent_frame_id"]
    return M


def test_link_frames_compose_to_eqs_16_17(youbot_desc):
    scene = Scene({"A": youbot_desc, "B": youbot_desc})
    kin = Kinematics.from_description(youbot_desc)
    qa = np.array([4.0, 2.0 - youbot_desc.base.L_x, math.pi / 2, *PHI])
    qb = np.array([5.0, 1.0, -0.4, 0.3, 0.5, -0.2, 0.9, 1.1])
    tf = scene.transforms(7_000, {"A": (qa, None, 0), "B": (qb, None, 0)})["transforms"]
    for rid, q in (("A", qa), ("B", qb)):
        M = _world(tf, f"{rid}/ee_link")
        pos, rot = forward_kinematics(kin, q)
        np.testing.assert_allclose(M[:3, 3], pos, atol=1e-8)
        np.testing.assert_allclose(M[:3, :3], rot, atol=1e-8)
        base = _world(tf, f"{rid}/base")  # the trace's /tf frame: (x, y, 0), yaw theta
        np.testing.assert_allclose(base[:3, 3], [q[0], q[1], 0.0], atol=1e-9)
        assert math.isclose(math.atan2(base[1, 0], base[0, 0]), q[2], abs_tol=1e-8)
    np.testing.assert_allclose(_world(tf, "A/ee_link")[:3, 3], [4.35, 2.0, 0.46], atol=1e-6)
    assert all(t["timestamp"] == {"sec": 0, "nsec": 7000} for t in tf)


def test_entities_are_the_urdf_visuals_locked_to_link_frames(youbot_desc):
    scene = Scene({"A": youbot_desc})
    q = np.zeros(8)
    frames = {t["child_frame_id"] for t in scene.transforms(0, {"A": (q, None, 0)})["transforms"]}
    ents = scene.entities(0)["entities"]
    assert {e["frame_id"] for e in ents} <= frames
    assert all(e["frame_locked"] and e["lifetime"] == {"sec": 0, "nsec": 0} for e in ents)
    base = next(e for e in ents if e["frame_id"] == "A/base")
    assert len(base["cubes"]) == 1 and len(base["cylinders"]) == 4  # the base box and four wheels
    assert base["cylinders"][0]["size"]["x"] == pytest.approx(2 * youbot_desc.base.R)
    assert {f"A/link_{i}" for i in range(1, 6)} <= {e["frame_id"] for e in ents}


def test_the_box_rests_until_the_hold_stage_then_rides_between_the_grippers(youbot_desc, box_plan):
    box = box_from_scenario(box_plan.scenario)
    assert box == BoxSpec((4.5, 2.0, 0.46), BOX_SIDE_M, "A", "B")
    scene = Scene({"A": youbot_desc, "B": youbot_desc}, box)
    q = np.zeros(8)
    ea, eb = (4.402, 2.0, 0.46), (4.598, 2.0, 0.46)
    for stage, want in ((0, (4.5, 2.0, 0.46)), (1, (4.5, 2.0, 0.46))):
        assert scene.box_pose({"A": (q, (1.0, 1.0, 1.0), stage), "B": (q, eb, stage)}) == (want, 0.0)
    c, yaw = scene.box_pose({"A": (q, ea, 2), "B": (q, eb, 2)})
    np.testing.assert_allclose(c, (4.5, 2.0, 0.46), atol=1e-12)
    assert yaw == pytest.approx(0.0)
    c, yaw = scene.box_pose({"A": (q, (3.0, 1.0, 0.5), 3), "B": (q, (3.0, 1.2, 0.5), 3)})
    np.testing.assert_allclose(c, (3.0, 1.1, 0.5), atol=1e-12)
    assert yaw == pytest.approx(math.pi / 2)
    ents = scene.entities(0)["entities"]
    (cube,) = next(e for e in ents if e["frame_id"] == "box")["cubes"]
    assert cube["size"] == {"x": 0.2, "y": 0.2, "z": 0.2}


def test_mmr_trace_scene_writes_every_tick_of_the_box_run(box_trace, tmp_path, youbot_desc):
    out = tmp_path / "scene.mcap"
    assert main(["scene", str(box_trace.path), "-o", str(out)]) == EXIT_OK
    trace = open_trace(box_trace.path)
    controls = {rid: [json.loads(m.data) for m in trace.messages([f"/robots/{rid}/control"])] for rid in "AB"}
    n = len(controls["A"])
    assert n == len(controls["B"]) > 100
    with open(out, "rb") as f:
        msgs = [(c.topic, m.log_time, json.loads(m.data)) for _, c, m in make_reader(f).iter_messages()]
    ents = [d for t, _, d in msgs if t == ENTITIES_TOPIC]
    tfs = [d for t, _, d in msgs if t == SCENE_TF_TOPIC]
    assert len(ents) == 1 and len(tfs) == n
    assert any(e["frame_id"] == "box" for e in ents[0]["entities"])
    kin = Kinematics.from_description(youbot_desc)
    for k in (0, n // 2, n - 1):
        for rid in "AB":
            row = controls[rid][k]
            M = _world(tfs[k]["transforms"], f"{rid}/ee_link")
            np.testing.assert_allclose(M[:3, 3], row["ee"], atol=1e-7)  # the trace's ee (eq. 17)
            np.testing.assert_allclose(M[:3, 3], forward_kinematics(kin, np.array(row["q"]))[0], atol=1e-8)
        box = _world(tfs[k]["transforms"], "box")  # 2 s of the run: still approaching, the box rests
        np.testing.assert_allclose(box[:3, 3], (4.5, 2.0, 0.46), atol=1e-12)


def test_quaternion_of_equals_pinocchios_on_every_branch_of_shepperds_method():
    """The one quaternion of the trace's /tf and the scene's /scene/tf, against Pinocchio's (up to
    sign, q and -q being one rotation), on random rotations and on the half turns that take each of
    Shepperd's branches (trace <= 0, then the largest diagonal term x, y or z)."""
    import pinocchio as pin

    from mmr_trace.scene import quaternion_of

    rng = np.random.default_rng(5)
    mats = [pin.exp3(rng.normal(size=3) * rng.uniform(0, math.pi)) for _ in range(200)]
    mats += [pin.exp3(np.array(axis, float) * 0.999 * math.pi) for axis in np.eye(3)]
    mats += [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    for R in mats:
        got = quaternion_of(R)
        ours = np.array([got[k] for k in "xyzw"])
        ref = pin.Quaternion(np.asarray(R)).coeffs()  # x, y, z, w
        assert min(np.abs(ours - ref).max(), np.abs(ours + ref).max()) < 1e-8
        assert quaternion_of(np.asarray(R).tolist()) == got
