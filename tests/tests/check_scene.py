"""Checks what a viewer reads from a capstep log, with readers that share no code with capstep:
the `mcap` and `mcap-ros2-support` packages decode it, `yourdfpy` computes the forward
kinematics of the URDF the log carries.

usage: check_scene.py LOG JOINTS
  JOINTS: the robot's actuated joints in the order of the joint samples, comma-separated.

Prints one JSON object: what was checked and the largest differences found.
"""

import bisect
import json
import sys
import tempfile

import numpy as np
import yourdfpy
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def stamp_ns(t):
    return t.sec * 1_000_000_000 + t.nanosec


def quat_matrix(x, y, z, w):
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix(translation, rotation):
    m = np.eye(4)
    m[:3, :3] = quat_matrix(rotation.x, rotation.y, rotation.z, rotation.w)
    m[:3, 3] = [translation.x, translation.y, translation.z]
    return m


def pose_matrix(position, wxyz):
    m = np.eye(4)
    m[:3, :3] = quat_matrix(wxyz[1], wxyz[2], wxyz[3], wxyz[0])
    m[:3, 3] = position
    return m


def hull(points):
    """Convex hull, counter-clockwise (monotone chain)."""
    p = sorted(set(points))
    if len(p) < 3:
        return p

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    out = []
    for seq in (p, list(reversed(p))):
        start = len(out)
        for q in seq:
            while len(out) >= start + 2 and cross(out[-2], out[-1], q) <= 0:
                out.pop()
            out.append(q)
        out.pop()
    return out


class Latest:
    """The newest sample published at or before a time."""

    def __init__(self):
        self.times = []
        self.msgs = []

    def add(self, t, m):
        self.times.append(t)
        self.msgs.append(m)

    def at(self, t):
        k = bisect.bisect_right(self.times, t)
        return self.msgs[k - 1] if k else None

    def exactly(self, t):
        k = bisect.bisect_left(self.times, t)
        if k < len(self.times) and self.times[k] == t:
            return self.msgs[k]
        return None


