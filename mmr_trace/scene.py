"""A 3D scene of a run for Foxglove's 3D panel: every robot's links and the carried box, as JSON.

Two channels, both with Foxglove's own schema names (JSON encoding), so the 3D panel shows them
without plugins or a URDF layer:

- `/scene/tf` (foxglove.FrameTransforms), per tick: each robot's link frames as a tree, the way
  robot_state_publisher would publish them (world -> `A/base` -> `A/arm_base` -> `A/link_1` ...
  -> `A/ee_link`), computed by Pinocchio from the URDF of mmr_model/urdf.py at the tick's q, and,
  in the sync scenario, world -> `box`.
- `/scene/entities` (foxglove.SceneUpdate), once: the URDF's visuals (boxes and cylinders) as
  primitives locked to those frames (`frame_locked`, lifetime 0 = until replaced), and the box.

`A/base` is also in the trace's own `/tf` (world -> `A/base`, the same pose), so the scene and the
trace's frames (`A/ee`, `A/ee_desired`, ...) share one tree. The frame names are the prefixed URDF's
link names, so a URDF layer with `mmr-trace urdf --prefix A/` would sit on the same frames.

The box (Sec. 5.2: a 20 cm box the two robots carry): at rest where the master's reference puts it
(`box_master` reference: near face at object_face_x_m, centre at grip_y_m, height z_ef_m) until the
master's reference reaches its hold stage (stage index 2, after the grip), then carried: centred
between the two end effectors, turned with the line between them.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

import numpy as np

from mmr_model.description import RobotDescription
from mmr_model.urdf import BASE_LINK, urdf_xml

from . import schemas as S

__all__ = ["BOX_SIDE_M", "BoxSpec", "ENTITIES_TOPIC", "SCENE_TF_TOPIC", "Scene", "box_from_scenario", "quaternion_of"]

SCENE_TF_TOPIC = "/scene/tf"
ENTITIES_TOPIC = "/scene/entities"
BOX_SIDE_M = 0.2  # Sec. 5.2: "a 20 cm box"
BOX_FRAME = "box"
BOX_CARRIED_FROM_STAGE = 2  # box_master stages: approach, grip, hold, circle

_Q_ID = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_BOX_COLOUR = {"r": 0.2, "g": 0.5, "b": 0.95, "a": 0.9}

_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_PRIM = {"type": "array", "items": {"type": "object", "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR}}}

#: JSON Schema of the parts of foxglove.SceneUpdate this scene uses (cubes and cylinders).
SCENE_UPDATE: dict[str, Any] = {
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities displayed in a 3D scene",
    "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {
            "type": "array",
            "items": {
                "title": "foxglove.SceneEntity",
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": _TIME,
                    "frame_locked": {"type": "boolean"},
                    "metadata": {"type": "array"},
                    "cubes": _PRIM,
                    "cylinders": _PRIM,
                    "arrows": {"type": "array"},
                    "spheres": {"type": "array"},
                    "lines": {"type": "array"},
                    "triangles": {"type": "array"},
                    "texts": {"type": "array"},
                    "models": {"type": "array"},
                },
            },
        },
    },
}


@dataclass(frozen=True)
class BoxSpec:
    """The carried box: its rest pose, side, the two carriers and the master whose stage decides."""

    centre_m: tuple[float, float, float]
    side_m: float
    master: str
    partner: str


def box_from_scenario(scenario) -> BoxSpec | None:
    """The box of a scenario whose master has a `box_master` reference (sync_box), else None."""
    master = next((r for r in scenario.robots if getattr(r.reference, "kind", None) == "box_master"), None)
    if master is None:
        return None
    partner = next((r for r in scenario.robots if r.id != master.id), None)
    if partner is None:
        return None
    ref = master.reference
    return BoxSpec(
        (ref.object_face_x_m + BOX_SIDE_M / 2, ref.grip_y_m, ref.z_ef_m), BOX_SIDE_M, master.id, partner.id
    )


def _stamp(t_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def quaternion_of(R) -> dict[str, float]:
    """Unit quaternion of a rotation matrix (Shepperd's method: divide by the largest term), as the
    trace's and Foxglove's {x, y, z, w}. `R` is 3 x 3: an array or nested lists."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R.tolist() if hasattr(R, "tolist") else R
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    return {"x": round(x, 9), "y": round(y, 9), "z": round(z, 9), "w": round(w, 9)}


def _rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    """URDF's rpy: R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _vec(v) -> dict[str, float]:
    return {"x": round(float(v[0]), 9), "y": round(float(v[1]), 9), "z": round(float(v[2]), 9)}


def _transform(ts, parent: str, child: str, pos, rot: dict[str, float]) -> dict[str, Any]:
    return {"timestamp": ts, "parent_frame_id": parent, "child_frame_id": child, "translation": _vec(pos),
            "rotation": rot}


class _RobotScene:
    def __init__(self, robot_id: str, desc: RobotDescription):
        import pinocchio as pin

        self.id = robot_id
        self.prefix = f"{robot_id}/"
        text = urdf_xml(desc, prefix=self.prefix)
        self.model = pin.buildModelFromXML(text, pin.JointModelPlanar())
        self.data = self.model.createData()
        self._pin = pin
        self.n_m = desc.n_m
        root = ET.fromstring(text)
        self.base = self.prefix + BASE_LINK
        # (parent link, child link) per URDF joint, in file order (parents before children).
        self.edges = [(j.find("parent").get("link"), j.find("child").get("link")) for j in root.iter("joint")]
        self.frame_ids = {name: self.model.getFrameId(name) for edge in self.edges for name in edge}
        materials = {
            m.get("name"): [float(x) for x in m.find("color").get("rgba").split()]
            for m in root.findall("material")
        }
        self.visuals: dict[str, list[dict]] = {}
        for link in root.iter("link"):
            prims = []
            for vis in link.findall("visual"):
                o = vis.find("origin")
                xyz = [float(x) for x in o.get("xyz").split()]
                rpy = [float(x) for x in o.get("rpy").split()]
                rgba = materials.get(vis.find("material").get("name"), [0.6, 0.6, 0.6, 1.0])
                g = vis.find("geometry")[0]
                if g.tag == "box":
                    size = [float(x) for x in g.get("size").split()]
                    kind = "cubes"
                else:  # cylinder: Foxglove's has its axis along z, size = (diameter, diameter, length)
                    d = 2 * float(g.get("radius"))
                    size = [d, d, float(g.get("length"))]
                    kind = "cylinders"
                prims.append(
                    {
                        "kind": kind,
                        "pose": {"position": _vec(xyz), "orientation": quaternion_of(_rpy_matrix(*rpy))},
                        "size": _vec(size),
                        "color": dict(zip("rgba", rgba, strict=True)),
                    }
                )
            self.visuals[link.get("name")] = prims

    def transforms(self, ts, q) -> list[dict[str, Any]]:
        pin = self._pin
        qp = np.empty(self.model.nq)
        qp[0], qp[1], qp[2], qp[3] = q[0], q[1], math.cos(q[2]), math.sin(q[2])
        qp[4:] = q[3 : 3 + self.n_m]
        pin.framesForwardKinematics(self.model, self.data, qp)
        oM = self.data.oMf
        base_rot = quaternion_of(oM[self.frame_ids[self.base]].rotation)
        out = [_transform(ts, "world", self.base, (q[0], q[1], 0.0), base_rot)]
        for parent, child in self.edges:
            rel = oM[self.frame_ids[parent]].actInv(oM[self.frame_ids[child]])
            out.append(_transform(ts, parent, child, rel.translation, quaternion_of(rel.rotation)))
        return out

    def entities(self, ts) -> list[dict[str, Any]]:
        out = []
        for link, prims in self.visuals.items():
            if not prims:
                continue
            e = _entity(ts, link, link)
            for p in prims:
                e[p["kind"]].append({k: p[k] for k in ("pose", "size", "color")})
            out.append(e)
        return out


def _entity(ts, frame_id: str, entity_id: str) -> dict[str, Any]:
    return {
        "timestamp": ts,
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    }


class Scene:
    """The scene of one group of robots: `entities(t)` once, then `transforms(t, rows)` per tick.

    `rows` maps robot id -> (q, ee, stage) of one tick: q = (x, y, theta, phi_1..) in {0}, ee =
    ^0P_e (eq. 17), stage = the reference stage index (the control channel's fields of these names).
    """

    def __init__(self, robots: dict[str, RobotDescription], box: BoxSpec | None = None):
        self.robots = {rid: _RobotScene(rid, d) for rid, d in robots.items()}
        self.box = box if box is not None and {box.master, box.partner} <= set(robots) else None

    def entities(self, t_ns: int) -> dict[str, Any]:
        ts = _stamp(t_ns)
        ents = [e for r in self.robots.values() for e in r.entities(ts)]
        if self.box is not None:
            e = _entity(ts, BOX_FRAME, BOX_FRAME)
            s = self.box.side_m
            e["cubes"].append({"pose": {"position": _vec((0, 0, 0)), "orientation": _Q_ID}, "size": _vec((s, s, s)),
                               "color": _BOX_COLOUR})
            ents.append(e)
        return {"deletions": [], "entities": ents}

    def box_pose(self, rows: dict[str, tuple]) -> tuple[tuple[float, float, float], float]:
        """Centre and yaw of the box: at rest until the master's hold stage, then between the grippers."""
        b = self.box
        assert b is not None
        _, ee_m, stage = rows[b.master]
        _, ee_p, _ = rows[b.partner]
        if stage is None or stage < BOX_CARRIED_FROM_STAGE or ee_m is None or ee_p is None or None in (*ee_m, *ee_p):
            return b.centre_m, 0.0
        c = tuple((float(a) + float(p)) / 2 for a, p in zip(ee_m, ee_p, strict=True))
        return c, math.atan2(float(ee_p[1]) - float(ee_m[1]), float(ee_p[0]) - float(ee_m[0]))

    def transforms(self, t_ns: int, rows: dict[str, tuple]) -> dict[str, Any]:
        ts = _stamp(t_ns)
        out: list[dict[str, Any]] = []
        for rid, r in self.robots.items():
            row = rows.get(rid)
            if row is None or row[0] is None or any(v is None for v in row[0]):
                continue  # a row the loop never wrote (NaN in the trace)
            out += r.transforms(ts, row[0])
        if self.box is not None and self.box.master in rows and self.box.partner in rows:
            c, yaw = self.box_pose(rows)
            rot = {"x": 0.0, "y": 0.0, "z": round(math.sin(yaw / 2), 9), "w": round(math.cos(yaw / 2), 9)}
            out.append(_transform(ts, "world", BOX_FRAME, c, rot))
        return {"transforms": out}


#: topic -> schema of the scene's channels.
SCHEMAS = {SCENE_TF_TOPIC: S.FRAME_TRANSFORMS, ENTITIES_TOPIC: SCENE_UPDATE}


def trace_descriptions(trace) -> tuple[dict[str, RobotDescription], list[str]]:
    """Each robot's description for the scene: the bundled youBot (the only one a trace can name by
    hash without carrying it); a robot whose model hash differs is drawn with it anyway, and said so."""
    from mmr_model import load_description

    youbot = load_description()
    run = trace.run or {}
    notes = []
    out = {}
    for r in run.get("robots", []) if isinstance(run.get("robots"), list) else []:
        out[r["id"]] = youbot
        h = r.get("model_hash")
        if h and h != youbot.content_hash():
            notes.append(f"robot {r['id']}: model {h} is not the bundled youBot's; drawn as the youBot")
    return out, notes


def box_of_trace(trace) -> BoxSpec | None:
    """The box of the run's scenario, read from the scenario file the trace names (if it is here)."""
    from pathlib import Path

    run = trace.run or {}
    if run.get("kind") != "sync":
        return None
    path = run.get("scenario_path") or ""
    if not path or not Path(path).is_file():
        return None
    from mmr_server.scenario import load_scenario

    try:
        return box_from_scenario(load_scenario(path))
    except Exception:  # noqa: BLE001 - a scenario that no longer loads: no box, not no scene
        return None


def write_scene(trace, path, *, box: BoxSpec | None = None) -> dict[str, Any]:
    """`mmr-trace scene`: the trace's 3D scene (/scene/tf per tick, /scene/entities) as an MCAP file.

    Open it in Foxglove together with the trace (select both files): it carries only the scene.
    Returns counts and notes for the command line.
    """
    import json

    from mcap.writer import CompressionType, Writer

    from .writer import encode_json

    robots, notes = trace_descriptions(trace)
    if box is None:
        box = box_of_trace(trace)
        if box is None and (trace.run or {}).get("kind") == "sync":
            notes.append("no box: the run's scenario file is not here to say where it stands")
    scene = Scene(robots, box)
    topics = {f"/robots/{rid}/control": rid for rid in robots}
    pending: dict[int, dict[str, tuple]] = {}
    first_ns: int | None = None
    ticks = 0
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD if _has_zstd() else CompressionType.NONE)
        w.start(profile="", library="mmr-trace scene")
        ch = {}
        for topic, schema in SCHEMAS.items():
            sid = w.register_schema(S.schema_name(schema), "jsonschema", S.schema_bytes(schema))
            ch[topic] = w.register_channel(topic, "json", sid)

        def emit(topic: str, t_ns: int, obj: Any, seq: int = 0) -> None:
            w.add_message(ch[topic], log_time=t_ns, publish_time=t_ns, data=encode_json(obj),
                          sequence=seq & 0xFFFFFFFF)

        for m in trace.messages(list(topics)):
            d = json.loads(m.data)
            k = int(d["k"])
            if first_ns is None:
                first_ns = m.log_time
                emit(ENTITIES_TOPIC, m.log_time, scene.entities(m.log_time))
            row = pending.setdefault(k, {})
            row[topics[m.topic]] = (d.get("q"), d.get("ee"), d.get("stage"))
            row.setdefault("_t", m.log_time)
            if len(row) == len(robots) + 1:
                t = pending.pop(k).pop("_t")
                emit(SCENE_TF_TOPIC, t, scene.transforms(t, row), k)
                ticks += 1
        for k in sorted(pending):  # rows of a truncated trace that lack a robot
            row = pending.pop(k)
            t = row.pop("_t")
            emit(SCENE_TF_TOPIC, t, scene.transforms(t, row), k)
            ticks += 1
        w.finish()
    return {"ticks": ticks, "robots": list(robots), "box": box is not None, "notes": notes}


def _has_zstd() -> bool:
    try:
        import zstandard  # noqa: F401
    except ImportError:
        return False
    return True