def main():
    log, joints = sys.argv[1], sys.argv[2].split(",")
    urdf = None
    topics = {
        "sensors/joints": Latest(),
        "state/estimate": Latest(),
        "plan/pattern": Latest(),
        "sim/truth": Latest(),
    }
    tfs, markers = [], []
    with open(log, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        base = 0
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            if channel.topic == "/robot_description":
                urdf = decoded.data
            elif channel.topic in topics:
                topics[channel.topic].add(message.publish_time, decoded)
            elif channel.topic == "/tf":
                tfs.append((message.log_time, schema.name, decoded))
            elif channel.topic == "/markers":
                markers.append((message.log_time, schema.name, decoded))
        for record in reader.iter_metadata():
            if record.name == "capstep.time":
                base = int(record.metadata["unix_ns_at_clock_zero"])

    with tempfile.NamedTemporaryFile("w", suffix=".urdf") as tmp:
        tmp.write(urdf)
        tmp.flush()
        robot = yourdfpy.URDF.load(
            tmp.name,
            build_scene_graph=True,
            load_meshes=False,
            build_collision_scene_graph=False,
            load_collision_meshes=False,
        )

    out = {
        "time_base": base,
        "tf_messages": len(tfs),
        "tf_schema": sorted({s for _, s, _ in tfs}),
        "tf_span_s": (tfs[-1][0] - tfs[0][0]) / 1e9 if tfs else 0,
        "tf_first_log_time": tfs[0][0] if tfs else 0,
        "link_transforms": 0,
        "link_max_error": 0.0,
        "base_transforms": 0,
        "base_max_error": 0.0,
        "truth_transforms": 0,
        "truth_max_error": 0.0,
        "links_without_parent": [],
        "marker_messages": len(markers),
        "marker_schema": sorted({s for _, s, _ in markers}),
        "namespaces": [],
        "marker_max_error": 0.0,
        "support_checked": 0,
        "push_arrows": 0,
        "debris_boxes": 0,
        "footholds_adjusted_max_m": 0.0,
    }

    # Transforms: every link from its parent, as the URDF's kinematics put it for the joint sample
    # of the transform's stamp; the pelvis in the world as the estimate of its stamp has it.
    parents = {j.child: j.parent for j in robot.robot.joints}
    children = set()
    for _, _, tf in tfs:
        by_stamp = {}
        for t in tf.transforms:
            by_stamp.setdefault(stamp_ns(t.header.stamp), []).append(t)
        for stamp, group in by_stamp.items():
            js = topics["sensors/joints"].exactly(stamp)
            if js is not None:
                robot.update_cfg({n: js.position[k] for k, n in enumerate(joints)})
            for t in group:
                got = matrix(t.transform.translation, t.transform.rotation)
                parent, child = t.header.frame_id, t.child_frame_id
                children.add(child)
                if parent == "world" and child == "sim/pelvis":
                    truth = topics["sim/truth"].exactly(stamp)
                    want = pose_matrix(truth.base_position, truth.base_orientation)
                    key = "truth"
                elif parent == "world":
                    e = topics["state/estimate"].exactly(stamp)
                    want = pose_matrix(e.base_pos, e.base_orientation)
                    key = "base"
                else:
                    if parents.get(child) != parent or js is None:
                        out["links_without_parent"].append(f"{parent}->{child}")
                        continue
                    want = robot.get_transform(child, parent)
                    key = "link"
                out[f"{key}_transforms"] += 1
                out[f"{key}_max_error"] = max(
                    out[f"{key}_max_error"], float(np.abs(got - want).max())
                )
    out["frames"] = sorted(children)
    out["urdf_links"] = sorted(robot.link_map)

    # Markers against the samples the recorder held at the marker's time.
    seen = set()
    feet = {"l_sole": 0, "r_sole": 1}
    for log_time, _, array in markers:
        stamp = stamp_ns(array.markers[0].header.stamp) if array.markers else log_time
        e = topics["state/estimate"].at(stamp)
        plan = topics["plan/pattern"].at(stamp)
        truth = topics["sim/truth"].at(stamp)
        js = topics["sensors/joints"].at(stamp)
        err = []
        for m in array.markers:
            if m.action == 2:
                continue
            seen.add(m.ns)
            p = np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z])
            if m.ns == "com":
                err.append(np.abs(p - e.com_pos).max())
            elif m.ns == "cp":
                err.append(np.abs(p[:2] - e.cp).max())
            elif m.ns in ("zmp_des", "cp_ref"):
                v = plan.zmp_des if m.ns == "zmp_des" else plan.cp_ref
                err.append(np.abs(p[:2] - np.add(v, plan.support_offset)).max())
            elif m.ns == "foothold":
                k = m.id
                adj = np.subtract(plan.foothold_target[2 * k : 2 * k + 2], plan.foothold_ref[2 * k : 2 * k + 2])
                out["footholds_adjusted_max_m"] = max(out["footholds_adjusted_max_m"], float(np.abs(adj).max()))
                want = np.add(plan.foothold_target[2 * k : 2 * k + 2], plan.support_offset)
                err.append(np.abs(p[:2] - want).max())
            elif m.ns == "push":
                end = np.array([m.points[1].x, m.points[1].y, m.points[1].z])
                start = np.array([m.points[0].x, m.points[0].y, m.points[0].z])
                err.append(np.abs(end - truth.base_position).max())
                force = np.array(truth.push_force)
                d = np.cross(end - start, force)
                err.append(np.abs(d).max())
                out["push_arrows"] += 1
            elif m.ns == "debris":
                k = m.id
                err.append(np.abs(p - truth.obstacles[6 * k + 3 : 6 * k + 6]).max())
                out["debris_boxes"] += 1
            elif m.ns == "support":
                robot.update_cfg({n: js.position[i] for i, n in enumerate(joints)})
                pelvis = pose_matrix(e.base_pos, e.base_orientation)
                length, width = robot.link_map["r_foot"].collisions[0].geometry.box.size[:2]
                corners = []
                on = [s for s, k in feet.items() if e.contact[k]] or list(feet)
                for sole in on:
                    m_sole = pelvis @ robot.get_transform(sole, "pelvis")
                    for dx, dy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
                        c = m_sole @ np.array([dx * length / 2, dy * width / 2, 0, 1])
                        corners.append((c[0], c[1]))
                want = hull(corners)
                got = [(q.x, q.y) for q in m.points[:-1]]
                if len(got) != len(want):
                    err.append(float("inf"))
                else:
                    err.append(np.abs(np.subtract(got, want)).max())
                out["support_checked"] += 1
        if err:
            out["marker_max_error"] = max(out["marker_max_error"], float(max(err)))
    out["namespaces"] = sorted(seen)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
